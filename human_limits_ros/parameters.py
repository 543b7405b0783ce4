"""The node's parameters: one table of declarations, validated together into an immutable ``Settings``.

Each ``ParameterSpec`` holds a default, a description and its check; a numeric range is an ``Interval``,
declared once, which gives the check, the words of a refusal and the descriptor's range that parameter
clients see (DescribeParameters). Cross-checks between parameters live in ``Settings.from_parameters``,
which runs at start and on every change, so a callback always reads one consistent snapshot.
Why the node checks ranges itself rather than rclpy: docs/parameters.md.
"""

from __future__ import annotations

import array
import functools
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from .ik import RESTARTS
from .joint_map import JointMap
from .kinematics import checked_lengths
from .limbs import LIMBS, get_limb
from .model import MARGIN_RANGE, exact_number
from .sim import CORRELATION_TIME, EXPLORATION_TORQUE, MAX_DT
from .urdf_joints import ROS4HRI_LINKS, UrdfJointMap, urdf_joint_map

MARKER_RATE = 30.0  # Hz at most: RViz and Foxglove need no more, and MarkerArrays are big
LARGEST_INTEGER = 2**63 - 1  # a ROS integer parameter is int64


# s: the node's shortest step. A step costs 30-100 us (docs/simulator.md, "Where a step's time goes"), so that a
# shorter one asks for most of a core per limb to keep real time; at 1e-9 s nothing was ever published.
MIN_REAL_TIME_DT = 1e-4


