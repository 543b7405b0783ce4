"""The ``human_limits`` node: the library's learned joint limits as ROS 2 services, and a real-time simulator.

A thin adapter: messages are converted (``joint_map``, numpy) and handed to the
library; nothing here computes limits. Parameters are declared from one table
(``PARAMETERS``) with descriptions and are validated together into an immutable
``Settings`` snapshot, at start and on every runtime change; a callback reads
the snapshot current when it starts, so a change never tears a request.

Services: ``~/check_pose``, ``~/check_batch``, ``~/project_pose``, ``~/solve_ik``
(any number at once: a reentrant callback group on a multi-threaded executor).
Bad input is answered with success=false and a message naming the problem.

With ``simulate.enabled``, a thread steps the simulated limbs in real time and
publishes ``joint_states`` (reliable, depth 10; effort = the torque applied in
the last step), ``~/markers`` and ``/diagnostics``; ``~/effort_command`` sets
the torques of the simulated limbs it names (all of a limb's joints, by name)
until the next command naming them, exploration torques added on top;
``~/reset`` and ``~/set_enforcement`` (std_srvs) control it.

Joint names: every message uses the names of the joint mapping
(``joints.<limb>``, the limb table's names unless remapped) — services,
``joint_states`` and ``~/effort_command`` alike — so a robot with remapped
names only ever sees its own URDF names.

Run: ``human_limits_node --ros-args --params-file config/human_limits.yaml``.
"""

from __future__ import annotations

import array
import functools
import math
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import Marker, MarkerArray

from human_limits_ros.msg import LimbCheck
from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK

from .ik import PAPER_MARGIN, solve_ik
from .joint_map import JointMap
from .limbs import LIMBS, LimbSpec, get_limb
from .model import LimbModel, ModelError, load_limb_model
from .projection import project_to_valid
from .sim import LimbSimulator, RandomTorque, SimulationDiverged
from .sim_experiments import CORRELATION_TIME, EXPLORATION_TORQUE

NODE_NAME = "human_limits"
MARKER_RATE = 30.0  # Hz at most: RViz and Foxglove need no more, and MarkerArrays are big
DIAGNOSTICS_PERIOD = 1.0  # s, the diagnostics convention
MAX_CATCH_UP = 0.1  # s of simulation stepped at most per tick; a longer stall is skipped and counted
EXECUTOR_THREADS = 4


