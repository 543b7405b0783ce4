"""The CI form of ``make stress`` (docs/reliability.md): two clients and the fuzzer for a few seconds, nothing lost.

``human_limits_ros.stress`` in a child process, as ``make stress`` runs it, with its own node on a
private ROS domain: its exit status says that no request was lost and the node still answered a plain
request at the end. The joint_states rate is a speed, for ``make stress`` to hold (99 Hz) and this test
only to see flowing: on the CI machine it measured 95-100 Hz; that the ticks keep their grid under load
is test_reliability's.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.timeout(180)


def test_a_short_stress_run_loses_nothing_and_the_node_keeps_answering():
    command = [sys.executable, "-m", "human_limits_ros.stress", "--clients", "2", "--seconds", "6", "--warmup", "4",
               "--min-rate", "0"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=150, env=dict(os.environ))
    assert done.returncode == 0, done.stdout + done.stderr
    table = re.findall(r"^\| ((?:fuzz )?\w+) \| ([\d,]+) \| ([\d,]+) \([\d,]+\) \| (\d+) \|", done.stdout, re.MULTILINE)
    rows = {service: tuple(int(count.replace(",", "")) for count in counts) for service, *counts in table}
    assert {"check_pose", "check_batch", "fuzz check_pose", "fuzz check_batch"} <= set(rows), done.stdout
    assert all(lost == 0 for _, _, lost in rows.values())
    assert rows["check_pose"][0] > 100 and rows["fuzz check_pose"][1] > 10  # the load and the fuzzer ran
    rate = float(re.search(r"joint_states: ([\d.]+) Hz by their stamps", done.stdout)[1])
    assert rate > 50.0  # joint_states flowed all along (a stalled simulator publishes nothing)
    assert "lost: 0; the node alive and answering" in done.stdout
