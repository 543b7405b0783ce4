"""The console script's launcher: the simulation process spawned before the node's imports, and its end when
the node never starts it. Real spawned interpreters; Ctrl-C during a whole start is test_reliability's."""

from __future__ import annotations

import signal
import time

from human_limits_ros.launcher import STOP_TIMEOUT, start_simulation_process


def test_a_simulation_process_whose_node_ends_before_starting_it_ends_by_itself():
    """The pipe's end (the node gone) ends the waiting process with exit status 0; end() is harmless after it."""
    child = start_simulation_process(name="test_launcher_unstarted")
    assert child.process.is_alive()
    child.connection.close()
    child.process.join(60.0)  # its imports first (DART, numba, rclpy): seconds on a busy machine
    assert child.process.exitcode == 0
    child.end()
    assert child.process.exitcode == 0


def test_ending_a_simulation_process_that_never_got_its_start_terminates_it_at_once():
    """end(started=False): SIGTERM at once rather than a wait for its imports; the pipe closed."""
    child = start_simulation_process(name="test_launcher_terminated")
    asked = time.monotonic()
    child.end(started=False)
    assert time.monotonic() - asked < STOP_TIMEOUT
    assert not child.process.is_alive() and child.process.exitcode == -signal.SIGTERM
    assert child.connection.closed
