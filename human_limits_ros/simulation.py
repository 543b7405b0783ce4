"""The simulated limbs stepped in real time, as a ROS bridge: the loop the simulation process runs.

``SimulationLoop`` owns ``sim.LimbSimulator``s and a thread that steps them on a fixed grid, publishing
``joint_states`` (reliable, depth 10; effort = the torque applied in the last step), ``~/markers`` and
``/diagnostics``, and takes ``~/effort_command`` (all of a limb's joints, by name, applied until the next
command naming them, exploration torques added on top). It runs in a process of its own, on a node of
its own under the served node's names (``simulation_process``: why, and the reset / configure protocol).
The simulator's scheme: docs/simulator.md. With a URDF map the limbs stay in their own q and messages
are in the URDF's joints (``JointMap.joint_motion``, ``limb_torque``; docs/urdf.md).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .limbs import get_limb
from .messages import float_array, radians_and_degrees
from .model import LimbModel
from .parameters import MARKER_RATE, SimulationSettings
from .sim import LimbSimulator, RandomTorque, SimulationDiverged, press_into_limits

DIAGNOSTICS_PERIOD = 1.0  # s, the diagnostics convention
PRIORITY = 5  # nice levels the simulation thread asks above the node's other threads (needs CAP_SYS_NICE)
MAX_CATCH_UP = 0.1  # s the ticks may fall behind and catch up; a longer stall is skipped and counted


@dataclass(frozen=True)
class SimulationNames:
    """The served node's fully qualified name (diagnostics name their limbs by it: ``/ns/human_limits: left_arm``)
    and the topics, fully resolved by that node."""

    node: str
    joint_states: str
    markers: str
    effort_command: str
    diagnostics: str = "/diagnostics"


@dataclass
class _SimulatedLimb:
    simulator: LimbSimulator
    command: np.ndarray  # N m, q order: applied until the next effort_command naming this limb
    exploration: RandomTorque | None = None  # made by Simulation.configure
    divergences: int = 0


def _beyond(efforts: Mapping[str, np.ndarray], limit: float) -> list[str]:
    """Each limb whose largest |effort| exceeds ``limit``, as "<limb> <that effort>"."""
    return [f"{limb} {np.abs(effort).max():g}" for limb, effort in efforts.items() if np.abs(effort).max() > limit]


class SimulationLoop:
    """The simulated limbs, stepped in real time by their own thread; effort commands come from the executor.

    The thread ticks on a fixed grid at the publish rate (``_run``): each tick steps the limbs to its time,
    publishes joint_states stamped with it, and at their lower rates markers and diagnostics. A stall
    longer than MAX_CATCH_UP is skipped and counted (skipped_ticks, lagged_steps). The thread asks for
    PRIORITY nice levels above the node's others.
    """

    def __init__(self, node: Node, settings: SimulationSettings, models: Mapping[str, LimbModel],
                 names: SimulationNames) -> None:  # fmt: skip
        self._node, self._names = node, names
        self._lock = threading.Lock()  # one tick's steps against reset, commands and reconfiguration
        for limb in settings.limbs:  # every kernel of a step loaded now, not in the first ticks (a 0.2 s stall)
            press_into_limits(models[limb])
        self.settings = settings
        self.limbs = {
            limb: _SimulatedLimb(
                simulator=LimbSimulator(limb, dt=settings.dt, model=models[limb], gravity=settings.gravity,
                                        enforce_learned_limits=settings.enforce_learned_limits,
                                        margin=settings.margin),
                command=np.zeros(get_limb(limb).n_dof),
            )
            for limb in settings.limbs
        }  # fmt: skip
        self.lagged_steps = self.skipped_ticks = 0
        self._ignored_limbs: set[str] = set()  # served, not simulated limbs whose efforts came and were ignored
        self._published: dict[str, np.ndarray] = {}  # each limb's joint values last published: the next seed
        self.configure(settings)
        self._reset_all()
        self._joint_states = node.create_publisher(JointState, names.joint_states, 10)
        self._markers = node.create_publisher(MarkerArray, names.markers, 10)
        self._diagnostics = node.create_publisher(DiagnosticArray, names.diagnostics, 10)
        node.create_subscription(JointState, names.effort_command, self._on_effort_command, 10)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="human_limits_simulation", daemon=True)
        self._thread.start()

    def configure(self, settings: SimulationSettings) -> None:
        """Apply runtime-changeable settings (enforcement, exploration, rates)."""
        with self._lock:
            previous, self.settings = self.settings, settings
            for index, (limb, simulated) in enumerate(self.limbs.items()):
                simulated.simulator.enforce_learned_limits = settings.enforce_learned_limits
                simulated.simulator.margin = settings.margin
                changed = previous.correlation_time != settings.correlation_time or not np.array_equal(
                    previous.amplitudes[limb], settings.amplitudes[limb]
                )
                if simulated.exploration is None or changed:
                    simulated.exploration = RandomTorque(
                        get_limb(limb), settings.amplitudes[limb], settings.correlation_time, seed=settings.seed + index
                    )

    def reset(self) -> str:
        """Every limb to its initial pose, commands to zero, counters cleared; what was done, in words."""
        self._reset_all()
        return "reset " + ", ".join(
            f"{limb} to {np.round(self.settings.initial_positions[limb], 3).tolist()}" for limb in self.limbs
        )

    def _reset_all(self) -> None:
        with self._lock:
            for limb, simulated in self.limbs.items():
                simulated.simulator.reset(self.settings.initial_positions[limb])
                simulated.command = np.zeros_like(simulated.command)
                simulated.divergences = 0
            self.lagged_steps = self.skipped_ticks = 0

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    # -- the real-time loop ---------------------------------------------------------------------------
    def _run(self) -> None:
        """Tick k of the grid is due at epoch + k / publish_rate: it steps the limbs to that time, publishes and
        waits for the next (a late tick is followed at once by the next, so the rate holds). Ticks further
        behind than MAX_CATCH_UP (a stall) are skipped: their steps are not taken, and both are counted."""
        self._raise_priority()
        epoch, tick, stepped, rate = time.monotonic(), 0, 0, 0.0
        stamp_epoch = self._node.get_clock().now().nanoseconds
        next_diagnostics = epoch
        while not self._stop.is_set():
            settings = self.settings
            if settings.publish_rate != rate:  # the start, or a new rate: a grid from the last tick on
                if rate:
                    epoch += (tick - 1) / rate
                    stamp_epoch += round((tick - 1) / rate * 1e9)
                    tick = 1
                stepped, rate = 0, settings.publish_rate
            now = time.monotonic()
            behind = int((now - epoch) * rate) - tick  # ticks due before this one
            if behind > MAX_CATCH_UP * rate:
                skipped_steps = round((tick + behind) / rate / settings.dt) - stepped
                self.skipped_ticks, self.lagged_steps = self.skipped_ticks + behind, self.lagged_steps + skipped_steps
                tick, stepped = tick + behind, stepped + skipped_steps
            due = round(tick / rate / settings.dt) - stepped
            try:
                self._step(due)
                self._publish_joint_states(stamp_epoch + round(tick / rate * 1e9))
                if tick % math.ceil(rate / MARKER_RATE) == 0:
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
            self._stop.wait(epoch + tick / rate - time.monotonic())

    def _raise_priority(self) -> None:
        """Ask the scheduler to run this thread before the node's others when the cores are busy: PRIORITY nice
        levels up (Linux nice is per thread). Without the privilege it runs at the process's priority."""
        thread = threading.get_native_id()
        nice = os.getpriority(os.PRIO_PROCESS, thread)
        try:
            os.setpriority(os.PRIO_PROCESS, thread, nice - PRIORITY)
        except PermissionError:
            self._node.get_logger().info(f"simulation thread at the node's priority (nice {nice}): raising it by "
                                         f"{PRIORITY} needs CAP_SYS_NICE")  # fmt: skip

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

    def _publish_joint_states(self, stamp: int) -> None:
        """Positions, velocities and the torque applied in the last step (command + exploration), in the map's
        joints: a URDF's from each limb's q, its last published values the seed. ``stamp``: the tick's time (ns
        of the node's clock), the time the state belongs to."""
        states = {limb: simulated.simulator.state for limb, simulated in self.limbs.items()}
        joint_map = self.settings.joint_map
        motion = {limb: joint_map.joint_motion(limb, state.positions, state.velocities, state.torque,
                                               self._published.get(limb))
                  for limb, state in states.items()}  # fmt: skip
        self._published = {limb: values for limb, (values, _, _) in motion.items()}
        names, positions = joint_map.join({limb: values for limb, (values, _, _) in motion.items()})
        _, velocities = joint_map.join({limb: velocity for limb, (_, velocity, _) in motion.items()})
        _, efforts = joint_map.join({limb: effort for limb, (_, _, effort) in motion.items()})
        message = JointState(name=names, position=float_array(positions), velocity=float_array(velocities),
                             effort=float_array(efforts))  # fmt: skip
        message.header.stamp = Time(nanoseconds=stamp, clock_type=self._node.get_clock().clock_type).to_msg()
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
                               text=f"{limb} C = {np.degrees(value):+.1f}°", color=colour,
                               lifetime=Duration(sec=1))  # fmt: skip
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
                    "C_deg": f"{np.degrees(value):.3f}",
                    "margin": f"{simulator.margin:.6f}",
                    "valid": str(valid),
                    "violations": str(simulator.violations),
                    "activations": str(simulator.activations),
                    "steps": str(simulator.steps),
                    "split_steps": str(simulator.splits),
                    "sim_time": f"{simulator.time:.3f}",
                    "enforce_learned_limits": str(simulator.enforce_learned_limits),
                    "divergences": str(simulated.divergences),
                    "lagged_steps": str(self.lagged_steps),
                    "skipped_ticks": str(self.skipped_ticks),
                }
                message.status.append(DiagnosticStatus(
                    level=DiagnosticStatus.OK if valid else DiagnosticStatus.WARN,
                    name=f"{self._names.node}: {limb}", hardware_id=limb,
                    message=f"{'valid' if valid else 'outside the learned limits'} (C = {radians_and_degrees(value)})",
                    values=[KeyValue(key=key, value=text) for key, text in fields.items()],
                ))  # fmt: skip
        self._diagnostics.publish(message)

    # -- commands -------------------------------------------------------------------------------------
    def _on_effort_command(self, message: JointState) -> None:
        try:
            efforts = self.settings.joint_map.split(message.name, message.effort, what="efforts",
                                                    limbs="a simulated limb")  # fmt: skip
            limit = self.settings.max_effort
            too_large = _beyond(efforts, limit)
            if too_large:
                raise ValueError(f"efforts beyond simulate.max_effort = {limit:g} N m: {', '.join(too_large)}")
        except ValueError as error:
            self._node.get_logger().warning(f"effort_command rejected: {error}", throttle_duration_sec=1.0)
            return
        named = set(message.name)
        for limb, names in self.settings.unsimulated.items():
            if limb not in self._ignored_limbs and named.intersection(names):
                self._ignored_limbs.add(limb)  # said once per limb: whole-body commands may name it every time
                self._node.get_logger().warning(
                    f"effort_command: {limb} is served but not simulated (simulate.limbs: "
                    f"{', '.join(self.settings.limbs)}); its efforts are ignored")  # fmt: skip
        joint_map = self.settings.joint_map
        with self._lock:
            torques = {}
            for limb, effort in efforts.items():
                values = self._published.get(limb)
                if values is None:
                    values = joint_map.from_limb(limb, self.limbs[limb].simulator.state.positions)[0]
                torques[limb] = joint_map.limb_torque(limb, values, effort)
            # A URDF's efforts map to the limb's DOFs through (J^T)^+, which grows without bound where J is near
            # singular (the shoulder's Euler singularity, a straight elbow): the limit holds there too.
            too_large = _beyond(torques, limit)
            if not too_large:
                for limb, torque in torques.items():
                    self.limbs[limb].command = torque
        if too_large:
            self._node.get_logger().warning(
                f"effort_command rejected: at the limb's pose the efforts are torques beyond simulate.max_effort = "
                f"{limit:g} N m in its DOFs: {', '.join(too_large)}", throttle_duration_sec=1.0)  # fmt: skip
