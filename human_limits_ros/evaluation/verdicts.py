"""How far from the limit, in use: the oracle's verdict on every pose the package hands back, at the margin
(docs/distance.md).

Projections (``project_to_valid``) of uniform poses the oracle calls invalid and of perturbed-valid poses,
IK solutions for the report's random targets, and the configurations the simulator visits under the
exploration torques: the shipped networks at their cards' safety margin, the paper's formulation at its own
C >= 0.02. The IK and simulation runs are the IK and simulation sections' own (cached in the context).
"""

from __future__ import annotations

import numpy as np

from ..limbs import LimbSpec
from ..margins import PERTURBATION_DEG, SAFE_PRECISION, perturbed_valid_poses
from ..model import LimbModel
from ..projection import joint_distance, project_to_valid
from ..sampling import oracle_invalid_poses
from .context import EvalContext, Section, SectionSkipped, every_limb
from .distance import (
    HANDED_BACK_KINDS,
    NETWORK_COLOURS,
    NETWORK_LABELS,
    NETWORKS,
    NOT_AVAILABLE,
    PAPER_MARGIN,
    compared,
    held_margin,
    margin_text,
    not_available,
)
from .figures import FigureWriter, angle, limb_panels, number, percent, table
from .motion import SAMPLE_EVERY, ik_solved, oracle_valid_in_box, simulated

OUTPUTS = {**HANDED_BACK_KINDS, "simulation": "simulated configurations"}
PROJECTIONS = ("projection_uniform_invalid", "projection_perturbed_valid")


def verdict(ctx: EvalContext, spec: LimbSpec, poses: np.ndarray, values: np.ndarray, margin: float) -> dict:
    """How many poses, the share inside the box and valid by the oracle, and the share inside the box with
    C >= margin (the network's view)."""
    return {
        "poses": len(poses),
        "oracle_valid": float(np.mean(oracle_valid_in_box(ctx, spec, poses))),
        "at_margin": float(np.mean(spec.in_box(poses) & (values >= margin))),
    }


def network_verdicts(ctx: EvalContext, network: LimbModel, starts: dict[str, np.ndarray], simulate_box: bool) -> dict:
    spec, margin = network.spec, held_margin(network)
    numbers: dict = {"margin": margin, "margin_text": margin_text(network)}
    for key, q0 in starts.items():
        projected = project_to_valid(network, q0, margin)
        numbers[key] = verdict(ctx, spec, projected.positions, projected.value, margin) | {
            "median_moved_deg": float(np.degrees(np.median(joint_distance(network, projected.positions, q0)))),
            "evaluations_per_pose": projected.evaluations,
        }
    solved = ik_solved(ctx, network, True, margin)
    numbers["ik"] = verdict(ctx, spec, solved.positions, solved.value, margin) | {
        "median_reach_error_m": float(np.median(solved.reach_error))
    }
    try:
        run = simulated(ctx, network, margin, box_only=simulate_box)
    except SectionSkipped as reason:
        numbers["simulation"] = {"skipped": str(reason)}
    else:
        numbers["simulation"] = verdict(ctx, spec, run.learned_poses, run.learned, margin) | {"restarts": run.restarts}
    return numbers


def measure_verdicts(ctx: EvalContext, model: LimbModel) -> dict:
    spec, count = model.spec, ctx.sizes.projection_poses
    rng = ctx.rng("verdicts", spec.name)
    starts = {
        "projection_uniform_invalid": oracle_invalid_poses(ctx.oracle, spec, count, rng),
        "projection_perturbed_valid": perturbed_valid_poses(ctx.oracle, spec, count, rng),
    }
    # The shipped run keeps the box-only mode so that it is the simulation section's own run (one cached run).
    return {
        key: not_available(ctx) if network is None else network_verdicts(ctx, network, starts, key == "shipped")
        for key, network in compared(ctx, model).items()
    }


def _cell(numbers: dict, output: str, field: str) -> str:
    if "not_available" in numbers:
        return NOT_AVAILABLE
    entry = numbers[output]
    if "skipped" in entry:
        return "skipped"
    return percent(entry[field], 2)


