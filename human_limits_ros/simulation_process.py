"""The node's simulation, run in a process of its own: ``Simulation`` in the node, ``serve`` in the child.

The child is a second rclpy node, ``<node>_simulation`` in the node's namespace, that runs a
``simulation.SimulationLoop`` on the names the node resolved (so remappings hold) and publishes
joint_states itself: heavy requests in the node no longer share an interpreter (GIL) with its ticks.
The node keeps ``~/reset``, ``~/set_enforcement`` and the ``simulate.*`` parameters and passes them on
over a pipe; the child ends when told, or when the pipe closes because the node died. Why and what it
measured: docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import SetBool, Trigger

from .cli import SERVICE_QOS, spin_until
from .launcher import STOP_TIMEOUT, SimulationChild, start_simulation_process
from .model import ModelError, load_limb_model
from .parameters import SimulationSettings
from .simulation import SimulationLoop, SimulationNames

START_TIMEOUT = 60.0  # s the node waits for the simulation process to be stepping (imports, DART, models)
ANSWER_TIMEOUT = 5.0  # s the node waits for the process to answer a reset or a configure
WATCH_PERIOD = 1.0  # s between the node's looks at whether the process still runs


@dataclass(frozen=True)
class SimulationStart:
    """Everything the simulation process starts from (pickled to it)."""

    names: SimulationNames
    settings: SimulationSettings
    network_directory: str | None  # the node's (model.load_limb_model): the process loads its limbs' networks


class Simulation:
    """The node's side: starts the simulation process, serves ``~/reset`` and ``~/set_enforcement``, passes
    settings on (``configure``) and ends the process (``stop``).

    The process is ``child`` when the launcher started it before the node's imports (``launcher``), else it
    starts here; either way it gets its start at once and loads while the node does. ``wait_until_stepping``
    waits for it (a RuntimeError with the reason if it could not start, for example the simulator refuses a
    network)."""

    def __init__(self, node: Node, settings: SimulationSettings, network_directory: str | None,
                 child: SimulationChild | None = None) -> None:  # fmt: skip
        self._node = node
        names = SimulationNames(node=node.get_fully_qualified_name(),
                                joint_states=node.resolve_topic_name("joint_states"),
                                markers=node.resolve_topic_name("~/markers"),
                                effort_command=node.resolve_topic_name("~/effort_command"))  # fmt: skip
        self._child = child or start_simulation_process()
        with contextlib.suppress(OSError):  # a process that died in its imports: wait_until_stepping says so
            self._child.connection.send(("start", SimulationStart(names, settings, network_directory)))
        self._lock = threading.Lock()  # one exchange on the pipe at a time
        self._stopping = threading.Event()  # set by stop: an end asked for is no news

    def wait_until_stepping(self) -> None:
        """Wait until the process steps and publishes, then serve ``~/reset`` and ``~/set_enforcement``;
        RuntimeError (the process ended) if it cannot."""
        kind, detail = self._answer("ready", START_TIMEOUT)
        if kind != "ready":
            self.stop()
            raise RuntimeError(detail)
        node = self._node
        control = MutuallyExclusiveCallbackGroup()  # these change the simulation: one at a time
        node.create_service(Trigger, "~/reset", self._on_reset, qos_profile=SERVICE_QOS, callback_group=control)
        node.create_service(SetBool, "~/set_enforcement", self._on_set_enforcement, qos_profile=SERVICE_QOS,
                            callback_group=control)  # fmt: skip
        self._watch = node.create_timer(WATCH_PERIOD, self._log_an_end, callback_group=control)

    def ended(self) -> str:
        """Why the process no longer simulates, "" while it runs (set_parameters refuses simulate.* then)."""
        process = self._child.process
        return "" if process.is_alive() else f"the simulation process ended (exit code {process.exitcode})"

    def _log_an_end(self) -> None:
        """Say once, when it happens, that the process has ended: joint_states stop with it."""
        reason = self.ended()
        if reason and not self._stopping.is_set():
            self._watch.cancel()
            self._node.get_logger().error(f"{reason}: no more joint_states; restart the node to simulate again")

    def configure(self, settings: SimulationSettings) -> None:
        """Apply runtime-changeable settings (enforcement, margin, exploration, rates) in the process, and wait
        until it has: a parameter is in effect when set_parameters answers (an effort_command sent right after a
        new simulate.max_effort is judged by it)."""
        with self._lock:
            try:
                self._child.connection.send(("configure", settings))
            except OSError as error:
                self._node.get_logger().error(f"simulate.* not applied, the simulation process is gone: {error}")
                return
            kind, detail = self._answer("configured", ANSWER_TIMEOUT)
        if kind != "configured":
            self._node.get_logger().error(f"simulate.* not confirmed by the simulation process: {detail}")

    def stop(self) -> None:
        self._stopping.set()
        with self._lock:
            self._child.end()

    def _answer(self, expected: str, timeout: float) -> tuple[str, str]:
        """The process's answer ``expected`` or "failed"; a late answer to an earlier command that timed out is
        skipped."""
        deadline = time.monotonic() + timeout
        try:
            while self._child.connection.poll(max(0.0, deadline - time.monotonic())):
                kind, detail = self._child.connection.recv()
                if kind in (expected, "failed"):
                    return kind, detail
        except (EOFError, OSError):
            return "failed", f"the simulation process ended (exit code {self._child.process.exitcode})"
        return "failed", f"the simulation process did not answer within {timeout:g} s"

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            try:
                self._child.connection.send(("reset", None))
            except OSError as error:
                response.success, response.message = False, f"the simulation process is gone: {error}"
                return response
            kind, detail = self._answer("reset", ANSWER_TIMEOUT)
        response.success, response.message = kind == "reset", detail
        return response

    def _on_set_enforcement(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        """Goes through the parameter, so simulate.enforce_learned_limits always tells the truth."""
        result = self._node.set_parameters([Parameter("simulate.enforce_learned_limits", value=bool(request.data))])[0]
        response.success, response.message = (
            result.successful,
            result.reason or ("learned limits enforced" if request.data else "box limits only"),
        )
        return response


def serve(connection: Connection, start: SimulationStart) -> None:
    """The simulation process (started by ``launcher``): a node of its own running the loop until told to stop
    or the pipe closes. It ignores Ctrl-C: the node ends it."""
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    try:
        namespace, name = start.names.node.rsplit("/", 1)  # the served node's, from its fully qualified name
        node = Node(f"{name}_simulation", namespace=namespace or "/", start_parameter_services=False)
        try:
            models = {limb: load_limb_model(limb, start.network_directory) for limb in start.settings.limbs}
            loop = SimulationLoop(node, start.settings, models, start.names)
        except (ModelError, ValueError, RuntimeError) as error:  # the simulator refuses a network (no valid pose)
            _tell(connection, ("failed", str(error)))
            return
        executor, stopped = SingleThreadedExecutor(), threading.Event()
        executor.add_node(node)
        spinner = threading.Thread(target=spin_until, args=(executor, stopped.is_set),
                                   name="human_limits_simulation_executor", daemon=True)  # fmt: skip
        spinner.start()
        if _tell(connection, ("ready", "")):
            _follow(connection, loop)
        loop.stop()
        stopped.set()
        spinner.join(STOP_TIMEOUT)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


def _follow(connection: Connection, loop: SimulationLoop) -> None:
    """Carry out the node's commands until "stop" or the pipe's end."""
    while True:
        try:
            command, argument = connection.recv()
        except (EOFError, OSError):
            return
        if command == "stop":
            return
        if command == "configure":
            loop.configure(argument)
            reply = ("configured", "")
        elif command == "reset":
            reply = ("reset", loop.reset())
        else:
            continue
        if not _tell(connection, reply):
            return


def _tell(connection: Connection, message: tuple[str, str]) -> bool:
    """Send ``message`` to the node; False if it has ended meanwhile (a start that failed in the node too)."""
    try:
        connection.send(message)
    except OSError:  # BrokenPipeError: the node closed its end
        return False
    return True
