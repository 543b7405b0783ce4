"""``human-limits-eval``: measure the networks against the oracle and write the report folder.

Runs every section for every limb it applies to (a tqdm bar counts them), then writes ``report.md``, one
PNG per figure, and ``report.json`` with every number the page prints. Nothing is typed by hand: the
Markdown is rendered from the same rounded numbers the JSON holds.
What it measures and why: docs/distance.md ("How well").
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from ..arguments import seed_value, writable_folder
from ..limbs import LIMBS
from ..model import SHIPPED_NETWORKS, LimbModel, ModelError, load_limb_model
from ..oracle import PosePrior, PosePriorError, poseprior_hashes
from .accuracy import BAND_SHARE, BOUNDARY, CLASSIFICATION, LEARNING_CURVES, MIRRORING, band_text
from .context import FULL, QUICK, EvalContext, Section, SectionSkipped, json_ready
from .distance import MARGINS, NOT_AVAILABLE
from .figures import FigureWriter, angle, count, percent, table
from .gradients import SMOOTHNESS
from .motion import IK, SIMULATION
from .ranges import POSE_RANGES, RANGE_MAPS
from .timing import TIMING
from .verdicts import VERDICTS

REPORT_FORMAT = "human_limits.evaluation/1"
SECTIONS: tuple[Section, ...] = (
    CLASSIFICATION,
    LEARNING_CURVES,
    MARGINS,
    SMOOTHNESS,
    VERDICTS,
    SIMULATION,
    IK,
    POSE_RANGES,
    RANGE_MAPS,
    BOUNDARY,
    MIRRORING,
    TIMING,
)
DEFAULT_OUTPUT = Path("reports/latest")
PAPER_NETWORKS = SHIPPED_NETWORKS / "paper"  # the paper's formulation (human-limits-train --paper), side by side


def measure(ctx: EvalContext, sections: list[Section], progress: bool) -> dict[str, dict]:
    """Numbers per section and limb (JSON-ready), or {"skipped": reason} for a section that cannot run here."""
    tasks = [
        (section, name) for section in sections for name, model in ctx.models.items() if section.applies(model.spec)
    ]
    results: dict[str, dict] = {section.key: {} for section in sections}
    skipped: dict[str, str] = {}
    with tqdm(total=len(tasks), desc="human-limits-eval", unit="task", disable=not progress) as bar:
        for section, name in tasks:
            bar.set_postfix_str(f"{section.key} {name}")
            started = time.perf_counter()
            if section.key not in skipped:
                try:
                    results[section.key][name] = json_ready(section.measure(ctx, ctx.models[name]))
                except SectionSkipped as reason:
                    skipped[section.key] = str(reason)
            ctx.wall_times[section.key] = ctx.wall_times.get(section.key, 0.0) + time.perf_counter() - started
            bar.update()
    return {key: ({"skipped": skipped[key]} if key in skipped else {"limbs": limbs}) for key, limbs in results.items()}


def headline(results: dict[str, dict]) -> str:
    """One row per limb with the figures a reader looks for first (from the sections that ran)."""

    def value(section: str, limb: str, *path: str) -> object:
        found = results.get(section, {}).get("limbs", {}).get(limb)
        for key in path:
            found = found.get(key) if isinstance(found, dict) else None
        return found

    def cell(section: str, limb: str, *path: str) -> str:
        found = value(section, limb, *path)
        return "—" if found is None else percent(found)

    def margin(limb: str) -> str:
        found = value(MARGINS.key, limb, "shipped", "card_safety_margin_deg")
        return "—" if found is None else angle(found)

    boundary = results.get(BOUNDARY.key, {}).get("limbs", {})
    rows = [
        [
            limb,
            cell("classification", limb, "balanced_test", "accuracy"),
            cell("classification", limb, "uniform_box", "accuracy"),
            margin(limb),
            f"{cell(VERDICTS.key, limb, 'shipped', 'projection_uniform_invalid', 'oracle_valid')} / "
            f"{cell(VERDICTS.key, limb, 'shipped', 'projection_perturbed_valid', 'oracle_valid')}",
            f"{cell('ik', limb, 'learned', 'fraction_oracle_valid')} / "
            f"{cell('ik', limb, 'box_only', 'fraction_oracle_valid')}",
            f"{cell('simulation', limb, 'learned', 'fraction_oracle_valid')} / "
            f"{cell('simulation', limb, 'box_only', 'fraction_oracle_valid')}",
            band_text(boundary[limb]["band_deg"]) if limb in boundary else "—",
        ]
        for limb in LIMBS
    ]
    return table(
        [
            "limb",
            "balanced test accuracy",
            "uniform accuracy",
            "safety margin m",
            "projections oracle-valid at m: uniform invalid / perturbed valid",
            "IK oracle-valid, at m / box only",
            "simulated oracle-valid, at m / box only",
            f"{BAND_SHARE:.0%} of errors within",
        ],
        rows,
    )


NETWORK_HEADER = (
    "limb", "network", "features", "hidden layers", "activation", "output", "training samples", "weights sha256"
)  # fmt: skip


def network_entry(model: LimbModel) -> dict:
    return {
        "weights_sha256": model.card["weights_sha256"],
        "features": model.feature_set,
        "output": model.output,
        "training": model.card.get("training", {}),
    }


def network_rows(ctx: EvalContext) -> list[list[object]]:
    rows = []
    networks = [("shipped", ctx.models), ("paper's formulation", ctx.paper_models)]
    for label, models in networks:
        for name, model in models.items():
            training = model.card.get("training", {})
            layers = model.card.get("architecture", {}).get("layer_sizes", [])
            rows.append(
                [
                    name,
                    label,
                    model.feature_set,
                    "×".join(str(w) for w in layers[1:-1]) or "n/a",
                    model.activation,
                    model.output,
                    count(training.get("samples")),
                    model.card["weights_sha256"][:12],
                ]
            )
    return rows


def shown_path(folder: Path) -> str:
    """A folder as the page prints it: inside the package relative to the repository, else as given."""
    root = SHIPPED_NETWORKS.parent.parent
    folder = folder.resolve()
    return f"{folder.relative_to(root)}/" if folder.is_relative_to(root) else str(folder)


def network_text(ctx: EvalContext) -> str:
    """Where the networks come from, and whether the paper's are there."""
    shipped = shown_path(ctx.network_dir or SHIPPED_NETWORKS)
    paper = (
        f"the paper's formulation from `{shown_path(ctx.paper_dir)}`"
        if ctx.paper_models and ctx.paper_dir is not None
        else f"the paper's formulation {NOT_AVAILABLE} ({ctx.paper_note})"
    )
    return f"Networks: `{shipped}`; {paper}.\n"