def render_verdicts(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results), height=3.4, width=3.6)
    rows, projection_rows = [], []
    for axis, (limb, numbers) in zip(axes[0], results.items(), strict=True):
        margins = {key: numbers[key].get("margin_text", NOT_AVAILABLE) for key in NETWORKS}
        for output, label in OUTPUTS.items():
            entry = numbers["shipped"][output]
            rows.append(
                [
                    limb,
                    label,
                    "skipped" if "skipped" in entry else f"{entry['poses']:,}",
                    margins["shipped"],
                    _cell(numbers["shipped"], output, "oracle_valid"),
                    _cell(numbers["shipped"], output, "at_margin"),
                    margins["paper"],
                    _cell(numbers["paper"], output, "oracle_valid"),
                    _cell(numbers["paper"], output, "at_margin"),
                ]
            )
        for output in PROJECTIONS:
            cells = []
            for key in NETWORKS:
                entry = numbers[key].get(output)
                cells += [NOT_AVAILABLE] * 2 if entry is None else [
                    angle(entry["median_moved_deg"], 2), number(entry["evaluations_per_pose"])
                ]  # fmt: skip
            projection_rows.append([limb, OUTPUTS[output], *cells])
        width = 0.38
        for offset, key in enumerate(NETWORKS):
            if "not_available" in numbers[key]:
                continue
            shares = [numbers[key][output].get("oracle_valid", np.nan) for output in OUTPUTS]
            axis.bar(np.arange(len(OUTPUTS)) + (offset - 0.5) * width, shares, width, color=NETWORK_COLOURS[key],
                     label=f"{NETWORK_LABELS[key]} ({margins[key]})")  # fmt: skip
        axis.axhline(SAFE_PRECISION, color="k", lw=0.8)
        axis.set_xticks(range(len(OUTPUTS)), ["proj. invalid", "proj. perturbed", "IK", "simulation"], fontsize=7)
        axis.set_ylim(0.0, 1.02)
        axis.set_ylabel("oracle-valid share")
        axis.set_title(limb, fontsize=9)
        axis.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    sizes = ctx.sizes
    samples = (
        f"{sizes.projection_poses:,} projections per kind of start, {sizes.ik_targets} IK targets "
        f"({sizes.ik_restarts} starts each), {sizes.simulated_configurations:,} simulated configurations (every "
        f"{SAMPLE_EVERY} steps, runs of {sizes.simulation_episode_steps:,} steps) per limb and network"
    )
    caption = ctx.seed_note(
        f"The oracle's verdict on the poses handed back, at the margin (shipped: its safety margin; the paper's: "
        f"C ≥ {PAPER_MARGIN:g} in its units); line at {percent(SAFE_PRECISION, 0)}; {samples}"
    )
    return (
        "Every pose the package hands back, judged by the oracle: `project_to_valid(model, q, m)` from uniform "
        f"poses of the box that the oracle calls invalid and from perturbed-valid poses (oracle-valid poses moved "
        f"by N(0, {PERTURBATION_DEG:g}°) per DOF, inside the box), `solve_ik` (learned constraint at m) for the "
        "IK section's random targets, and the configurations the simulator visits with the learned constraint "
        "held at m under the simulation section's exploration torques. m is the shipped network's safety "
        "margin (its model card); the paper's networks keep their own "
        f"C ≥ {PAPER_MARGIN:g} (C = sigmoid − ½). Oracle-valid: "
        "the oracle's verdict; C ≥ m: the network's own view of the same poses (inside the box). Target: "
        f"{percent(SAFE_PRECISION, 0)} oracle-valid ({samples}; seed {ctx.seed}).\n\n"
        + table(
            [
                "limb",
                "poses handed back",
                "poses",
                "shipped: margin m",
                "oracle-valid",
                "C ≥ m",
                "paper: margin",
                "oracle-valid",
                "C ≥ its margin",
            ],
            rows,
        )
        + "\nHow far the projections moved the poses (median, joint space) and what they cost (batched "
        "evaluations of all N poses, per pose):\n\n"
        + table(
            [
                "limb",
                "start",
                "shipped: median moved",
                "evaluations",
                "paper: median moved",
                "evaluations",
            ],
            projection_rows,
        )
        + "\n"
        + figures.save(figure, "verdicts", caption)
    )


VERDICTS = Section(
    "verdicts",
    "How far from the limit: the oracle's verdict on every pose handed back",
    True,
    every_limb,
    measure_verdicts,
    render_verdicts,
)
