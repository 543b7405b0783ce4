"""``human-limits-bench --quick`` as make bench runs it: every section prints finite figures beside their targets.

The figures are speeds of this machine; the test asserts that the command runs against a real node and
reports each section, not what the speeds are (docs/benchmarks.md).
"""

from __future__ import annotations

import math
import re
import subprocess

import pytest

from human_limits_ros.benchmark import main
from human_limits_ros.oracle import poseprior_available
from human_limits_ros.testing import child_environment, console_script, reserved_domain

pytestmark = pytest.mark.timeout(300)

SECTIONS = ("one left_arm pose with gradient", "10,000 left_arm poses with gradients",
            "100,000 left_arm poses with gradients", "the oracle's own labels", "simulator",
            "projection to the safety margin", "joint_states published by the node's simulator",
            "the node's start")  # fmt: skip


def figure_value(line: str) -> float:
    """The value of a figure's line ``  what  value unit target >= x ok`` (the unit may be empty)."""
    before_target = line.split(" target ")[0].split()
    for token in reversed(before_target[-2:]):
        try:
            return float(token)
        except ValueError:
            continue
    raise AssertionError(f"no value in {line!r}")


def test_the_quick_benchmark_reports_every_section():
    with reserved_domain() as domain:
        done = subprocess.run([console_script("human-limits-bench"), "--quick"], env=child_environment(domain),
                              capture_output=True, text=True, timeout=280)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("human_limits benchmark (--quick): the node in its default configuration")
    starts = [lines.index(title) for title in SECTIONS]
    assert starts == sorted(starts), "sections out of order"
    values = [figure_value(line) for line in lines if re.search(r" target [<>]= ", line)]
    assert len(values) >= 8 and all(math.isfinite(value) and value > 0 for value in values), done.stdout
    assert ("skipped: the pose prior tables" in done.stdout) != poseprior_available()
    assert re.fullmatch(r"all targets met|targets missed: \d+", lines[-1]), lines[-1]


def test_bad_arguments_are_refused_before_any_run(tmp_path, capsys):
    """A missing network folder ended in a traceback after the first sections; --urdf without --bodies ran unused."""
    assert main(["--quick", "--network-directory", str(tmp_path / "none")]) == 2
    assert "human-limits-bench: no network for left_arm" in capsys.readouterr().err
    with pytest.raises(SystemExit) as refused:
        main(["--quick", "--urdf", str(tmp_path / "human.urdf")])
    assert refused.value.code == 2 and "--urdf is read only with --bodies" in capsys.readouterr().err
    assert main(["--bodies", "--urdf", str(tmp_path / "human.urdf")]) == 2
    assert f"--urdf {tmp_path / 'human.urdf'}: no such file" in capsys.readouterr().err
