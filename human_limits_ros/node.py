"""The ``human_limits`` node: the library's learned joint limits as ROS 2 services, and a real-time simulator.

A thin adapter: messages are converted (``joint_map``, ``messages``) and handed to the library;
nothing here computes limits. Parameters (``parameters``) are validated into an immutable snapshot at
start and on every change; a callback reads the snapshot current when it starts, so a change never
tears a request. Services ``~/check_pose``, ``~/check_batch``, ``~/project_pose``, ``~/solve_ik`` run
any number at once (a reentrant group on a multi-threaded executor), heavy ones one at a time (refused as
busy when their turn does not come soon; docs/reliability.md); bad input is answered with
success=false and a message naming the problem. With ``simulate.enabled`` the simulation
(``simulation``) publishes joint_states; with ``bodies.enabled`` tracked bodies are judged (``bodies``).
Every message uses the joint map's names: ``joints.<limb>``, or with ``urdf.*`` a URDF's joints, whose
values the library maps to each limb's q and back (``urdf_joints``; docs/urdf.md).

Run: ``human_limits_node --ros-args --params-file config/human_limits.yaml``.
"""

from __future__ import annotations

import contextlib
import faulthandler
import functools
import os
import signal
import sys
import tempfile
import threading
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from human_limits_ros.msg import LimbCheck
from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK

from .bodies import Bodies
from .cli import BUSY, SERVICE_QOS, spin_until
from .joint_map import JointMap, project_joints, solve_joints_ik
from .launcher import SimulationChild
from .limbs import get_limb
from .messages import (
    beyond_limits_note,
    describe_checks,
    float_array,
    held_note,
    limb_check,
    radians_and_degrees,
    urdf_joints_line,
)
from .model import LimbModel, ModelError, check_margin, load_limb_model
from .parameters import PARAMETERS, PARAMETERS_BY_NAME, Settings
from .projection import start_anchors, valid_anchors
from .simulation_process import Simulation

NODE_NAME = "human_limits"
EXECUTOR_THREADS = 4
SWITCH_INTERVAL = 0.001  # s a thread holds the GIL while others wait (Python's 5 ms delays the simulator's ticks)
STOP_DIAGNOSIS = 10.0  # s after Ctrl-C or SIGTERM before a stop not yet ended dumps the threads' stacks
HEAVY_BATCH = 10_000  # check_batch poses beyond which a request is heavy (tens of ms with gradients)
HEAVY_WAIT = 0.25  # s a heavy request waits for its turn before it is refused as busy (docs/reliability.md)


def answers_bad_input(handler: Callable) -> Callable:
    """Service callback wrapper: a ValueError becomes success=false with its message; the node keeps serving.

    Any other exception is a bug: logged with its traceback and answered as an internal error, so
    that a request never takes the executor down.
    """

    @functools.wraps(handler)
    def callback(self: HumanLimitsNode, request, response):
        try:
            handler(self, self.settings, request, response)
        except ValueError as error:
            response.success, response.message = False, str(error)
        except Exception as error:  # see the docstring
            # rclpy's logger takes no exc_info (a TypeError that took the node down): the traceback as text
            self.get_logger().error(f"{handler.__name__} failed on a request:\n{traceback.format_exc()}")
            response.success, response.message = False, f"internal error: {type(error).__name__}: {error}"
        return response

    return callback


def requested_margin(margin: Sequence[float], model: LimbModel) -> float:
    """A request's optional margin (radians; empty = the limb's safety margin), checked: ValueError if it is not
    finite or means nothing (model.MARGIN_RANGE)."""
    return check_margin(margin[0] if len(margin) else model.default_margin)


class StartupError(RuntimeError):
    """The node cannot start: a bad parameter or network. Printed as one line."""