# ---------------------------------------------------------------------------------------------------------
# Parameters: one table, validated into one immutable snapshot.


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter: default, what it does, and the single-value check (cross-checks: Settings)."""

    name: str
    default: Any
    description: str
    requirement: str = ""  # shown as the descriptor's additional_constraints and in refusals
    accept: Callable[[Any], bool] | None = None
    read_only: bool = False

    def check(self, value: Any) -> Any:
        if value is None:
            raise ValueError(f"parameter {self.name}: not set (an empty list [] is no ROS parameter value)")
        if self.accept is not None and not self.accept(value):
            raise ValueError(f"parameter {self.name}: must be {self.requirement}, got {_shown(value)}")
        return value

    def descriptor(self) -> ParameterDescriptor:
        return ParameterDescriptor(
            name=self.name, description=self.description, additional_constraints=self.requirement,
            read_only=self.read_only,
        )  # fmt: skip


def _shown(value: Any) -> str:
    """Arrays as lists: rclpy hands some array parameters over as array.array."""
    return repr(list(value)) if isinstance(value, array.array) else repr(value)


def _finite_numbers(count: int, floor: float = -math.inf, floor_allowed: bool = True) -> Callable[[Any], bool]:
    """A check for ``count`` finite numbers at or (floor_allowed=False) above ``floor``."""

    def accept(value: Any) -> bool:
        numbers = np.asarray(value, dtype=float)
        above = numbers >= floor if floor_allowed else numbers > floor
        return numbers.shape == (count,) and bool(np.all(np.isfinite(numbers) & above))

    return accept


def _limb_list(value: Any) -> bool:
    return len(value) > 0 and set(value) <= set(LIMBS) and len(set(value)) == len(value)


def _parameter_table() -> tuple[ParameterSpec, ...]:
    limbs = list(LIMBS)
    table = [
        ParameterSpec(
            "limbs",
            limbs,
            "Limbs whose services are served; their networks load once at start.",
            f"a non-empty list of distinct limbs from {limbs}",
            _limb_list,
            read_only=True,
        ),
        ParameterSpec(
            "network_directory",
            "",
            "Directory of the <limb>.npz/.json networks; empty = the shipped ones.",
            read_only=True,
        ),
        ParameterSpec(
            "max_batch_size",
            100_000,
            "Most poses one check_batch request may hold; more are refused.",
            "an integer >= 1",
            lambda v: v >= 1,
        ),
        ParameterSpec(
            "ik.margin",
            PAPER_MARGIN,
            "solve_ik with enforce_limits keeps C >= margin (the paper: 0.02).",
            "in [0, 0.5)",
            lambda v: 0.0 <= v < 0.5,
        ),
        ParameterSpec(
            "ik.tolerance",
            0.01,
            "solve_ik succeeds when its end point is this close to the target (m).",
            "> 0 and finite",
            lambda v: 0.0 < v < math.inf,
        ),
        ParameterSpec(
            "ik.restarts",
            8,
            "solve_ik starts from the given pose plus restarts-1 valid poses of the box.",
            "an integer in [1, 64]",
            lambda v: 1 <= v <= 64,
        ),
        ParameterSpec("simulate.enabled", True, "Run the real-time simulation of simulate.limbs.", read_only=True),
        ParameterSpec(
            "simulate.limbs",
            ["left_arm"],
            "Limbs to simulate (each must be served).",
            f"a non-empty list of distinct limbs from {limbs}",
            _limb_list,
            read_only=True,
        ),
        ParameterSpec(
            "simulate.dt",
            0.001,
            "Physics time step (s); each tick steps as many as wall-clock time has advanced.",
            "in (0, 0.01]",
            lambda v: 0.0 < v <= 0.01,
            read_only=True,
        ),
        ParameterSpec(
            "simulate.publish_rate",
            100.0,
            f"joint_states rate (Hz); markers follow at up to {MARKER_RATE:g} Hz, diagnostics at 1 Hz.",
            "in [1, 1000] Hz",
            lambda v: 1.0 <= v <= 1000.0,
        ),
        ParameterSpec(
            "simulate.gravity",
            [0.0, -9.81, 0.0],
            "Gravity in the body frame (m/s^2); +y is up.",
            "3 finite numbers",
            _finite_numbers(3),
            read_only=True,
        ),
        ParameterSpec(
            "simulate.enforce_learned_limits",
            True,
            "Hold the simulated limbs at C >= 0 (false: box limits only); ~/set_enforcement sets it too.",
        ),
        ParameterSpec(
            "simulate.max_effort",
            200.0,
            "effort_command values beyond +-max_effort (N m) are rejected.",
            "> 0 and finite",
            lambda v: 0.0 < v < math.inf,
        ),
        ParameterSpec(
            "simulate.frame_id",
            "human_limits_body",
            "Frame of the markers: the body frame (+y up, the agent faces -z).",
            "non-empty",
            bool,
        ),
        ParameterSpec("simulate.exploration.enabled", True, "Add random torques so the limbs explore their range."),
        ParameterSpec(
            "simulate.exploration.correlation_time",
            CORRELATION_TIME,
            "Correlation time of the random torques (s).",
            "> 0 and finite",
            lambda v: 0.0 < v < math.inf,
        ),
        ParameterSpec(
            "simulate.exploration.seed", 0, "Seed of the random torques (limb i uses seed + i).", read_only=True
        ),
    ]
    for spec in LIMBS.values():
        dofs = ", ".join(spec.dof_names)
        table += [
            ParameterSpec(f"joints.{spec.name}", list(spec.dof_names),
                          f"Your names of the {spec.name} joints, in q order ({dofs}); every message uses them.",
                          f"{spec.n_dof} distinct names, not used by another limb"),
            ParameterSpec(f"ik.bone_lengths.{spec.name}", list(spec.segment_lengths),
                          f"{spec.name} segment lengths for solve_ik (m), root to tip ({', '.join(spec.point_names)}).",
                          f"{len(spec.segment_lengths)} positive numbers",
                          _finite_numbers(len(spec.segment_lengths), floor=0.0, floor_allowed=False)),
            ParameterSpec(f"simulate.initial_positions.{spec.name}", [float(x) for x in spec.neutral],
                          f"{spec.name} pose (rad, q order: {dofs}) at start and on ~/reset.",
                          f"{spec.n_dof} finite numbers inside the training box", _finite_numbers(spec.n_dof)),
            ParameterSpec(f"simulate.exploration.amplitude.{spec.name}", list(EXPLORATION_TORQUE[spec.kind]),
                          f"Standard deviation of the {spec.name} random torque per DOF (N m, q order).",
                          f"{spec.n_dof} numbers >= 0", _finite_numbers(spec.n_dof, floor=0.0)),
        ]  # fmt: skip
    return tuple(table)


PARAMETERS = _parameter_table()
PARAMETERS_BY_NAME = {spec.name: spec for spec in PARAMETERS}


@dataclass(frozen=True)
class SimulationSettings:
    limbs: tuple[str, ...]
    joint_map: JointMap  # the simulated limbs only: effort commands for other joints are refused
    dt: float
    publish_rate: float
    gravity: tuple[float, ...]
    enforce_learned_limits: bool
    max_effort: float
    frame_id: str
    initial_positions: Mapping[str, np.ndarray]
    exploration: bool
    amplitudes: Mapping[str, np.ndarray]
    correlation_time: float
    seed: int


@dataclass(frozen=True)
class Settings:
    """Everything the callbacks read, validated as a whole; replaced, never mutated."""

    joint_map: JointMap
    network_directory: str | None
    max_batch_size: int
    ik_margin: float
    ik_tolerance: float
    ik_restarts: int
    bone_lengths: Mapping[str, np.ndarray]
    simulation: SimulationSettings | None

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> Settings:
        """Validate parameter values (name -> value); ValueError 'parameter <name>: <why>' for the first bad one."""
        value = {name: PARAMETERS_BY_NAME[name].check(values[name]) for name in PARAMETERS_BY_NAME}
        limbs = tuple(value["limbs"])
        try:
            joint_map = JointMap.build(limbs, {limb: value[f"joints.{limb}"] for limb in limbs})
        except ValueError as error:
            raise ValueError(f"parameters joints.*: {error}") from None
        return cls(
            joint_map=joint_map,
            network_directory=value["network_directory"] or None,
            max_batch_size=value["max_batch_size"],
            ik_margin=value["ik.margin"],
            ik_tolerance=value["ik.tolerance"],
            ik_restarts=value["ik.restarts"],
            bone_lengths={limb: np.asarray(value[f"ik.bone_lengths.{limb}"], dtype=float) for limb in limbs},
            simulation=_simulation_settings(value, joint_map) if value["simulate.enabled"] else None,
        )


def _simulation_settings(value: Mapping[str, Any], joint_map: JointMap) -> SimulationSettings:
    limbs = tuple(value["simulate.limbs"])
    unserved = [limb for limb in limbs if limb not in joint_map.limbs]
    if unserved:
        raise ValueError(f"parameter simulate.limbs: {', '.join(unserved)} not among the served limbs")
    if value["simulate.publish_rate"] * value["simulate.dt"] > 1.0:
        raise ValueError(f"parameter simulate.publish_rate: at most 1 / simulate.dt = {1 / value['simulate.dt']:g} Hz, "
                         f"got {value['simulate.publish_rate']:g}")  # fmt: skip
    initial = {}
    for limb in limbs:
        spec, q = get_limb(limb), np.asarray(value[f"simulate.initial_positions.{limb}"], dtype=float)
        if not spec.in_box(q):
            raise ValueError(f"parameter simulate.initial_positions.{limb}: {_outside_box(spec, q)}")
        initial[limb] = q
    return SimulationSettings(
        limbs=limbs,
        joint_map=JointMap.build(limbs, {limb: joint_map.names(limb) for limb in limbs}),
        dt=value["simulate.dt"],
        publish_rate=value["simulate.publish_rate"],
        gravity=tuple(value["simulate.gravity"]),
        enforce_learned_limits=value["simulate.enforce_learned_limits"],
        max_effort=value["simulate.max_effort"],
        frame_id=value["simulate.frame_id"],
        initial_positions=initial,
        exploration=value["simulate.exploration.enabled"],
        amplitudes={limb: np.asarray(value[f"simulate.exploration.amplitude.{limb}"], dtype=float) for limb in limbs},
        correlation_time=value["simulate.exploration.correlation_time"],
        seed=value["simulate.exploration.seed"],
    )


def _outside_box(spec: LimbSpec, q: np.ndarray) -> str:
    outside = (~spec.periodic) & ((q < spec.lower) | (q > spec.upper))
    return "outside the training box in " + ", ".join(
        f"{name} = {x:g} (box [{low:g}, {high:g}])"
        for name, x, low, high in zip(np.array(spec.dof_names)[outside], q[outside], spec.lower[outside],
                                      spec.upper[outside], strict=True)
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------------------
# Message conversion.


def float_array(values: np.ndarray) -> array.array:
    """A float64[] field's own type, filled by one copy (a list would be checked element by element)."""
    converted = array.array("d")
    converted.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return converted


