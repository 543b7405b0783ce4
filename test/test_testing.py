"""testing's own helpers: reserved_domain (a ROS domain held by one process is not handed to another on the
machine) and NodeProcess's node ending with the process that started it."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from human_limits_ros.cli import poll
from human_limits_ros.testing import reserved_domain, running

CANDIDATES = (150, 151)
HOLDER = """
import sys
from pathlib import Path
from human_limits_ros.testing import reserved_domain, running
with reserved_domain((150,), Path(sys.argv[1])) as domain:
    print(domain, flush=True)
    sys.stdin.readline()
"""

# Starts the node (it simulates, so it has a simulation process of its own), prints the node's pid and its
# children's, then dies as a killed test run does.
KILLED_STARTER = """
import os, signal, sys
from pathlib import Path
from human_limits_ros.testing import NodeProcess
node = NodeProcess(int(sys.argv[1])).start(120.0)
pid = node.process.pid
children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
print(pid, *children, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.fixture
def holder(tmp_path: Path):
    """A second process holding domain 150 among the reservations in tmp_path until it is killed."""
    process = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert process.stdout.readline().strip() == "150"
        yield process
    finally:
        process.kill()
        process.wait(10)


def test_a_domain_another_process_holds_is_not_handed_out(holder, tmp_path):
    for _ in range(20):
        with reserved_domain(CANDIDATES, tmp_path) as domain:
            assert domain == 151
    with pytest.raises(RuntimeError, match="no free ROS domain among 150-150: every one is held"), \
            reserved_domain((150,), tmp_path):
        pass


def test_a_reservation_ends_with_its_block_and_with_its_process(holder, tmp_path):
    with reserved_domain(CANDIDATES, tmp_path) as first, pytest.raises(RuntimeError), \
            reserved_domain(CANDIDATES, tmp_path):
        pass  # both held: the holder's and this block's
    with reserved_domain(CANDIDATES, tmp_path) as again:
        assert again == first == 151
    holder.send_signal(signal.SIGKILL)  # the kernel drops a dead process's locks
    holder.wait(10)
    with reserved_domain((150,), tmp_path) as domain:
        assert domain == 150


def test_a_node_ends_with_the_process_that_started_it(domain):
    """A test run killed with SIGKILL leaves no node (nor its simulation process) behind."""
    starter = subprocess.run([sys.executable, "-c", KILLED_STARTER, str(domain)], capture_output=True, text=True,
                             timeout=180)  # fmt: skip
    assert starter.returncode == -signal.SIGKILL, starter.stderr
    pids = [int(pid) for pid in starter.stdout.split()]
    try:
        assert len(pids) >= 2, "the node and its simulation process"
        assert poll(lambda: not any(running(pid) for pid in pids), 30.0)
    finally:
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