class HumanLimitsNode(Node):
    def __init__(self, simulation_child: SimulationChild | None = None, **node_options: Any) -> None:
        """``simulation_child``: the simulation process the launcher started (``launcher``), adopted if the node
        simulates and ended if not; without it the node starts one if it simulates."""
        super().__init__(NODE_NAME, **node_options)
        try:
            values = {spec.name: self.declare_parameter(spec.name, spec.default, spec.declared()).value
                      for spec in PARAMETERS}  # fmt: skip
            self.settings = Settings.from_parameters(values)
        except (ParameterException, ValueError) as error:
            raise StartupError(str(error)) from None
        simulation = self.settings.simulation  # its process loads while this one does (simulation_process)
        if simulation:
            self.simulation = Simulation(self, simulation, self.settings.network_directory, simulation_child)
        else:
            self.simulation = None
            if simulation_child:
                simulation_child.end(started=False)
        try:
            self.models = {limb: load_limb_model(limb, self.settings.network_directory)
                           for limb in self.settings.joint_map.limbs}  # fmt: skip
            self._check_simulated_margin(self.settings)
            for model in self.models.values():  # built now, before the threads that search with them; their
                space = self.settings.joint_map.search_model(model)  # anchors drawn while the simulation process
                if self.simulation:  # starts, which the node waits for anyway (without: in the first request)
                    start_anchors(space)
            self._check_projected_bodies(self.settings)
        except (ModelError, ValueError) as error:
            if self.simulation:
                self.simulation.stop()
            raise StartupError(str(error)) from None
        for model in self.models.values():  # now, not in the first requests, while the simulation ticks
            model.load_kernels()
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._heavy_turn = threading.Lock()  # heavy requests run one at a time (_heavy)
        services = ReentrantCallbackGroup()  # pure functions of the request: any number may run at once
        for kind, name, callback in ((CheckPose, "~/check_pose", self._check_pose),
                                     (CheckBatch, "~/check_batch", self._check_batch),
                                     (ProjectPose, "~/project_pose", self._project_pose),
                                     (SolveIK, "~/solve_ik", self._solve_ik)):  # fmt: skip
            self.create_service(kind, name, callback, qos_profile=SERVICE_QOS, callback_group=services)
        try:
            if self.simulation:
                self.simulation.wait_until_stepping()
        except RuntimeError as error:  # e.g. the simulator refuses a network (no valid pose)
            raise StartupError(f"simulator: {error}") from None
        self.bodies = Bodies(self, self.settings.bodies, self.models) if self.settings.bodies else None
        if self.settings.urdf:
            joints = urdf_joints_line(self.settings.joint_map)
            self.get_logger().info(f"joints of the URDF {self.settings.urdf}: {joints}")
        served = ", ".join(self.settings.joint_map.limbs)
        simulated = ", ".join(self.settings.simulation.limbs) if self.settings.simulation else "nothing"
        tracked = "; tracking /humans/bodies/*/joint_states" if self.bodies else ""
        self.get_logger().info(f"serving {served}; simulating {simulated}{tracked}")

    # -- parameters -----------------------------------------------------------------------------------
    def describe_parameter(self, name: str) -> ParameterDescriptor:
        """The declared descriptor with the parameter's range (DescribeParameters answers with it). The range is
        not declared: rclpy would check it before the node's own check and refuse in words of its own."""
        descriptor = super().describe_parameter(name)
        spec = PARAMETERS_BY_NAME.get(name)
        return spec.described(descriptor) if spec is not None else descriptor

    def _parameter_values(self, changes: Sequence[Parameter] = ()) -> dict[str, Any]:
        values = {name: self.get_parameter(name).value for name in PARAMETERS_BY_NAME}
        values.update({change.name: change.value for change in changes if change.name in PARAMETERS_BY_NAME})
        return values

    def _check_simulated_margin(self, settings: Settings) -> None:
        """ValueError if simulate.margin is beyond what a simulated limb's network reaches (as ProjectPose and
        SolveIK refuse such a margin): the limb would be pushed towards a level set that does not exist. A margin
        up to the limb's safety margin is reached by the card's survey, and costs no check."""
        simulation = settings.simulation
        for limb in simulation.limbs if simulation else ():
            model = self.models[limb]
            if simulation.margin > (model.safety_margin or 0.0):
                try:
                    valid_anchors(model, simulation.margin)
                except ValueError as error:
                    raise ValueError(f"parameter simulate.margin: {error}") from None

    def _check_projected_bodies(self, settings: Settings) -> None:
        """ValueError if with bodies.project a limb's joints, within the URDF's limits, reach no pose at the safety
        margin (what joint_states_valid projects to)."""
        if settings.bodies and settings.bodies.project:
            for model in self.models.values():
                try:
                    valid_anchors(settings.joint_map.search_model(model), model.default_margin)
                except ValueError as error:
                    raise ValueError(f"parameter bodies.project: {error}") from None

    def _validate_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        ended = self.simulation.ended() if self.simulation else ""
        if ended and any(change.name.startswith("simulate.") for change in changes):
            return SetParametersResult(successful=False, reason=f"{ended}: simulate.* cannot take effect")
        try:
            self._check_simulated_margin(Settings.from_parameters(self._parameter_values(changes)))
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, _changes: list[Parameter]) -> None:
        self.settings = Settings.from_parameters(self._parameter_values())
        if self.simulation:
            self.simulation.configure(self.settings.simulation)

    # -- services -------------------------------------------------------------------------------------
    def _model(self, settings: Settings, limb: str) -> LimbModel:
        get_limb(limb)  # an unknown name gets the limb table's message
        settings.joint_map.names(limb)  # and an unserved one the map's, naming those served
        return self.models[limb]

    def _limb_checks(self, joint_map: JointMap, values: Mapping[str, np.ndarray], with_gradient: bool
                     ) -> list[LimbCheck]:  # fmt: skip
        """One LimbCheck per limb of joint values (n_joints,) in the map's joints."""
        return [limb_check(joint_map.judge(self.models[limb], v[None], with_gradient), joint_map.names(limb), v)
                for limb, v in values.items()]  # fmt: skip

    @contextlib.contextmanager
    def _heavy(self, what: str) -> Iterator[None]:
        """Heavy requests (solve_ik, check_batch of more than HEAVY_BATCH poses) one at a time, so that the
        simulator and the light requests keep a core; one that waits longer than HEAVY_WAIT is refused as busy."""
        if not self._heavy_turn.acquire(timeout=HEAVY_WAIT):
            raise ValueError(f"{BUSY}{what} waited {HEAVY_WAIT:g} s for its turn (solve_ik and check_batch of "
                             f"more than {HEAVY_BATCH} poses run one at a time); try again")  # fmt: skip
        try:
            yield
        finally:
            self._heavy_turn.release()

    @answers_bad_input
    def _check_pose(self, settings: Settings, request: CheckPose.Request, response: CheckPose.Response) -> None:
        joint_map = settings.joint_map
        values = joint_map.split(request.state.name, request.state.position)
        response.limbs = self._limb_checks(joint_map, values, request.with_gradient)
        response.valid = all(check.valid for check in response.limbs)
        response.safe = all(check.safe for check in response.limbs)
        response.success, response.message = True, describe_checks(response.limbs) + held_note(joint_map, values)

    @answers_bad_input
    def _check_batch(self, settings: Settings, request: CheckBatch.Request, response: CheckBatch.Response) -> None:
        model = self._model(settings, request.limb)
        names = settings.joint_map.names(model.name)
        positions = np.asarray(request.positions, dtype=float)  # array.array: one copy through the buffer protocol
        if positions.size == 0 or positions.size % len(names):
            raise ValueError(f"{model.name}: positions must hold N x {len(names)} values (N >= 1, row-major), got "
                             f"{positions.size}; the columns: {', '.join(names)}")  # fmt: skip
        count = positions.size // len(names)
        if count > settings.max_batch_size:
            raise ValueError(f"batch of {count} poses exceeds max_batch_size = {settings.max_batch_size}")
        with self._heavy(f"a batch of {count} poses") if count > HEAVY_BATCH else contextlib.nullcontext():
            judged = settings.joint_map.judge(model, positions.reshape(count, len(names)), request.with_gradient)
        valid_poses = judged.valid
        response.joint_names = list(names)
        response.values = float_array(judged.value)
        response.in_box = judged.in_box.tolist()
        response.valid = valid_poses.tolist()
        response.safety_margin = judged.margin
        response.safe = judged.safe.tolist()
        if request.with_gradient:
            response.gradients = float_array(judged.gradient)
        response.success = True
        response.message = (f"{count} poses: {int(valid_poses.sum())} valid, {int((~judged.in_box).sum())} outside "
                            f"the box")  # fmt: skip

    @answers_bad_input
    def _project_pose(self, settings: Settings, request: ProjectPose.Request, response: ProjectPose.Response) -> None:
        state, joint_map = request.state, settings.joint_map
        values = joint_map.split(state.name, state.position)
        for field in ("velocity", "effort"):  # handed back as given, so they must be a JointState's
            given = len(getattr(state, field))
            if given not in (0, len(state.name)):
                raise ValueError(f"state.{field} must be empty or hold one value per name ({len(state.name)}), "
                                 f"got {given}")  # fmt: skip
        margins = {limb: requested_margin(request.margin, self.models[limb]) for limb in values}
        projections = {limb: project_joints(self.models[limb], joint_map, v, margins[limb])
                       for limb, v in values.items()}  # fmt: skip
        projected = {limb: projection.values[0] for limb, projection in projections.items()}
        response.projected = JointState(
            header=state.header, name=list(state.name), velocity=state.velocity, effort=state.effort,
            position=float_array(joint_map.replace(state.name, state.position, projected)),
        )  # fmt: skip
        response.limbs = [limb_check(projection.judgement, joint_map.names(limb), projected[limb])
                          for limb, projection in projections.items()]  # fmt: skip
        response.distance = float(np.sqrt(sum(projection.distance[0] ** 2 for projection in projections.values())))
        failed = [limb for limb, projection in projections.items() if not projection.success[0]]
        response.success = not failed
        reachable = " that the URDF's joints reach" if settings.urdf else ""
        response.message = (
            f"no pose at the margin{reachable} found near the given one for "
            + ", ".join(f"{limb} (C >= {radians_and_degrees(margins[limb])})" for limb in failed) + "; "
            if failed else f"moved {response.distance:.4f} rad ({np.degrees(response.distance):.2f}°); "
        ) + describe_checks(response.limbs) + held_note(joint_map, values)  # fmt: skip
        response.message += beyond_limits_note(joint_map, values)

    @answers_bad_input
    def _solve_ik(self, settings: Settings, request: SolveIK.Request, response: SolveIK.Response) -> None:
        model = self._model(settings, request.limb)
        spec, joint_map = model.spec, settings.joint_map
        names = joint_map.names(spec.name)
        target = np.array([request.target.x, request.target.y, request.target.z])
        if not np.all(np.isfinite(target)):
            raise ValueError(f"target must be finite, got {target.tolist()}")
        initial = None
        if len(request.initial_positions):
            initial = np.asarray(request.initial_positions, dtype=float)
            if initial.shape != (len(names),):
                raise ValueError(f"{spec.name}: initial_positions must hold {len(names)} values ({', '.join(names)}) "
                                 f"or none, got {initial.size}")  # fmt: skip
            joint_map.split(names, initial, what="initial_positions")  # ValueError naming a NaN or inf joint
        margin = requested_margin(request.margin, model)
        with self._heavy("solve_ik"):
            solution = solve_joints_ik(model, joint_map, target, initial, request.enforce_limits,
                                       settings.bone_lengths[spec.name], margin, settings.ik_restarts)  # fmt: skip
        response.margin = margin if request.enforce_limits else 0.0
        response.joint_names = list(names)
        response.positions = float_array(solution.values)
        response.reach_error = solution.reach_error
        response.value = float(solution.judgement.value[0])
        response.valid = bool(solution.judgement.valid[0])
        reached = response.reach_error <= settings.ik_tolerance
        response.success = reached and (response.value >= margin or not request.enforce_limits)
        validity = "valid" if response.valid else "outside the learned limits"
        response.message = (
            f"{spec.end_effector} within {response.reach_error * 1000:.1f} mm of the target" if reached
            else f"target not reached: the closest {'valid ' if request.enforce_limits else ''}pose found "
                 f"leaves the {spec.end_effector} {response.reach_error:.3f} m away"
        ) + f"; pose {validity} (C = {radians_and_degrees(response.value)})"  # fmt: skip
        response.message += held_note(joint_map, [spec.name])

    def destroy_node(self) -> None:
        """The node's entities first, then the simulation process (it may take a second to end: requests that
        come meanwhile must find no service of a node half torn down)."""
        if self.bodies:
            self.bodies.stop()
        super().destroy_node()
        if self.simulation:
            self.simulation.stop()


