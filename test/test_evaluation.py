"""The evaluation report end to end in quick mode (CI): its files, its sections, and the same numbers again
for the same seed. Runs the command as a user does, in a child process.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from human_limits_ros.evaluation import main
from human_limits_ros.evaluation.report import SECTIONS
from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import SHIPPED_NETWORKS

RERUN_SECTIONS = ("classification", "simulation", "ik", "boundary_errors", "mirroring")  # deterministic and cheap


def run_eval(output: Path, oracle, *extra: str) -> dict:
    """``python -m human_limits_ros.evaluation --quick`` into output; returns report.json."""
    command = [
        sys.executable,
        "-m",
        "human_limits_ros.evaluation",
        "--quick",
        "--seed",
        "3",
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
    assert document["mode"] == "quick" and document["seed"] == 3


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


def test_missing_oracle_tables_exit_with_a_clear_message(tmp_path, capsys):
    assert main(["--quick", "--poseprior", str(tmp_path), "--output", str(tmp_path / "out")]) == 2
    assert "jointAngleModel_v2.mat" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
