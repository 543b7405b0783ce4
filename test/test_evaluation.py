"""The evaluation report end to end in quick mode (CI): its files, its sections, and the same numbers again
for the same seed. Runs the command as a user does, in a child process.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from human_limits_ros.evaluation import main
from human_limits_ros.evaluation.context import QUICK, EvalContext
from human_limits_ros.evaluation.distance import PAPER_MARGIN, held_margin
from human_limits_ros.evaluation.gradients import NORM_BIN_EDGES
from human_limits_ros.evaluation.motion import SAMPLE_EVERY, ik_targets
from human_limits_ros.evaluation.report import PAPER_NETWORKS, SECTIONS
from human_limits_ros.ik import solve_ik
from human_limits_ros.limbs import LIMBS
from human_limits_ros.margins import (
    BAND,
    INTERIOR_RECALL,
    SAFE_PRECISION,
    perturbed_valid_poses,
    precision_lower_bound,
)
from human_limits_ros.model import SHIPPED_NETWORKS, SIGMOID, load_limb_model
from human_limits_ros.projection import project_to_valid
from human_limits_ros.sampling import oracle_invalid_poses, oracle_valid
from human_limits_ros.sim_experiments import constraint_satisfaction

# deterministic and cheap
RERUN_SECTIONS = ("classification", "margins", "simulation", "ik", "boundary_errors", "mirroring")
SEED = 3
NETWORKS = ("shipped", "paper")


def run_eval(output: Path, oracle, *extra: str) -> dict:
    """``python -m human_limits_ros.evaluation --quick`` into output; returns report.json."""
    command = [
        sys.executable,
        "-m",
        "human_limits_ros.evaluation",
        "--quick",
        "--seed",
        str(SEED),
        "--output",
        str(output),
        "--poseprior",
        str(oracle.path),
        "--networks",
        str(SHIPPED_NETWORKS),
        *extra,
    ]
    finished = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert finished.returncode == 0, finished.stderr[-3000:]
    return json.loads((output / "report.json").read_text())


@pytest.fixture(scope="module")
def report(oracle, tmp_path_factory) -> tuple[Path, dict]:
    output = tmp_path_factory.mktemp("report")
    return output, run_eval(output, oracle)


def test_page_json_and_every_figure_are_written(report):
    folder, document = report
    page = (folder / "report.md").read_text()
    referenced = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", page)
    assert referenced and sorted(referenced) == sorted(document["figures"])
    for name in referenced:
        assert (folder / name).stat().st_size > 1000, name
    assert set(document["sections"]) == {section.key for section in SECTIONS}
    assert document["mode"] == "quick" and document["seed"] == SEED


def test_every_section_covers_its_limbs(report):
    _, document = report
    for section in SECTIONS:
        result = document["sections"][section.key]
        assert "skipped" not in result, (section.key, result.get("skipped"))
        expected = {name for name, spec in LIMBS.items() if section.applies(spec)}
        assert set(result["limbs"]) == expected, section.key
    simulation = document["sections"]["simulation"]["limbs"]["left_leg"]
    assert simulation["samples"] == document["sizes"]["simulated_configurations"]
    assert sum(simulation["learned"]["histogram"]) == simulation["samples"]


def test_the_page_prints_the_json_numbers(report):
    folder, document = report
    page = (folder / "report.md").read_text()
    for limb, numbers in document["sections"]["classification"]["limbs"].items():
        assert f"| {limb} | {100 * numbers['balanced_test']['accuracy']:.2f} % |" in page
    for limb, numbers in document["sections"]["boundary_errors"]["limbs"].items():
        assert f"| {limb} | {numbers['poses']:,} | {numbers['errors']:,} |" in page


def test_the_same_seed_gives_the_same_numbers(report, oracle, tmp_path):
    """Deterministic sections, rerun on their own: each (section, limb) has its own random stream."""
    _, first = report
    again = run_eval(tmp_path, oracle, "--sections", *RERUN_SECTIONS, "--no-progress")
    assert set(RERUN_SECTIONS) <= set(first["deterministic_sections"])
    for key in RERUN_SECTIONS:
        assert again["sections"][key] == first["sections"][key], key


def test_an_output_that_cannot_be_a_folder_is_refused_before_any_section(oracle, tmp_path, capsys):
    """It was found when the report was written, after every section's work."""
    (tmp_path / "afile").write_text("")
    assert main(["--quick", "--sections", "timing", "--output", str(tmp_path / "afile"), "--no-progress"]) == 2
    assert f"--output {tmp_path / 'afile'}: not a folder that can be written" in capsys.readouterr().err