@contextlib.contextmanager
def rcl_complaints_held() -> Iterator[list[str]]:
    """Hold back what rcl writes to stderr meanwhile; on the way out the yielded list gets it as its one item.
    On bad --ros-args rcl logs a line of its own before raising, and a start's failure is to be one line."""
    held: list[str] = []
    with tempfile.TemporaryFile() as file:
        stderr = os.dup(2)
        os.dup2(file.fileno(), 2)
        try:
            yield held
        finally:
            os.dup2(stderr, 2)
            os.close(stderr)
            file.seek(0)
            held.append(file.read().decode(errors="replace"))


def interrupted(_signal: int, _frame: Any) -> None:
    """Ctrl-C or SIGTERM: the main thread leaves its spin and shuts down in order."""
    raise KeyboardInterrupt


def main(
    args: Sequence[str] | None = None,
    simulation_child: SimulationChild | None = None,
    held_signals: list[int] | None = None,
) -> int:
    """The node's process (the console script ``human_limits_node`` runs it from ``launcher``, with the
    simulation process already started): spin until interrupted; exit 1 with one line if it cannot start.

    Ctrl-C and SIGTERM are Python's, not rclpy's: rclpy's signal thread triggers the executor's guard
    condition while the main thread, already interrupted, destroys it (a segmentation fault in 5 of
    about 80 stops here); spinning in slices (spin_until) lets the interrupt reach the main thread.
    During ``rclpy.init`` they are held in ``held_signals`` (the launcher's, which holds them during the
    imports) and acted on once the node's handlers are in place: the node then stops at once (exit 0)."""
    pending = [] if held_signals is None else held_signals
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda caught, _frame: pending.append(caught))
    try:
        with rcl_complaints_held() as held:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        sys.stderr.write(held[0])
    except Exception as error:  # rcl reports bad --ros-args (e.g. an unparsable params file) as RCLError
        print(f"{NODE_NAME}: cannot start: {error}".splitlines()[0], file=sys.stderr)
        return 1
    node = None
    sys.setswitchinterval(SWITCH_INTERVAL)
    # Both set here, not left to Python: a process started with SIGINT ignored (a shell's background job,
    # nohup) keeps it ignored, and such a node would not stop on the Ctrl-C a launcher or a test sends it.
    signal.signal(signal.SIGINT, interrupted)
    signal.signal(signal.SIGTERM, interrupted)
    executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
    try:
        if pending:  # Ctrl-C or SIGTERM before the handlers: stop as they would have
            raise KeyboardInterrupt
        node = HumanLimitsNode(simulation_child)
        executor.add_node(node)
        spin_until(executor, lambda: not rclpy.ok())
    except StartupError as error:
        print(f"{NODE_NAME}: cannot start: {error}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # Ctrl-C or SIGTERM again is ignored from here on, as ros2 launch ignores a second Ctrl-C: raised, it
        # would cut the stop short (a traceback, exit status -2). SIG_IGN, not a handler of Python's: Python
        # restores its handlers' signals to the default (death) as the interpreter ends.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        # A stop that outlasts STOP_DIAGNOSIS writes every thread's stack to stderr; a stop in time says nothing.
        faulthandler.dump_traceback_later(STOP_DIAGNOSIS)
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