def limb_check(model: LimbModel, names: Sequence[str], q: np.ndarray, with_gradient: bool) -> LimbCheck:
    """The LimbCheck of one pose (n_dof,) of a limb."""
    value, gradient = model.evaluate(q[None], gradient=with_gradient)
    in_box = bool(model.spec.in_box(q))
    return LimbCheck(
        limb=model.name, joint_names=list(names), positions=float_array(q), in_box=in_box,
        value=float(value[0]), valid=in_box and bool(value[0] > 0.0),
        gradient=float_array(gradient[0]) if with_gradient else array.array("d"),
    )  # fmt: skip


def check_verdict(check: LimbCheck) -> str:
    if not check.in_box:
        return "outside the box"
    return "valid" if check.valid else "invalid"


def describe_checks(checks: Sequence[LimbCheck]) -> str:
    """One line for people: each limb's verdict and C."""
    return "; ".join(f"{check.limb} {check_verdict(check)} (C = {check.value:+.4f})" for check in checks)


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
            self.get_logger().error(f"{handler.__name__} failed on a request", exc_info=True)
            response.success, response.message = False, f"internal error: {type(error).__name__}: {error}"
        return response

    return callback


# ---------------------------------------------------------------------------------------------------------
# The node.


class StartupError(RuntimeError):
    """The node cannot start: a bad parameter or network. Printed as one line."""