def test_a_negative_seed_is_refused(capsys):
    with pytest.raises(SystemExit) as refused:
        main(["--quick", "--seed", "-5"])
    assert refused.value.code == 2 and "'-5' is not a whole number >= 0" in capsys.readouterr().err


def test_missing_oracle_tables_exit_with_a_clear_message(tmp_path, capsys):
    assert main(["--quick", "--poseprior", str(tmp_path), "--output", str(tmp_path / "out")]) == 2
    assert "jointAngleModel_v2.mat" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------------------------------------
# How far from the limit: the numbers are what they must be


def available(numbers: dict) -> list[str]:
    """The networks a distance section measured (the paper's are "not available" without their folder)."""
    return [key for key in NETWORKS if "not_available" not in numbers[key]]


def test_the_paper_networks_are_side_by_side_where_shipped(report):
    _, document = report
    if not PAPER_NETWORKS.is_dir():
        assert document["paper_networks"] == {"not_available": f"no folder {PAPER_NETWORKS}"}
        return
    assert set(document["paper_networks"]) == set(LIMBS)
    assert {entry["output"] for entry in document["paper_networks"].values()} == {SIGMOID}
    for key in ("margins", "smoothness", "verdicts"):
        for numbers in document["sections"][key]["limbs"].values():
            assert available(numbers) == list(NETWORKS), key


def handed_back_rule(judged: list[dict] | None, order: list[float], sizes: dict) -> float | None:
    """The safety margin by the rule, from the candidates in its order and the handed-back poses judged (None:
    not judged, the first candidate in order): those were judged in that order up to the first that passed."""
    if judged is None:
        return order[0] if order else None
    passes = []
    for row in judged:
        kinds = {kind: numbers for kind, numbers in row.items() if kind != "margin_deg"}
        assert {kind: numbers["poses"] for kind, numbers in kinds.items()} == {
            "projection_uniform_invalid": sizes["margin_projections"],
            "projection_perturbed_valid": sizes["margin_projections"], "ik": sizes["margin_ik_targets"]}  # fmt: skip
        passes.append(all(numbers["lower_bound"] >= SAFE_PRECISION for numbers in kinds.values()))
    assert [row["margin_deg"] for row in judged] == order[: len(judged)] and not any(passes[:-1])
    if passes and passes[-1]:
        return judged[-1]["margin_deg"]
    assert len(judged) == len(order)  # none passed: every candidate in order was judged
    return None


def test_margin_survey_numbers_and_its_safety_margin(report):
    _, document = report
    sizes = document["sizes"]
    for limb, numbers in document["sections"]["margins"]["limbs"].items():
        shares = []
        for key in available(numbers):
            survey = numbers[key]
            assert survey["samples"]["uniform"] == sizes["margin_uniform"]
            assert survey["samples"]["perturbed"] == sizes["margin_perturbed"]
            assert survey["samples"]["interior_base"] <= sizes["margin_interior"]
            rows = survey["candidates"]
            for row in rows:
                for field in ("uniform_precision", "perturbed_precision", "level_precision", "interior_share",
                              "interior_recall"):  # fmt: skip
                    assert row[field] is None or 0.0 <= row[field] <= 1.0, (limb, key, field)
            for field, total in (("uniform_selected", sizes["margin_uniform"]),
                                 ("perturbed_selected", sizes["margin_perturbed"])):  # fmt: skip
                selected = [row[field] for row in rows]
                assert all(0 <= n <= total for n in selected)
                assert selected == sorted(selected, reverse=True), (limb, key, field)  # same poses, higher bar
            precise = [
                row["margin_deg"]
                for row in rows
                if None not in (row["uniform_precision"], row["perturbed_precision"])
                and min(precision_lower_bound(row[f"{kind}_precision"], row[f"{kind}_selected"])
                        for kind in ("uniform", "perturbed", "level")
                        if row[f"{kind}_precision"] is not None) >= SAFE_PRECISION
            ]  # fmt: skip
            recall = {row["margin_deg"]: row["interior_recall"] for row in rows}
            meets = [m for m in precise if recall[m] is not None and recall[m] >= INTERIOR_RECALL]
            expected = handed_back_rule(survey["handed_back"], list(dict.fromkeys(meets + precise)), sizes)
            assert (survey["handed_back"] is None) == (key == "paper"), (limb, key)  # the paper's: its own margin
            assert survey["safety_margin_deg"] == expected, (limb, key)
            assert survey["meets_interior_recall"] == (expected in meets), (limb, key)
            shares.append([row["interior_share"] for row in rows])
        assert all(share == shares[0] for share in shares), limb  # the oracle's own share: the same poses
        assert numbers["shipped"]["judged_by"] == "C"
        card = load_limb_model(limb, SHIPPED_NETWORKS).safety_margin
        if card is None:
            assert numbers["shipped"]["card_safety_margin_deg"] is None
        else:
            assert numbers["shipped"]["card_safety_margin_deg"] == pytest.approx(np.degrees(card), rel=1e-5)