def load_paper_networks(folder: Path) -> tuple[dict[str, LimbModel], str | None]:
    """The paper's networks per limb, or none and why (an absent folder is not an error; a broken one is)."""
    if not folder.is_dir():
        return {}, f"no folder {folder}"
    return {name: load_limb_model(name, folder) for name in LIMBS}, None


def command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this report (output folder aside)."""
    return " ".join(
        [
            "human-limits-eval",
            *(["--quick"] if args.quick else []),
            "--seed",
            str(args.seed),
            *(["--networks", str(args.networks)] if args.networks is not None else []),
            *(["--paper-networks", str(args.paper_networks)] if args.paper_networks is not None else []),
            *(["--sections", *args.sections] if args.sections else []),
        ]
    )


def render(
    ctx: EvalContext,
    sections: list[Section],
    results: dict[str, dict],
    figures: FigureWriter,
    command: str,
    table_hashes: dict[str, str],
) -> str:
    """The Markdown page: header, headline table, then each section from its numbers."""
    varying = [s.title for s in sections if not s.deterministic]
    tables = ", ".join(f"`{name}` {digest[:12]}" for name, digest in table_hashes.items())
    parts = [
        "<!-- Written by human-limits-eval: rerun the command rather than editing this page. -->\n",
        "# Evaluation of the learned joint limits\n",
        f"Written by `{command}` ({ctx.sizes.mode} mode). Every number on this page is computed by that command "
        "and is also in `report.json`; a rerun with the same seed, code and build gives the same numbers in every "
        f"section except {', '.join(f'“{title}”' for title in varying) or 'none'}, which measure time. The "
        "simulated shares also move with the last bits of a step (another build of the kernels rounds "
        "differently, and a run of 20,000 steps is chaotic): one seed's share moves by up to a point. Oracle tables "
        f"(sha256): {tables}.\n",
        network_text(ctx),
        table(NETWORK_HEADER, network_rows(ctx)),
        "\n## Summary\n",
        headline(results),
    ]
    for index, section in enumerate(sections, start=1):
        parts.append(f"\n## {index}. {section.title}\n")
        outcome = results[section.key]
        if "skipped" in outcome:
            parts.append(f"Skipped: {outcome['skipped']}.\n")
        else:
            parts.append(section.render(ctx, outcome["limbs"], figures))
    return "\n".join(parts)


def remove_previous(folder: Path) -> None:
    """Delete the files a previous report in this folder wrote (and nothing else), so no stale figure stays."""
    previous = folder / "report.json"
    if not previous.is_file():
        return
    try:
        written = json.loads(previous.read_text()).get("figures", [])
    except json.JSONDecodeError:
        written = []
    for name in [*written, "report.md", "report.json"]:
        (folder / Path(name).name).unlink(missing_ok=True)


def json_text(value: object, depth: int = 0) -> str:
    """JSON indented by structure, with each list of plain values on one line: readable, and small enough to
    commit (the range maps alone are tens of thousands of numbers)."""
    inner = " " * (depth + 1)
    if isinstance(value, dict) and value:
        items = [f"{inner}{json.dumps(key)}: {json_text(item, depth + 1)}" for key, item in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * depth + "}"
    if isinstance(value, list) and any(isinstance(item, (dict, list)) for item in value):
        return "[\n" + ",\n".join(inner + json_text(item, depth + 1) for item in value) + "\n" + " " * depth + "]"
    return json.dumps(value, ensure_ascii=False)


def write_report(
    ctx: EvalContext, sections: list[Section], results: dict[str, dict], folder: Path, command: str
) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    remove_previous(folder)
    figures = FigureWriter(folder)
    table_hashes = poseprior_hashes(ctx.oracle.path)
    page = render(ctx, sections, results, figures, command, table_hashes)
    if TIMING.key in results and "limbs" in results[TIMING.key]:
        results[TIMING.key]["section_wall_time_s"] = json_ready(ctx.wall_times)  # varies, like the whole section
    document = {
        "format": REPORT_FORMAT,
        "command": command,
        "mode": ctx.sizes.mode,
        "seed": ctx.seed,
        "sizes": asdict(ctx.sizes),
        "networks": {name: network_entry(model) for name, model in ctx.models.items()},
        "paper_networks": {name: network_entry(model) for name, model in ctx.paper_models.items()}
        or {"not_available": ctx.paper_note},
        "poseprior_sha256": table_hashes,
        "deterministic_sections": [s.key for s in sections if s.deterministic],
        "sections": {s.key: {"title": s.title, "deterministic": s.deterministic, **results[s.key]} for s in sections},
        "figures": figures.written,
    }
    (folder / "report.md").write_text(page)
    (folder / "report.json").write_text(json_text(document) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="human-limits-eval",
        description="Evaluate the learned joint-limit networks against the oracle; write report.md, figures "
        "and report.json into a folder (e.g. docs/report for the README).",
    )
    parser.add_argument("--seed", type=seed_value, default=0)
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT, help=f"report folder (default {DEFAULT_OUTPUT})")
    parser.add_argument("--poseprior", type=Path, default=None, help="folder of Akhter & Black's tables")
    parser.add_argument("--networks", type=Path, default=None, help="network folder (default: the shipped networks)")
    parser.add_argument(
        "--paper-networks",
        type=Path,
        default=None,
        help=f"the paper's formulation, shown side by side (default {PAPER_NETWORKS}; absent: 'not available')",
    )
    parser.add_argument("--quick", action="store_true", help="small sizes (about a minute; CI)")
    parser.add_argument("--sections", nargs="+", choices=[s.key for s in SECTIONS], help="only these sections")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        oracle = PosePrior(args.poseprior)
        models = {name: load_limb_model(name, args.networks) for name in LIMBS}
        paper_dir = PAPER_NETWORKS if args.paper_networks is None else args.paper_networks
        paper_models, paper_note = load_paper_networks(paper_dir)
        writable_folder(args.output)  # before the sections' work, not after it
    except (PosePriorError, ModelError, ValueError) as error:
        print(f"human-limits-eval: {error}", file=sys.stderr)
        return 2
    sizes = QUICK if args.quick else FULL
    ctx = EvalContext(oracle, models, sizes, args.seed, args.networks, paper_models, paper_note, paper_dir)
    sections = [s for s in SECTIONS if args.sections is None or s.key in args.sections]
    started = time.perf_counter()
    results = measure(ctx, sections, not args.no_progress)
    command = command_line(args)
    write_report(ctx, sections, results, args.output, command)
    print(
        f"human-limits-eval: wrote {args.output / 'report.md'} ({time.perf_counter() - started:.0f} s, "
        f"BLAS threads {os.environ.get('OPENBLAS_NUM_THREADS', 'default')})"
    )
    return 0