@dataclass(frozen=True)
class Interval:
    """Numbers from ``low`` to ``high`` (open ends excluded, infinite ends meaning: finite), declared once.

    ROS ranges are inclusive and finite: the descriptor shows the closed range, from -DBL_MAX to DBL_MAX
    for infinite ends, and ``contains`` checks the open ends too.
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    unit: str = ""

    def contains(self, values: Any) -> bool:
        """Whether every number of ``values`` (one or an array) lies in the interval."""
        numbers = np.asarray(values, dtype=float)
        above = numbers > self.low if self.low_open else numbers >= self.low
        below = numbers < self.high if self.high_open else numbers <= self.high
        return bool(np.all(np.isfinite(numbers) & above & below))

    def words(self) -> str:
        """The interval as a refusal says it: 'in [0, 0.5)', '> 0 and finite', 'an integer >= 1'."""
        finite = "" if self.integer else " and finite"
        low, high = exact_number(self.low), exact_number(self.high)
        if math.isinf(self.low) and math.isinf(self.high):
            text = "finite"
        elif math.isinf(self.high):
            text = f"{'>' if self.low_open else '>='} {low}{finite}"
        elif math.isinf(self.low):
            text = f"{'<' if self.high_open else '<='} {high}{finite}"
        else:
            text = f"in {'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"
        text = f"an integer {text}" if self.integer else text
        return f"{text} {self.unit}" if self.unit else text

    def range_fields(self) -> dict[str, list]:
        """The descriptor's range field: ``integer_range`` or ``floating_point_range``, closed and finite."""
        if self.integer:
            low = -LARGEST_INTEGER - 1 if math.isinf(self.low) else int(self.low)
            high = LARGEST_INTEGER if math.isinf(self.high) else int(self.high)
            return {"integer_range": [IntegerRange(from_value=low, to_value=high, step=1)]}
        low, high = (max(min(bound, sys.float_info.max), -sys.float_info.max) for bound in (self.low, self.high))
        return {"floating_point_range": [FloatingPointRange(from_value=low, to_value=high, step=0.0)]}


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter: default, what it does, and the single-value check (cross-checks: Settings)."""

    name: str
    default: Any
    description: str
    values: Interval | None = None  # the range of the number, or of each number of an array
    count: int | None = None  # an array of this many numbers
    requirement: str = ""  # further words of the check (``accept``, or a cross-check in Settings)
    accept: Callable[[Any], bool] | None = None
    read_only: bool = False
    needs: str = field(init=False)  # what a refusal says the value must be

    def __post_init__(self) -> None:
        words = self.values.words() if self.values else ""
        if self.count is not None:
            words = f"{self.count} numbers, each {words}"
        object.__setattr__(self, "needs", "; ".join(part for part in (words, self.requirement) if part))

    def check(self, value: Any) -> Any:
        if value is None:
            raise ValueError(f"parameter {self.name}: not set (an empty list [] is no ROS parameter value)")
        accepted = self.accept is None or self.accept(value)
        if self.count is not None:
            accepted = accepted and np.shape(value) == (self.count,)
        if self.values is not None:
            accepted = accepted and self.values.contains(value)
        if not accepted:
            raise ValueError(f"parameter {self.name}: must be {self.needs}, got {_shown(value)}")
        return value

    def declared(self) -> ParameterDescriptor:
        """The descriptor the parameter is declared with: without its range, which the node checks itself."""
        return ParameterDescriptor(name=self.name, description=self.description, additional_constraints=self.needs,
                                   read_only=self.read_only)  # fmt: skip

    def described(self, declared: ParameterDescriptor) -> ParameterDescriptor:
        """What a parameter client sees: the declared descriptor (with its type) and the range."""
        if self.values is None:
            return declared
        return ParameterDescriptor(name=declared.name, type=declared.type, description=declared.description,
                                   additional_constraints=declared.additional_constraints,
                                   read_only=declared.read_only, dynamic_typing=declared.dynamic_typing,
                                   **self.values.range_fields())  # fmt: skip


def _shown(value: Any) -> str:
    """Arrays as lists: rclpy hands some array parameters over as array.array."""
    return repr(list(value)) if isinstance(value, array.array) else repr(value)


def _limb_list(value: Any) -> bool:
    return len(value) > 0 and set(value) <= set(LIMBS) and len(set(value)) == len(value)


POSITIVE = Interval(0.0, low_open=True)


def _parameter_table() -> tuple[ParameterSpec, ...]:
    limbs = list(LIMBS)
    limb_list = f"a non-empty list of distinct limbs from {limbs}"
    table = [
        ParameterSpec("limbs", limbs, "Limbs whose services are served; their networks load once at start.",
                      requirement=limb_list, accept=_limb_list, read_only=True),
        ParameterSpec("network_directory", "", "Directory of the <limb>.npz/.json networks; empty = the shipped ones.",
                      read_only=True),
        ParameterSpec("max_batch_size", 100_000, "Most poses one check_batch request may hold; more are refused.",
                      Interval(1, integer=True)),
        ParameterSpec("ik.tolerance", 0.01, "solve_ik succeeds when its end point is this close to the target (m).",
                      POSITIVE),
        ParameterSpec("ik.restarts", RESTARTS, "solve_ik starts from the given pose and the restarts-1 valid anchor "
                      "poses whose end points lie nearest the target.",
                      Interval(1, 64, integer=True)),
        ParameterSpec("urdf.file", "",
                      "A URDF file of the human model (expanded, not xacro); with it every message uses the URDF's "
                      "joint names and values (docs/urdf.md). Empty: no URDF, the joints.<limb> names.",
                      read_only=True),
        ParameterSpec("urdf.robot_description", "", "The URDF's XML text, instead of urdf.file.", read_only=True),
        ParameterSpec("urdf.links_file", "",
                      f"The links of each limb in the URDF (the format of config/{ROS4HRI_LINKS}); empty = ROS4HRI's, "
                      f"config/{ROS4HRI_LINKS}.", read_only=True),
        ParameterSpec("urdf.id", "",
                      "The value of {id} in the links file: the body id the URDF was expanded with (ROS4HRI: xacro "
                      "id:=<id>), which ends its joint names.", read_only=True),
        ParameterSpec("bodies.enabled", False,
                      "Judge ROS4HRI's tracked bodies: /humans/bodies/<id>/joint_states in, "
                      "/humans/bodies/<id>/joint_limits out; needs the URDF of one body (urdf.*).", read_only=True),
        ParameterSpec("bodies.project", False,
                      "Also publish /humans/bodies/<id>/joint_states_valid: the state projected to the safety margin.",
                      read_only=True),
        ParameterSpec("bodies.with_gradient", False, "Fill the gradient dC/dq_urdf of each joint_limits LimbCheck."),
        ParameterSpec("bodies.discovery_period", 1.0,
                      "How often the ROS graph is searched for bodies that appear or leave (s).",
                      Interval(0.05, 60.0, unit="s"), read_only=True),
        ParameterSpec("simulate.enabled", True, "Run the real-time simulation of simulate.limbs.", read_only=True),
        ParameterSpec("simulate.limbs", ["left_arm"], "Limbs to simulate (each must be served).",
                      requirement=limb_list, accept=_limb_list, read_only=True),
        ParameterSpec("simulate.dt", 0.001,
                      "Physics time step (s); each tick of joint_states steps the limbs to its time.",
                      Interval(MIN_REAL_TIME_DT, MAX_DT, unit="s"), read_only=True),
        ParameterSpec("simulate.publish_rate", 100.0,
                      f"joint_states rate (Hz); markers follow at up to {MARKER_RATE:g} Hz, diagnostics at 1 Hz.",
                      Interval(1.0, 1000.0, unit="Hz")),
        ParameterSpec("simulate.gravity", [0.0, -9.81, 0.0], "Gravity in the body frame (m/s^2); +y is up.",
                      Interval(), count=3, read_only=True),
        ParameterSpec("simulate.enforce_learned_limits", True,
                      "Hold the simulated limbs at C >= simulate.margin (false: box limits only); ~/set_enforcement "
                      "sets it too."),
        ParameterSpec("simulate.margin", 0.0,
                      "The C (radians of distance to the learned limit) the simulated limbs are held at or above.",
                      Interval(*MARGIN_RANGE, unit="rad")),
        ParameterSpec("simulate.max_effort", 200.0, "effort_command values beyond +-max_effort (N m) are rejected.",
                      POSITIVE),
        ParameterSpec("simulate.frame_id", "human_limits_body",
                      "Frame of the markers: the body frame (+y up, the agent faces -z).",
                      requirement="non-empty", accept=bool),
        ParameterSpec("simulate.exploration.enabled", True, "Add random torques so the limbs explore their range."),
        ParameterSpec("simulate.exploration.correlation_time", CORRELATION_TIME,
                      "Correlation time of the random torques (s).", POSITIVE),
        ParameterSpec("simulate.exploration.seed", 0, "Seed of the random torques (limb i uses seed + i).",
                      Interval(0, integer=True), read_only=True),
    ]  # fmt: skip
    for spec in LIMBS.values():
        dofs = ", ".join(spec.dof_names)
        table += [
            ParameterSpec(f"joints.{spec.name}", list(spec.dof_names),
                          f"Your names of the {spec.name} joints, in q order ({dofs}); every message uses them.",
                          requirement=f"{spec.n_dof} distinct names, not used by another limb"),
            ParameterSpec(f"ik.bone_lengths.{spec.name}", list(spec.segment_lengths),
                          f"{spec.name} segment lengths for solve_ik (m), root to tip ({', '.join(spec.point_names)}); "
                          f"with a URDF the URDF's, and this stays unset.",
                          POSITIVE, count=len(spec.segment_lengths)),
            ParameterSpec(f"simulate.initial_positions.{spec.name}", [float(x) for x in spec.neutral],
                          f"{spec.name} pose (rad, q order: {dofs}) at start and on ~/reset.",
                          Interval(), count=spec.n_dof, requirement="inside the training box"),
            ParameterSpec(f"simulate.exploration.amplitude.{spec.name}", list(EXPLORATION_TORQUE[spec.kind]),
                          f"Standard deviation of the {spec.name} random torque per DOF (N m, q order).",
                          Interval(0.0), count=spec.n_dof),
        ]  # fmt: skip
    return tuple(table)


PARAMETERS = _parameter_table()
PARAMETERS_BY_NAME = {spec.name: spec for spec in PARAMETERS}


@dataclass(frozen=True)
class SimulationSettings:
    limbs: tuple[str, ...]
    joint_map: JointMap  # the simulated limbs only: effort commands for other joints are refused
    unsimulated: Mapping[str, tuple[str, ...]]  # served limbs not simulated: their joint names (efforts ignored)
    dt: float
    publish_rate: float
    gravity: tuple[float, ...]
    enforce_learned_limits: bool
    margin: float  # radians of C the limbs are held at or above
    max_effort: float
    frame_id: str
    initial_positions: Mapping[str, np.ndarray]
    exploration: bool
    amplitudes: Mapping[str, np.ndarray]
    correlation_time: float
    seed: int


@dataclass(frozen=True)
class BodySettings:
    project: bool
    with_gradient: bool
    discovery_period: float


@dataclass(frozen=True)
class Settings:
    """Everything the callbacks read, validated as a whole; replaced, never mutated."""

    joint_map: JointMap  # a urdf_joints.UrdfJointMap when a URDF is given
    urdf: str  # where the URDF came from, for people ("" none)
    network_directory: str | None
    max_batch_size: int
    ik_tolerance: float
    ik_restarts: int
    bone_lengths: Mapping[str, np.ndarray]
    simulation: SimulationSettings | None
    bodies: BodySettings | None

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> Settings:
        """Validate parameter values (name -> value); ValueError 'parameter <name>: <why>' for the first bad one."""
        value = {name: PARAMETERS_BY_NAME[name].check(values[name]) for name in PARAMETERS_BY_NAME}
        limbs = tuple(value["limbs"])
        try:
            for limb in LIMBS:  # each limb's names alone, served or not: a value the node takes is a value it checks
                JointMap.build((limb,), {limb: value[f"joints.{limb}"]})
            joint_map = JointMap.build(limbs, {limb: value[f"joints.{limb}"] for limb in limbs})
        except ValueError as error:
            raise ValueError(f"parameters joints.*: {error}") from None
        urdf, joint_map = _urdf_settings(value, limbs, joint_map)
        return cls(
            joint_map=joint_map,
            urdf=urdf,
            network_directory=value["network_directory"] or None,
            max_batch_size=value["max_batch_size"],
            ik_tolerance=value["ik.tolerance"],
            ik_restarts=value["ik.restarts"],
            bone_lengths=_bone_lengths(value, limbs, joint_map),
            simulation=_simulation_settings(value, joint_map) if value["simulate.enabled"] else None,
            bodies=_body_settings(value, joint_map) if value["bodies.enabled"] else None,
        )


def _urdf_settings(value: Mapping[str, Any], limbs: tuple[str, ...], joint_map: JointMap) -> tuple[str, JointMap]:
    """Where the URDF comes from and the map of its joints; without a URDF, "" and the joints.* map."""
    file, text = value["urdf.file"], value["urdf.robot_description"]
    if file and text:
        raise ValueError("parameters urdf.file and urdf.robot_description: give one URDF, not both")
    if not (file or text):
        stray = [name for name in ("urdf.links_file", "urdf.id") if value[name]]
        if stray:
            raise ValueError(f"parameter {stray[0]}: set without a URDF (urdf.file or urdf.robot_description)")
        return "", joint_map
    renamed = [f"joints.{limb}" for limb in limbs if tuple(value[f"joints.{limb}"]) != get_limb(limb).dof_names]
    if renamed:
        raise ValueError(f"parameter {renamed[0]}: with a URDF the joint names are the URDF's; leave joints.* unset")
    try:
        urdf_map = _urdf_map(file, text, value["urdf.links_file"], value["urdf.id"], limbs)
    except ValueError as error:
        raise ValueError(f"parameters urdf.*: {error}") from None
    return (file or "urdf.robot_description"), urdf_map


def _bone_lengths(value: Mapping[str, Any], limbs: tuple[str, ...], joint_map: JointMap) -> dict[str, np.ndarray]:
    """IK's bone lengths per limb: ik.bone_lengths.*, or with a URDF the URDF's own (then ik.bone_lengths.* must
    stay unset: a target in metres is a point the URDF's limb reaches)."""
    if not isinstance(joint_map, UrdfJointMap):
        return {limb: np.asarray(value[f"ik.bone_lengths.{limb}"], dtype=float) for limb in limbs}
    given = [f"ik.bone_lengths.{limb}" for limb in limbs
             if tuple(value[f"ik.bone_lengths.{limb}"]) != get_limb(limb).segment_lengths]  # fmt: skip
    if given:
        raise ValueError(f"parameter {given[0]}: with a URDF the bone lengths are the URDF's; leave "
                         f"ik.bone_lengths.* unset")  # fmt: skip
    try:
        return {limb: checked_lengths(get_limb(limb), joint_map.bone_lengths(limb)) for limb in limbs}
    except ValueError as error:  # two links at one point
        raise ValueError(f"parameters urdf.*: the URDF's bone lengths: {error}") from None


@functools.lru_cache(maxsize=4)
def _urdf_map(file: str, text: str, links_file: str, body_id: str, limbs: tuple[str, ...]) -> JointMap:
    """Built once: the URDF parameters are read only, and every parameter change validates all of them."""
    return urdf_joint_map(file or text, links_file or None, limbs, body_id)


def _body_settings(value: Mapping[str, Any], joint_map: JointMap) -> BodySettings:
    if not isinstance(joint_map, UrdfJointMap):
        raise ValueError("parameter bodies.enabled: needs the URDF of one body (urdf.file or urdf.robot_description, "
                         "e.g. ROS4HRI's human-tpl.xacro expanded with id:=<id>, and urdf.id)")  # fmt: skip
    try:
        joint_map.check_renamable()
    except ValueError as error:
        raise ValueError(f"parameter bodies.enabled: {error} (urdf.id)") from None
    return BodySettings(project=value["bodies.project"], with_gradient=value["bodies.with_gradient"],
                        discovery_period=value["bodies.discovery_period"])  # fmt: skip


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
            raise ValueError(f"parameter simulate.initial_positions.{limb}: {spec.outside_box(q)}")
        initial[limb] = q
    return SimulationSettings(
        limbs=limbs,
        joint_map=joint_map.subset(limbs),
        unsimulated={limb: joint_map.names(limb) for limb in joint_map.limbs if limb not in limbs},
        dt=value["simulate.dt"],
        publish_rate=value["simulate.publish_rate"],
        gravity=tuple(value["simulate.gravity"]),
        enforce_learned_limits=value["simulate.enforce_learned_limits"],
        margin=value["simulate.margin"],
        max_effort=value["simulate.max_effort"],
        frame_id=value["simulate.frame_id"],
        initial_positions=initial,
        exploration=value["simulate.exploration.enabled"],
        amplitudes={limb: np.asarray(value[f"simulate.exploration.amplitude.{limb}"], dtype=float) for limb in limbs},
        correlation_time=value["simulate.exploration.correlation_time"],
        seed=value["simulate.exploration.seed"],
    )