def test_gradient_measures_agree_with_their_histograms(report):
    _, document = report
    sizes = document["sizes"]
    low, high = np.searchsorted(NORM_BIN_EDGES, BAND)
    floor = np.searchsorted(NORM_BIN_EDGES, 0.3)
    assert np.allclose(NORM_BIN_EDGES[[low, high, floor]], [*BAND, 0.3])
    for limb, numbers in document["sections"]["smoothness"]["limbs"].items():
        for key in available(numbers):
            m = numbers[key]
            box, near = np.array(m["histogram_box"]), np.array(m["histogram_near"])
            assert box.sum() == m["samples"] == sizes["gradient_samples"]
            assert near.sum() == m["near_samples"]
            if m["near_samples"]:
                assert near[low:high].sum() / near.sum() == pytest.approx(m["near_in_band"], abs=1e-5)
            assert box[floor:].sum() / box.sum() == pytest.approx(m["box_at_least_0.3"], abs=1e-5)
            assert 0.0 <= m["consistent"] <= 1.0 and m["consistency_samples"] <= sizes["consistency_samples"]
            assert m["finite_differences"]["poses"] == sizes["finite_difference_samples"]
        shipped = numbers["shipped"]["finite_differences"]
        assert shipped["median_relative_mismatch"] < 1e-2, limb  # the exact gradient is the gradient


def test_verdict_shares_and_sizes(report):
    _, document = report
    sizes = document["sizes"]
    counts = {
        "projection_uniform_invalid": sizes["projection_poses"],
        "projection_perturbed_valid": sizes["projection_poses"],
        "ik": sizes["ik_targets"],
        "simulation": sizes["simulated_configurations"],
    }
    for limb, numbers in document["sections"]["verdicts"]["limbs"].items():
        model = load_limb_model(limb, SHIPPED_NETWORKS)
        assert numbers["shipped"]["margin"] == pytest.approx(held_margin(model), rel=1e-5)  # the safety margin
        if "margin" in numbers["paper"]:
            assert numbers["paper"]["margin"] == PAPER_MARGIN
        for key in available(numbers):
            for output, count in counts.items():
                entry = numbers[key][output]
                assert entry["poses"] == count, (limb, key, output)
                assert 0.0 <= entry["oracle_valid"] <= 1.0 and 0.0 <= entry["at_margin"] <= 1.0
            for output in ("projection_uniform_invalid", "projection_perturbed_valid", "ik"):
                assert numbers[key][output]["at_margin"] == 1.0, (limb, key, output)  # they keep the margin
        # the simulation section's run is the verdict's: the same oracle-valid share
        simulation = document["sections"]["simulation"]["limbs"][limb]
        assert simulation["learned"]["fraction_oracle_valid"] == numbers["shipped"]["simulation"]["oracle_valid"]
        ik = document["sections"]["ik"]["limbs"][limb]
        assert ik["learned"]["fraction_oracle_valid"] == numbers["shipped"]["ik"]["oracle_valid"]


