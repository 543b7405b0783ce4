"""The simulation experiments of Jiang & Liu (ICRA 2018), Sec. V-B, as functions returning plain results.

Each takes a LimbModel (its limb picks the simulator) and a size; the random
ones take a seed. Used by the tests, the evaluation report and the benchmark:
- ``constraint_satisfaction``: C along random-torque trajectories, learned limits vs box only (Fig. 6);
- ``pose_dependent_range``: elbow/knee flexion reached at two held parent poses, against a scan of the
  model along that DOF (Figs. 7, 8);
- ``shoulder_unlocking``: elbow torque with the arm behind the back and the shoulder passive (Fig. 9);
- ``stability``: long runs of strong random torques, energy per window;
- ``simulator_benchmark``: steps per second on and off, and the share spent evaluating the network.
The simulator and what these runs measured: docs/simulator.md.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .kinematics import axis_rotation
from .limbs import FLEXION_DOF, LIMBS, wrapped_difference
from .model import LimbModel, load_limb_model
from .sampling import rejection_sample
from .sim import (
    CORRELATION_TIME,
    EXPLORATION_TORQUE,
    LimbSimulator,
    RandomTorque,
    SimulationDiverged,
    press_into_limits,
)

START_MARGIN = 0.05  # C that random start poses must clear
# Exploration runs, from their own starts, that simulator_benchmark spreads its steps over. Eight were too few to
# stand for the limb: the left arm's first eight evaluate the network 0.80 times a step, the next sixteen 0.65,
# and the enforced / box-only ratio over the eight lay 0.09-0.14 above that over all 24 (docs/benchmarks.md).
BENCHMARK_EPISODES = 24
MODES = ("on", "off")  # simulator_benchmark: the learned limit enforced, and the box limits alone

# Parent poses held fixed for the pose-dependent range (project coordinates, left limb; the flexion entry is
# scanned). +q1 is adduction, +q2 extension, +q3 external rotation. Upper arm beside the torso (20 degrees
# abducted, clear of the body), or behind it (extended 60 degrees, rotated out 30): the oracle gives the
# elbow 0-179 and 5-37 degrees there, the paper's 180 and 35. Hip abducted 45 degrees, or flexed 60: the
# oracle gives the knee 0-105 and 0-151 degrees (the paper: 125 and 165).
RANGE_POSES = {
    "arm": {
        "upper arm beside the torso": (2.0 * np.pi - np.radians(20.0), 0.0, 0.0, 0.0),
        "upper arm behind the torso": (0.0, np.radians(60.0), np.radians(30.0), 0.0),
    },
    "leg": {
        "hip abducting": (2.0 * np.pi - np.radians(45.0), 0.0, 0.0, 0.0, 0.0, 0.0),
        "hip flexing": (0.0, 2.0 * np.pi - np.radians(60.0), 0.0, 0.0, 0.0, 0.0),
    },
}
FLEXION_TORQUE = {"arm": 5.0, "leg": 15.0}  # N m: above gravity on the forearm (~2) and the shank (~7)
HOLD_STIFFNESS = 1e5  # N m/rad, implicit (stable at any stiffness): the held joints give a fraction of a degree
HOLD_DAMPING = 100.0  # N m s/rad on the held DOFs, so that the stiff hold does not ring
BEHIND_THE_BACK = RANGE_POSES["arm"]["upper arm behind the torso"][:3]
# Fig. 9 starts where the arm behind the back still lets the elbow flex some way: the nominal extension
# can lie at the very edge of a network's behind-the-back set (a sliver of elbow range, next to a local
# maximum of the elbow's limit over the shoulder, where the shoulder has nothing to give), so the start is
# taken at the most extended shoulder, scanned down from the nominal one, whose valid elbow interval is
# at least this wide.
UNLOCKING_ELBOW_RANGE = np.pi / 4  # rad
UNLOCKING_EXTENSION_STEP = np.radians(1.0)
STABILITY_SAMPLE_EVERY = 10  # steps between the energy and C samples of a stability run


def random_valid_poses(model: LimbModel, count: int, rng: np.random.Generator, margin: float = START_MARGIN):
    """(count, n_dof) uniform samples of the box with C > margin (rejection sampling)."""

    def draw() -> np.ndarray:
        batch = model.spec.sample_box(4 * count + 64, rng)
        return batch[model.value(batch) > margin]

    return rejection_sample(count, draw)


# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Satisfaction:
    """C at configurations sampled along random-torque trajectories, with and without the learned limit."""

    limb: str
    samples: int  # per mode
    learned: np.ndarray  # (samples,) C with the learned constraint enforced (box too)
    box_only: np.ndarray  # (samples,) C with the box limits only (empty if that mode was not run)
    restarts: int  # trajectories restarted because the state diverged (both modes)
    margin: float = 0.0  # the C the learned constraint held
    learned_poses: np.ndarray | None = None  # (samples, n_dof) the configurations themselves
    box_only_poses: np.ndarray | None = None


def _sampled_trajectories(
    sim: LimbSimulator, starts: np.ndarray, torques: list[RandomTorque], samples: int, sample_every: int,
    episode_steps: int,
) -> tuple[np.ndarray, int]:  # fmt: skip
    """One trajectory per start pose, every sample_every-th pose kept until ``samples``; a diverged one restarts."""
    poses, kept, restarts = np.empty((samples, sim.spec.n_dof)), 0, 0
    for start, source in zip(starts, torques, strict=True):
        sim.reset(start)
        for step in range(1, min(episode_steps, (samples - kept) * sample_every) + 1):
            try:
                sim.step(source.sample(sim.dt))
            except SimulationDiverged:
                restarts += 1
                sim.reset(start)
            if step % sample_every == 0:
                poses[kept] = sim.state.positions
                kept += 1
    return poses[:kept], restarts


def constraint_satisfaction(
    model: LimbModel, seed: int = 0, samples: int = 40_000, sample_every: int = 5, episode_steps: int = 20_000,
    amplitude: Sequence[float] | None = None, margin: float = 0.0, box_only: bool = True,
) -> Satisfaction:  # fmt: skip
    """Random joint torques from random valid poses, the same torques and poses in both modes (Fig. 6).

    C is the model's own value at the sampled poses. Trajectories of episode_steps steps (dt = 1 ms)
    start at fresh poses with C above START_MARGIN and the margin, so that the samples cover the box, not
    one basin. The learned constraint holds C >= margin (the simulator's); ``box_only=False`` skips the run
    with the box limits only."""
    spec = model.spec
    per_episode = episode_steps // sample_every
    episodes = -(-samples // per_episode)
    rng = np.random.default_rng(seed)
    starts = random_valid_poses(model, episodes, rng, max(START_MARGIN, margin))
    amplitude = EXPLORATION_TORQUE[spec.kind] if amplitude is None else amplitude
    poses, restarts = {}, 0
    for enforce in (True, False) if box_only else (True,):
        sim = LimbSimulator(spec.name, model=model, enforce_learned_limits=enforce, margin=margin)
        torques = [RandomTorque(spec, amplitude, CORRELATION_TIME, seed=(seed, e)) for e in range(episodes)]
        poses[enforce], restarted = _sampled_trajectories(sim, starts, torques, samples, sample_every, episode_steps)
        restarts += restarted
    values = {enforce: model.value(q) for enforce, q in poses.items()}
    empty = np.zeros(0)
    return Satisfaction(spec.name, len(values[True]), values[True], values.get(False, empty), restarts, margin,
                        poses[True], poses.get(False))  # fmt: skip


# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointRange:
    """How far the elbow/knee flexes at one held parent pose, simulated and read from the model."""

    label: str
    start: float  # flexion angle the simulation starts from (rad): the low end of the valid range
    simulated_max: float  # largest flexion reached under the flexing torque (rad)
    model_range: tuple[float, float]  # the largest contiguous valid interval along the flexion DOF (rad)
    held_drift: float  # largest displacement of a held DOF during the run (rad)
    min_value: float  # lowest C along the simulated run
    # The same interval at the pose of simulated_max: the push moves the held joints a little, and where the
    # held pose sits at an edge of the oracle's 3-degree bins, a quarter degree moves the limit by degrees.
    model_range_at_max: tuple[float, float] = (np.nan, np.nan)


def valid_interval(model: LimbModel, pose: np.ndarray, dof: int, points: int) -> tuple[float, float]:
    """The largest contiguous interval of ``dof`` (scanned over its box) where C > 0, the rest fixed."""
    spec = model.spec
    angles = np.linspace(spec.lower[dof], spec.upper[dof], points)
    poses = np.repeat(np.asarray(pose, dtype=float)[None], points, axis=0)
    poses[:, dof] = angles
    valid = np.concatenate([[False], model.value(poses) > 0.0, [False]])
    edges = np.flatnonzero(np.diff(valid.astype(int)))
    if len(edges) == 0:
        return (np.nan, np.nan)
    starts, ends = edges[::2], edges[1::2] - 1
    longest = np.argmax(ends - starts)
    return float(angles[starts[longest]]), float(angles[ends[longest]])


def pose_dependent_range(model: LimbModel, scan_points: int = 1801, duration: float = 1.5) -> list[JointRange]:
    """Flex the elbow (arm) or knee (leg) with the parent joints held at the two poses of RANGE_POSES.

    The run starts at the low end of the model's largest valid interval along the DOF (plus a degree)
    and a constant flexing torque drives it until the learned limit stops it; simulated_max should meet
    the interval's high end, up to the small drift the push causes in the held joints."""
    spec = model.spec
    held = [dof for dof in range(spec.n_dof) if dof != FLEXION_DOF]
    damping = np.where(np.arange(spec.n_dof) == FLEXION_DOF, 0.3, HOLD_DAMPING)
    results = []
    for label, pose in RANGE_POSES[spec.kind].items():
        pose = np.asarray(pose) * spec.mirror_signs
        low, high = valid_interval(model, pose, FLEXION_DOF, scan_points)
        if np.isnan(low):
            results.append(JointRange(label, np.nan, np.nan, (low, high), np.nan, np.nan))
            continue
        start = pose.copy()
        start[FLEXION_DOF] = min(low + np.radians(1.0), 0.5 * (low + high))
        sim = LimbSimulator(spec.name, model=model, damping=damping)
        sim.reset(start)
        sim.hold(held, HOLD_STIFFNESS)
        torque = np.zeros(spec.n_dof)
        torque[FLEXION_DOF] = FLEXION_TORQUE[spec.kind]
        reached, drift, lowest, at_max = start[FLEXION_DOF], 0.0, sim.value, start
        for _ in range(round(duration / sim.dt)):
            sim.step(torque)
            q = sim.state.positions
            if q[FLEXION_DOF] > reached:
                reached, at_max = q[FLEXION_DOF], q
            drift = max(drift, float(np.max(np.abs(wrapped_difference(q[held], start[held])))))
            lowest = min(lowest, sim.value)
        results.append(JointRange(label, float(start[FLEXION_DOF]), float(reached), (low, high), drift,
                                  float(lowest), valid_interval(model, at_max, FLEXION_DOF, scan_points)))  # fmt: skip
    return results


# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UnlockingRun:
    shoulder_rotation: float  # rotation of the upper arm between start and end (rad, geodesic)
    max_elbow: float  # rad
    min_value: float  # lowest C along the run
    final_value: float


@dataclass(frozen=True)
class ShoulderUnlocking:
    """Elbow torque, arm behind the back, shoulder passive (no gravity), with and without the learned limit."""

    start: np.ndarray
    learned: UnlockingRun
    box_only: UnlockingRun
    start_elbow_interval: tuple[float, float] = (np.nan, np.nan)  # the model's valid elbow angles at the start


def _shoulder_rotation(q: np.ndarray) -> np.ndarray:
    """R = Rz(q1) Rx(-q2) Ry(q3) of the conventions (canonical coordinates)."""
    return axis_rotation(2, q[0]) @ axis_rotation(0, -q[1]) @ axis_rotation(1, q[2])


def shoulder_unlocking(model: LimbModel, duration: float = 2.0, elbow_torque: float = 5.0) -> ShoulderUnlocking:
    """Paper Fig. 9: with the learned limit the passive upper arm gives way so the elbow can keep flexing;
    with the box only it stays put and the elbow flexes into invalid poses. Gravity is off, so the shoulder
    moves only through the elbow's reaction and the constraint's push."""
    spec = model.spec
    if spec.kind != "arm":
        raise ValueError(f"shoulder unlocking needs an arm, got {spec.name}")
    nominal = np.array([*BEHIND_THE_BACK, 0.0])  # canonical coordinates
    for extension in np.arange(nominal[1], 0.0, -UNLOCKING_EXTENSION_STEP):
        shoulder = np.array([nominal[0], extension, *nominal[2:]]) * spec.mirror_signs
        low, high = valid_interval(model, shoulder, FLEXION_DOF, 1801)
        if high - low >= UNLOCKING_ELBOW_RANGE:  # False while no valid angle (NaN)
            break
    else:
        raise ValueError(f"{spec.name}: the model finds no valid elbow range of {np.degrees(UNLOCKING_ELBOW_RANGE):.0f}"
                         " degrees with the arm behind the back")  # fmt: skip
    start = shoulder.copy()
    start[FLEXION_DOF] = low + 0.25 * (high - low)
    runs = {}
    for enforce in (True, False):
        sim = LimbSimulator(spec.name, model=model, enforce_learned_limits=enforce, gravity=(0.0, 0.0, 0.0))
        sim.reset(start)
        torque = np.zeros(spec.n_dof)
        torque[FLEXION_DOF] = elbow_torque
        max_elbow, lowest = start[FLEXION_DOF], sim.value
        for _ in range(round(duration / sim.dt)):
            sim.step(torque)
            max_elbow = max(max_elbow, sim.state.positions[FLEXION_DOF])
            lowest = min(lowest, sim.value)
        end = sim.positions
        before, after = _shoulder_rotation(spec.to_canonical(start)), _shoulder_rotation(spec.to_canonical(end))
        cosine = np.clip((np.trace(before.T @ after) - 1.0) / 2.0, -1.0, 1.0)
        runs[enforce] = UnlockingRun(float(np.arccos(cosine)), float(max_elbow),
                                     float(lowest), float(sim.value))  # fmt: skip
    return ShoulderUnlocking(start, runs[True], runs[False], (low, high))


# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Stability:
    """A long run of strong random torques with the learned limit on."""

    limb: str
    steps: int
    completed: int  # steps run before a divergence (== steps when none)
    window_max_energy: np.ndarray  # (windows,) max kinetic + potential energy per window, J above hanging at rest
    values: np.ndarray  # C at every STABILITY_SAMPLE_EVERY-th step
    activations: int
    evaluations: int  # network evaluations the simulator spent

    @property
    def diverged(self) -> bool:
        return self.completed < self.steps

    @property
    def min_value(self) -> float:
        return float(self.values.min())


def stability(model: LimbModel, seed: int = 0, steps: int = 100_000, windows: int = 10,
              amplitude_scale: float = 2.0) -> Stability:  # fmt: skip
    """Random torques of amplitude_scale x EXPLORATION_TORQUE; energy and C every 10th step.

    Energy is measured from the limb hanging straight (q = 0) at rest, so that it is >= 0 up to the foot."""
    spec = model.spec
    sim = LimbSimulator(spec.name, model=model)
    sim.reset(np.zeros(spec.n_dof))
    hanging = sim.energy()
    sim.reset(random_valid_poses(model, 1, np.random.default_rng(seed))[0])
    source = RandomTorque(spec, amplitude_scale * np.asarray(EXPLORATION_TORQUE[spec.kind]), CORRELATION_TIME, seed)
    window = -(-steps // windows)
    energy = np.full(windows, -np.inf)
    poses = np.empty((-(-steps // STABILITY_SAMPLE_EVERY), spec.n_dof))
    completed = 0
    try:
        for step in range(steps):
            sim.step(source.sample(sim.dt))
            completed = step + 1
            if step % STABILITY_SAMPLE_EVERY == 0:
                energy[step // window] = max(energy[step // window], sim.energy() - hanging)
                poses[step // STABILITY_SAMPLE_EVERY] = sim.state.positions
    except SimulationDiverged:
        pass
    sampled = poses[: -(-completed // STABILITY_SAMPLE_EVERY)]
    return Stability(spec.name, steps, completed, energy, model.value(sampled), sim.activations, sim.evaluations)


# ---------------------------------------------------------------------------------------------------------
def simulator_benchmark(
    limbs: Sequence[str] = tuple(LIMBS), steps: int = 20_000, dt: float = 0.001, network_dir: str | None = None,
    seed: int = 0, quick: bool = False, episodes: int = BENCHMARK_EPISODES,
) -> dict[str, dict[str, float]]:  # fmt: skip
    """Per limb: steps/s and real-time factor with the learned limit on and off, and the network's share.

    The steps are ``episodes`` exploration runs from their own starts and torque seeds (seed, seed + 1, ...),
    the same for both modes, which take turns run by run: one run's evaluations a step depend on where its
    chaotic path dwells (0.56-0.99 on the left arm over eight seeds), and so does the enforced step's cost.
    Torques are drawn beforehand so that only ``step`` is timed; ``quick`` runs a tenth of the steps. Wall
    time is what a real-time loop sees; CPU time (process_time) is less disturbed by other processes on a
    shared machine. The network's share is its evaluations per step times the cost of
    LimbModel.evaluate_one timed alone, over the time of a step."""
    steps = max(steps // 10, 1000) if quick else steps
    episode_steps = max(steps // episodes, 1)
    steps = episode_steps * episodes
    results = {}
    for limb in limbs:
        model = load_limb_model(limb, network_dir)
        spec = model.spec
        runs = []
        for episode in range(episodes):
            source = RandomTorque(spec, EXPLORATION_TORQUE[spec.kind], CORRELATION_TIME, seed + episode)
            start = random_valid_poses(model, 1, np.random.default_rng(seed + episode))[0]
            runs.append((start, [source.sample(dt) for _ in range(episode_steps)]))
        # The two modes take turns, episode by episode, so that a slow phase of the machine meets both.
        # Every kernel of a step loaded outside the clock, as the node's start does: the first relinearisation
        # of a process loaded its kernel from numba's cache inside the first limb's timed steps (70 ms, 3 us a
        # step of 20,000 on the left arm).
        press_into_limits(model)
        sims = {mode: LimbSimulator(limb, dt=dt, model=model, enforce_learned_limits=mode == "on") for mode in MODES}
        wall, cpu, evaluations = dict.fromkeys(MODES, 0.0), dict.fromkeys(MODES, 0.0), 0
        for start, torques in runs:
            for mode, sim in sims.items():
                sim.reset(start)
                wall_start, cpu_start = time.perf_counter(), time.process_time()
                for torque in torques:
                    sim.step(torque)
                wall[mode] += time.perf_counter() - wall_start
                cpu[mode] += time.process_time() - cpu_start
            evaluations += sims["on"].evaluations
        row: dict[str, float] = {}
        for mode in MODES:
            row[f"steps_per_s_{mode}"] = steps / wall[mode]
            row[f"real_time_factor_{mode}"] = steps * dt / wall[mode]
            row[f"cpu_steps_per_s_{mode}"] = steps / cpu[mode]
            row[f"us_per_step_{mode}"] = 1e6 * wall[mode] / steps
        row["evaluations_per_step_on"] = evaluations / steps
        poses = spec.sample_box(min(steps, 5000), np.random.default_rng(seed))
        started = time.perf_counter()
        for q in poses:
            model.evaluate_one(q)
        row["evaluation_us"] = 1e6 * (time.perf_counter() - started) / len(poses)
        row["evaluation_share_on"] = row["evaluations_per_step_on"] * row["evaluation_us"] / row["us_per_step_on"]
        results[limb] = row
    return results