class HumanLimitsNode(Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        try:
            values = {spec.name: self.declare_parameter(spec.name, spec.default, spec.descriptor()).value
                      for spec in PARAMETERS}  # fmt: skip
            self.settings = Settings.from_parameters(values)
        except (ParameterException, ValueError) as error:
            raise StartupError(str(error)) from None
        try:
            self.models = {limb: load_limb_model(limb, self.settings.network_directory)
                           for limb in self.settings.joint_map.limbs}  # fmt: skip
        except ModelError as error:
            raise StartupError(str(error)) from None
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        services = ReentrantCallbackGroup()  # pure functions of the request: any number may run at once
        self.create_service(CheckPose, "~/check_pose", self._check_pose, callback_group=services)
        self.create_service(CheckBatch, "~/check_batch", self._check_batch, callback_group=services)
        self.create_service(ProjectPose, "~/project_pose", self._project_pose, callback_group=services)
        self.create_service(SolveIK, "~/solve_ik", self._solve_ik, callback_group=services)
        try:
            self.simulation = Simulation(self, self.settings.simulation) if self.settings.simulation else None
        except (ValueError, RuntimeError) as error:  # the simulator refuses a network (e.g. no valid pose)
            raise StartupError(f"simulator: {error}") from None
        served = ", ".join(self.settings.joint_map.limbs)
        simulated = ", ".join(self.settings.simulation.limbs) if self.settings.simulation else "nothing"
        self.get_logger().info(f"serving {served}; simulating {simulated}")

    # -- parameters -----------------------------------------------------------------------------------
    def _parameter_values(self, changes: Sequence[Parameter] = ()) -> dict[str, Any]:
        values = {name: self.get_parameter(name).value for name in PARAMETERS_BY_NAME}
        values.update({change.name: change.value for change in changes if change.name in PARAMETERS_BY_NAME})
        return values

    def _validate_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        try:
            Settings.from_parameters(self._parameter_values(changes))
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
        if limb not in self.models:
            raise ValueError(f"limb {limb!r} is not served by this node; served: {', '.join(settings.joint_map.limbs)}")
        return self.models[limb]

    def _limb_checks(self, settings: Settings, poses: Mapping[str, np.ndarray], with_gradient: bool) -> list[LimbCheck]:
        return [limb_check(self.models[limb], settings.joint_map.names(limb), q, with_gradient)
                for limb, q in poses.items()]  # fmt: skip

    @answers_bad_input
    def _check_pose(self, settings: Settings, request: CheckPose.Request, response: CheckPose.Response) -> None:
        poses = settings.joint_map.split(request.state.name, request.state.position)
        response.limbs = self._limb_checks(settings, poses, request.with_gradient)
        response.valid = all(check.valid for check in response.limbs)
        response.success, response.message = True, describe_checks(response.limbs)

    @answers_bad_input
    def _check_batch(self, settings: Settings, request: CheckBatch.Request, response: CheckBatch.Response) -> None:
        model = self._model(settings, request.limb)
        n_dof = model.spec.n_dof
        positions = np.asarray(request.positions, dtype=float)  # array.array: one copy through the buffer protocol
        if positions.size == 0 or positions.size % n_dof:
            raise ValueError(f"{model.name}: positions must hold N x {n_dof} values (N >= 1, row-major), "
                             f"got {positions.size}")  # fmt: skip
        count = positions.size // n_dof
        if count > settings.max_batch_size:
            raise ValueError(f"batch of {count} poses exceeds max_batch_size = {settings.max_batch_size}")
        poses = positions.reshape(count, n_dof)
        values, gradients = model.evaluate(poses, gradient=request.with_gradient)
        in_box = model.spec.in_box(poses)
        valid = in_box & (values > 0.0)
        response.joint_names = list(settings.joint_map.names(model.name))
        response.values = float_array(values)
        response.in_box = in_box.tolist()
        response.valid = valid.tolist()
        if request.with_gradient:
            response.gradients = float_array(gradients)
        response.success = True
        response.message = f"{count} poses: {int(valid.sum())} valid, {int((~in_box).sum())} outside the box"

    @answers_bad_input
    def _project_pose(self, settings: Settings, request: ProjectPose.Request, response: ProjectPose.Response) -> None:
        state = request.state
        poses = settings.joint_map.split(state.name, state.position)
        projections = {limb: project_to_valid(self.models[limb], q[None], request.margin) for limb, q in poses.items()}
        projected = {limb: projection.positions[0] for limb, projection in projections.items()}
        response.projected = JointState(
            header=state.header, name=list(state.name), velocity=state.velocity, effort=state.effort,
            position=float_array(settings.joint_map.replace(state.name, state.position, projected)),
        )  # fmt: skip
        response.limbs = self._limb_checks(settings, projected, with_gradient=False)
        response.distance = float(np.sqrt(sum(projection.distance[0] ** 2 for projection in projections.values())))
        failed = [limb for limb, projection in projections.items() if not projection.success[0]]
        response.success = not failed
        response.message = (
            f"no pose with C >= {request.margin:g} found near the given one for {', '.join(failed)}; "
            if failed else f"moved {response.distance:.4f} rad; "
        ) + describe_checks(response.limbs)  # fmt: skip

    @answers_bad_input
    def _solve_ik(self, settings: Settings, request: SolveIK.Request, response: SolveIK.Response) -> None:
        model = self._model(settings, request.limb)
        spec = model.spec
        target = np.array([[request.target.x, request.target.y, request.target.z]])
        if not np.all(np.isfinite(target)):
            raise ValueError(f"target must be finite, got {target[0].tolist()}")
        initial = None
        if len(request.initial_positions):
            initial = np.asarray(request.initial_positions, dtype=float)
            if initial.shape != (spec.n_dof,):
                names = ", ".join(settings.joint_map.names(spec.name))
                raise ValueError(f"{spec.name}: initial_positions must hold {spec.n_dof} values ({names}) or none, "
                                 f"got {initial.size}")  # fmt: skip
            initial = initial[None]
        solution = solve_ik(
            model, target, initial, enforce_limits=request.enforce_limits, lengths=settings.bone_lengths[spec.name],
            margin=settings.ik_margin, restarts=settings.ik_restarts,
        )  # fmt: skip
        response.joint_names = list(settings.joint_map.names(spec.name))
        response.positions = float_array(solution.positions[0])
        response.reach_error = float(solution.reach_error[0])
        response.value = float(solution.value[0])
        response.valid = bool(solution.valid[0])
        reached = response.reach_error <= settings.ik_tolerance
        response.success = reached and (response.valid or not request.enforce_limits)
        validity = "valid" if response.valid else "outside the learned limits"
        response.message = (
            f"{spec.end_effector} within {response.reach_error * 1000:.1f} mm of the target" if reached
            else f"target not reached: the closest {'valid ' if request.enforce_limits else ''}pose found "
                 f"leaves the {spec.end_effector} {response.reach_error:.3f} m away"
        ) + f"; pose {validity} (C = {response.value:+.4f})"  # fmt: skip

    def destroy_node(self) -> None:
        if self.simulation:
            self.simulation.stop()
        super().destroy_node()


# ---------------------------------------------------------------------------------------------------------
# The simulation.


@dataclass
class _SimulatedLimb:
    simulator: LimbSimulator
    command: np.ndarray  # N m, q order: applied until the next effort_command naming this limb
    exploration: RandomTorque | None = None  # made by Simulation.configure
    divergences: int = 0


class Simulation:
    """The simulated limbs, stepped in real time by their own thread; commands and services come from the executor.

    The thread wakes at the publish rate, steps as many dt as wall-clock time has advanced since the
    last wake-up (at most MAX_CATCH_UP; a longer stall is skipped and counted as lag), then publishes
    joint_states, and at their lower rates markers and diagnostics.
    """

    def __init__(self, node: HumanLimitsNode, settings: SimulationSettings) -> None:
        self._node = node
        self._lock = threading.Lock()  # one tick's steps against reset, commands and reconfiguration
        self.settings = settings
        self.limbs = {
            limb: _SimulatedLimb(
                simulator=LimbSimulator(limb, dt=settings.dt, model=node.models[limb], gravity=settings.gravity,
                                            enforce_learned_limits=settings.enforce_learned_limits),
                command=np.zeros(get_limb(limb).n_dof),
            )
            for limb in settings.limbs
        }  # fmt: skip
        self.lagged_steps = 0
        self.configure(settings)
        self._reset_all()
        control = MutuallyExclusiveCallbackGroup()  # these change the simulation: one at a time
        self._joint_states = node.create_publisher(JointState, "joint_states", 10)
        self._markers = node.create_publisher(MarkerArray, "~/markers", 10)
        self._diagnostics = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        node.create_subscription(JointState, "~/effort_command", self._on_effort_command, 10, callback_group=control)
        node.create_service(Trigger, "~/reset", self._on_reset, callback_group=control)
        node.create_service(SetBool, "~/set_enforcement", self._on_set_enforcement, callback_group=control)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="human_limits_simulation", daemon=True)
        self._thread.start()

    def configure(self, settings: SimulationSettings) -> None:
        """Apply runtime-changeable settings (enforcement, exploration, rates)."""
        with self._lock:
            previous, self.settings = self.settings, settings
            for index, (limb, simulated) in enumerate(self.limbs.items()):
                simulated.simulator.enforce_learned_limits = settings.enforce_learned_limits
                changed = previous.correlation_time != settings.correlation_time or not np.array_equal(
                    previous.amplitudes[limb], settings.amplitudes[limb]
                )
                if simulated.exploration is None or changed:
                    simulated.exploration = RandomTorque(
                        get_limb(limb), settings.amplitudes[limb], settings.correlation_time, seed=settings.seed + index
                    )

    def _reset_all(self) -> None:
        with self._lock:
            for limb, simulated in self.limbs.items():
                simulated.simulator.reset(self.settings.initial_positions[limb])
                simulated.command = np.zeros_like(simulated.command)
                simulated.divergences = 0
            self.lagged_steps = 0

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    # -- the real-time loop ---------------------------------------------------------------------------
    def _run(self) -> None:
        epoch = deadline = next_diagnostics = time.monotonic()
        stepped = tick = 0
        while not self._stop.is_set():
            settings = self.settings
            now = time.monotonic()
            due = int((now - epoch) / settings.dt) - stepped
            limit = max(1, int(MAX_CATCH_UP / settings.dt))
            if due > limit:
                self.lagged_steps += due - limit
                stepped += due - limit
                due = limit
            try:
                self._step(due)
                self._publish_joint_states()
                if tick % math.ceil(settings.publish_rate / MARKER_RATE) == 0:
                    self._publish_markers()
                if now >= next_diagnostics:
                    self._publish_diagnostics()
                    next_diagnostics = now + DIAGNOSTICS_PERIOD
            except Exception:  # the loop must outlive a bad tick (a DART error, a shutdown race)
                if self._stop.is_set() or not self._node.context.ok():
                    return
                self._node.get_logger().error("simulation tick failed", exc_info=True, throttle_duration_sec=5.0)
            stepped += due
            tick += 1
            deadline = max(deadline + 1.0 / settings.publish_rate, time.monotonic())
            self._stop.wait(deadline - time.monotonic())

    def _step(self, count: int) -> None:
        with self._lock:
            dt = self.settings.dt
            explore = self.settings.exploration
            for limb, simulated in self.limbs.items():
                for _ in range(count):
                    torque = simulated.command + simulated.exploration.sample(dt) if explore else simulated.command
                    try:
                        simulated.simulator.step(torque)
                    except SimulationDiverged as error:
                        simulated.divergences += 1
                        simulated.simulator.reset(self.settings.initial_positions[limb])
                        self._node.get_logger().error(f"{error}: reset to the initial pose")
                        break

    def _publish_joint_states(self) -> None:
        """Positions, velocities and the torque applied in the last step (command + exploration)."""
        states = {limb: simulated.simulator.state for limb, simulated in self.limbs.items()}
        joint_map = self.settings.joint_map
        names, positions = joint_map.join({limb: state.positions for limb, state in states.items()})
        _, velocities = joint_map.join({limb: state.velocities for limb, state in states.items()})
        _, efforts = joint_map.join({limb: state.torque for limb, state in states.items()})
        message = JointState(name=names, position=float_array(positions), velocity=float_array(velocities),
                             effort=float_array(efforts))  # fmt: skip
        message.header.stamp = self._node.get_clock().now().to_msg()
        self._joint_states.publish(message)

    @staticmethod
    def _verdict(simulated: _SimulatedLimb) -> tuple[float, bool]:
        """C at the current pose and whether it is valid.

        C alone decides: the simulator holds the box itself (its joint limits), and a limb resting
        at a box face sits a rounding error outside it, which spec.in_box would call invalid."""
        value = float(simulated.simulator.value)
        return value, value > 0.0

    def _publish_markers(self) -> None:
        stamp = self._node.get_clock().now().to_msg()
        markers = MarkerArray()
        with self._lock:
            for index, (limb, simulated) in enumerate(self.limbs.items()):
                value, valid = self._verdict(simulated)
                points = [Point(x=x, y=y, z=z) for x, y, z in simulated.simulator.joint_positions().tolist()]
                colour = ColorRGBA(r=0.1, g=0.8, b=0.2, a=1.0) if valid else ColorRGBA(r=0.9, g=0.1, b=0.1, a=1.0)
                for kind, scale, offset in ((Marker.LINE_STRIP, 0.04, 0), (Marker.SPHERE_LIST, 0.07, 1)):
                    marker = Marker(type=kind, action=Marker.ADD, ns=limb, id=2 * index + offset, points=points,
                                    color=colour, lifetime=Duration(sec=1))  # fmt: skip
                    marker.header.frame_id, marker.header.stamp = self.settings.frame_id, stamp
                    marker.scale.x = marker.scale.y = marker.scale.z = scale
                    marker.pose.orientation.w = 1.0
                    markers.markers.append(marker)
                label = Marker(type=Marker.TEXT_VIEW_FACING, action=Marker.ADD, ns=limb, id=2 * len(self.limbs) + index,
                               text=f"{limb} C = {value:+.3f}", color=colour, lifetime=Duration(sec=1))  # fmt: skip
                label.header.frame_id, label.header.stamp = self.settings.frame_id, stamp
                label.pose.position = points[-1]
                label.pose.orientation.w = 1.0
                label.scale.z = 0.05
                markers.markers.append(label)
        self._markers.publish(markers)

    def _publish_diagnostics(self) -> None:
        message = DiagnosticArray()
        message.header.stamp = self._node.get_clock().now().to_msg()
        with self._lock:
            for limb, simulated in self.limbs.items():
                value, valid = self._verdict(simulated)
                simulator = simulated.simulator
                fields = {
                    "C": f"{value:.6f}",
                    "valid": str(valid),
                    "violations": str(simulator.violations),
                    "activations": str(simulator.activations),
                    "steps": str(simulator.steps),
                    "sim_time": f"{simulator.time:.3f}",
                    "enforce_learned_limits": str(simulator.enforce_learned_limits),
                    "divergences": str(simulated.divergences),
                    "lagged_steps": str(self.lagged_steps),
                }
                message.status.append(DiagnosticStatus(
                    level=DiagnosticStatus.OK if valid else DiagnosticStatus.WARN,
                    name=f"{NODE_NAME}: {limb}", hardware_id=limb,
                    message=f"{'valid' if valid else 'outside the learned limits'} (C = {value:+.3f})",
                    values=[KeyValue(key=key, value=text) for key, text in fields.items()],
                ))  # fmt: skip
        self._diagnostics.publish(message)

    # -- commands and services ------------------------------------------------------------------------
    def _on_effort_command(self, message: JointState) -> None:
        try:
            efforts = self.settings.joint_map.split(message.name, message.effort, what="efforts")
            limit = self.settings.max_effort
            too_large = [f"{limb} {np.abs(torque).max():g}" for limb, torque in efforts.items()
                         if np.abs(torque).max() > limit]  # fmt: skip
            if too_large:
                raise ValueError(f"efforts beyond simulate.max_effort = {limit:g} N m: {', '.join(too_large)}")
        except ValueError as error:
            self._node.get_logger().warning(f"effort_command rejected: {error}", throttle_duration_sec=1.0)
            return
        with self._lock:
            for limb, torque in efforts.items():
                self.limbs[limb].command = torque

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._reset_all()
        response.success = True
        response.message = "reset " + ", ".join(
            f"{limb} to {np.round(self.settings.initial_positions[limb], 3).tolist()}" for limb in self.limbs
        )
        return response

    def _on_set_enforcement(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        """Goes through the parameter, so simulate.enforce_learned_limits always tells the truth."""
        result = self._node.set_parameters([Parameter("simulate.enforce_learned_limits", value=bool(request.data))])[0]
        response.success, response.message = (
            result.successful,
            result.reason or ("learned limits enforced" if request.data else "box limits only"),
        )
        return response


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``human_limits_node``: spin until interrupted; exit 1 with one line if it cannot start."""
    try:
        rclpy.init(args=args)
    except Exception as error:  # rcl reports bad --ros-args (e.g. an unparsable params file) as RCLError
        print(f"{NODE_NAME}: cannot start: {error}".splitlines()[0], file=sys.stderr)
        return 1
    node = None
    executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
    try:
        node = HumanLimitsNode()
        executor.add_node(node)
        executor.spin()
    except StartupError as error:
        print(f"{NODE_NAME}: cannot start: {error}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