def test_verdicts_recomputed_from_the_poses_handed_back(report, oracle):
    """One limb, recomputed here with the library's calls on the report's own draws: the same shares."""
    _, document = report
    limb, sizes = "left_leg", QUICK
    model = load_limb_model(limb, SHIPPED_NETWORKS)
    spec, margin = model.spec, held_margin(model)
    ctx = EvalContext(oracle, {limb: model}, sizes, SEED, SHIPPED_NETWORKS)
    numbers = document["sections"]["verdicts"]["limbs"][limb]["shipped"]

    def share(q: np.ndarray) -> float:
        return float(np.mean(spec.in_box(q) & oracle_valid(oracle, spec, q)))

    rng = ctx.rng("verdicts", limb)
    starts = {
        "projection_uniform_invalid": oracle_invalid_poses(oracle, spec, sizes.projection_poses, rng),
        "projection_perturbed_valid": perturbed_valid_poses(oracle, spec, sizes.projection_poses, rng),
    }
    assert not oracle_valid(oracle, spec, starts["projection_uniform_invalid"]).any()
    for key, q0 in starts.items():
        assert share(project_to_valid(model, q0, margin).positions) == pytest.approx(numbers[key]["oracle_valid"])
    solved = solve_ik(model, ik_targets(ctx, spec), margin=margin, restarts=sizes.ik_restarts)
    assert share(solved.positions) == pytest.approx(numbers["ik"]["oracle_valid"])
    run = constraint_satisfaction(
        model, seed=SEED, samples=sizes.simulated_configurations, sample_every=SAMPLE_EVERY,
        episode_steps=sizes.simulation_episode_steps, margin=margin, box_only=False,
    )  # fmt: skip
    assert run.margin == margin and np.all(run.learned == model.value(run.learned_poses))
    assert share(run.learned_poses) == pytest.approx(numbers["simulation"]["oracle_valid"])


def test_the_simulation_repeats_the_learned_limit_over_seeds(report, oracle):
    """Each limb's learned-limit experiment at its margin over seeds SEED, SEED + 1, ...: the first is the
    section's run; the next recomputed here with the library's call on one limb gives the same share."""
    _, document = report
    sizes = document["sizes"]
    for numbers in document["sections"]["simulation"]["limbs"].values():
        repeated = numbers["learned_by_seed"]
        assert repeated["seeds"] == [SEED + k for k in range(sizes["simulation_seeds"])] and len(repeated["seeds"]) > 1
        assert repeated["fraction_oracle_valid"][0] == numbers["learned"]["fraction_oracle_valid"]
        assert repeated["min_deg"][0] == pytest.approx(numbers["learned"]["min_deg"])
        assert repeated["all_fraction_oracle_valid"] == pytest.approx(np.mean(repeated["fraction_oracle_valid"]))
    limb = "right_arm"
    model = load_limb_model(limb, SHIPPED_NETWORKS)
    run = constraint_satisfaction(
        model, seed=SEED + 1, samples=sizes["simulated_configurations"], sample_every=SAMPLE_EVERY,
        episode_steps=sizes["simulation_episode_steps"], margin=held_margin(model), box_only=False,
    )  # fmt: skip
    valid = model.spec.in_box(run.learned_poses) & oracle_valid(oracle, model.spec, run.learned_poses)
    repeated = document["sections"]["simulation"]["limbs"][limb]["learned_by_seed"]
    assert float(np.mean(valid)) == pytest.approx(repeated["fraction_oracle_valid"][1])
    assert np.degrees(run.learned.min()) == pytest.approx(repeated["min_deg"][1])


def test_without_the_paper_networks_their_columns_say_not_available(oracle, tmp_path):
    absent = tmp_path / "no_paper_networks"
    output = tmp_path / "out"
    argv = [
        "--quick", "--seed", str(SEED), "--poseprior", str(oracle.path), "--networks", str(SHIPPED_NETWORKS),
        "--paper-networks", str(absent), "--sections", "margins", "--output", str(output), "--no-progress",
    ]  # fmt: skip
    assert main(argv) == 0
    document = json.loads((output / "report.json").read_text())
    assert document["paper_networks"] == {"not_available": f"no folder {absent}"}
    for numbers in document["sections"]["margins"]["limbs"].values():
        assert numbers["paper"] == {"not_available": f"no folder {absent}"}
        assert numbers["shipped"]["candidates"]
    page = (output / "report.md").read_text()
    assert "not available" in page and f"no folder {absent}" in page
