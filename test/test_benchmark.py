"""``human-limits-bench --quick`` as make bench runs it: every section prints finite figures beside their targets.

The figures are speeds of this machine; the test asserts that the command runs against a real node and
reports each section, not what the speeds are (docs/benchmarks.md).
"""

from __future__ import annotations

import math
import re
import subprocess

import pytest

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
