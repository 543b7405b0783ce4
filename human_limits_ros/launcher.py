"""The console script ``human_limits_node``: the simulation process is started first, then the node.

The simulation process (``simulation_process``) is a second interpreter that imports DART, numba and
rclpy (about 2 s) before it can simulate. Started here, before this interpreter imports the node's
modules (about 2 s too), the two import side by side on two cores, and the process waits for its
settings, which the node sends once it has read its parameters. This module imports nothing heavy:
the process's interpreter imports it too (multiprocessing's ``spawn``). Why and what it measured:
docs/reliability.md ("The start").
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
from collections.abc import Sequence
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import NamedTuple

STOP_TIMEOUT = 2.0  # s the process gets to end by itself before it is terminated


class SimulationChild(NamedTuple):
    """The simulation process, started and waiting on its end of ``connection`` for ("start", SimulationStart)."""

    process: BaseProcess
    connection: Connection

    def end(self, started: bool = True) -> None:
        """Tell the process to stop, close the pipe, and wait (SIGTERM if it does not end); harmless if it ended.

        ``started=False``: it never got its start, so it holds nothing but its imports: SIGTERM at once, rather
        than wait for the imports to finish."""
        if not started:
            self.process.terminate()
        if not self.connection.closed:
            with contextlib.suppress(OSError):  # the process is already gone
                self.connection.send(("stop", None))
            self.connection.close()
        self.process.join(STOP_TIMEOUT)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(STOP_TIMEOUT)


def start_simulation_process(name: str = "human_limits_simulation") -> SimulationChild:
    """Spawn the simulation process; it imports its modules, then waits for its start on the pipe."""
    context = multiprocessing.get_context("spawn")  # a fork would copy the node's DDS threads' state
    connection, child = context.Pipe()
    process = context.Process(target=_serve_when_started, args=(child,), name=name, daemon=True)
    process.start()
    child.close()  # the child's end lives in the child alone: its EOF is the node's end
    return SimulationChild(process, connection)


def _serve_when_started(connection: Connection) -> None:
    """The simulation process: import while the node does, then serve the start the node sends (or end)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the node ends this process
    from .simulation_process import serve  # the heavy imports, side by side with the node's

    try:
        command, start = connection.recv()
    except (EOFError, OSError):  # the node ended before it started the simulation
        return
    if command == "start":
        serve(connection, start)


def main(args: Sequence[str] | None = None) -> int:
    """Start the simulation process, then import and run the node (``node.main``), which adopts it.

    Ctrl-C during the imports ends the start quietly once they are done (exit status 0): raised inside
    them, it came out as a traceback, or as an ImportError of an extension module interrupted in its
    initialisation (dartpy's)."""
    # The process inherits the ignored Ctrl-C from its first instruction on (Python keeps an ignored SIGINT),
    # so a Ctrl-C to the whole group cannot interrupt its bootstrap either.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    child = start_simulation_process()
    interrupted: list[int] = []
    signal.signal(signal.SIGINT, lambda number, _frame: interrupted.append(number))
    try:
        from .node import main as node_main  # imported while the simulation process imports

        if interrupted:
            return 0
        # A Ctrl-C from here on still lands in ``interrupted``, until the node's own handlers take over; the node
        # reads it there (a Ctrl-C in this window was once held and never acted on).
        return node_main(args, simulation_child=child, held_signals=interrupted)
    finally:
        child.end(started=False)  # a node that simulated has ended it already (its stop), gracefully
