"""The DART limb simulator: geometry against the library FK, torque signs, box and learned limits, inputs.

Real DART and the shipped networks throughout.
"""

from __future__ import annotations

import dartpy as dart
import numpy as np
import pytest

from human_limits_ros.kinematics import forward_kinematics
from human_limits_ros.limbs import LIMBS, get_limb
from human_limits_ros.model import LimbModel
from human_limits_ros.sim import (
    DEFAULT_DAMPING,
    EXPLORATION_TORQUE,
    LimbSimulator,
    RandomTorque,
    SimulationDiverged,
)
from human_limits_ros.sim_experiments import random_valid_poses
from human_limits_ros.skeleton import BODY_MASS, build_skeleton

TOLERANCE = -np.radians(0.5)  # the target: no step ends below the margin by more (C is radians)
NO_GRAVITY = (0.0, 0.0, 0.0)
LCP_LIMIT_SLACK = 1e-8  # rad: the simulator's box rows (learned limit on or off), exact up to their 1e-9 compliance


def angle_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (np.asarray(a) - b + np.pi) % (2.0 * np.pi) - np.pi


def mid_pose(limb: str) -> np.ndarray:
    """Bounded DOFs mid-box, periodic ones at a generic angle away from the Euler singularity."""
    spec = get_limb(limb)
    return np.where(spec.periodic, 0.3, 0.5 * (spec.lower + spec.upper))


# -- geometry ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("limb", list(LIMBS))
def test_dart_joint_positions_equal_the_library_forward_kinematics(models, limb, rng):
    sim = LimbSimulator(limb, model=models(limb))
    spec = sim.spec
    poses = spec.sample_box(100, rng)
    expected = forward_kinematics(spec, poses)[0] + spec.root
    for q, points in zip(poses, expected, strict=True):
        sim.reset(q)
        np.testing.assert_allclose(sim.joint_positions(), points, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sim.positions, q, rtol=0, atol=1e-12)


def test_custom_segment_lengths_reach_the_same_points_as_forward_kinematics(models, rng):
    lengths = (0.5, 0.45, 0.25)
    sim = LimbSimulator("right_leg", model=models("right_leg"), lengths=lengths)
    q = sim.spec.sample_box(20, rng)
    expected = forward_kinematics(sim.spec, q, lengths=lengths)[0] + sim.spec.root
    for pose, points in zip(q, expected, strict=True):
        sim.reset(pose)
        np.testing.assert_allclose(sim.joint_positions(), points, rtol=0, atol=1e-9)


def test_periodic_dofs_are_reported_wrapped_into_the_full_circle(models):
    sim = LimbSimulator("left_arm", model=models("left_arm"))
    q = np.array([2.0 * np.pi + 0.4, -0.3, 0.0, 1.0])  # periodic DOFs take any angle
    sim.reset(q)
    np.testing.assert_allclose(sim.positions, [0.4, 2.0 * np.pi - 0.3, 0.0, 1.0], atol=1e-12)


@pytest.mark.parametrize(("limb", "dt", "held"), [("right_arm", 0.001, None), ("left_leg", 0.004, None),
                                                   ("left_arm", 0.001, 3)])  # fmt: skip
def test_each_step_is_the_step_dart_s_world_takes_under_the_same_forces(models, limb, dt, held):
    """The simulator integrates the state itself (no World.step): from every step's start, a dart World with a
    twin skeleton, given the commanded torque plus the constraint torque the step reports, ends where it does
    (the implicit damping, and a held DOF's spring, at the simulator's dt, not DART's default). Split steps
    are skipped."""
    sim = LimbSimulator(limb, dt=dt, model=models(limb))
    spec = sim.spec
    twin, _, _, _, signs = build_skeleton(spec, np.asarray(spec.segment_lengths, float),
                                          np.array(DEFAULT_DAMPING[spec.kind], float), BODY_MASS)  # fmt: skip
    world = dart.simulation.World()
    world.setTimeStep(sim.dt)
    world.setGravity((0.0, -9.81, 0.0))
    world.addSkeleton(twin)
    sim.reset(random_valid_poses(sim.model, 1, np.random.default_rng(5))[0])
    if held is not None:  # a bounded DOF (DART does not wrap it): the twin's spring rests where the simulator's does
        sim.hold([held], 300.0)
        twin.getDof(held).setSpringStiffness(300.0)
        twin.getDof(held).setRestPosition(signs[held] * sim.positions[held])
    source = RandomTorque(spec, 2.0 * np.asarray(EXPLORATION_TORQUE[spec.kind]), 0.2, 5)
    pushed, largest = 0, 0.0
    for _ in range(1500):
        before, splits = sim.state, sim.splits
        twin.setPositions(signs * before.positions)
        twin.setVelocities(signs * before.velocities)
        torque = source.sample(sim.dt)
        sim.step(torque)
        if sim.splits > splits:  # taken as several shorter steps: no one World step is it
            continue
        twin.setForces(signs * (torque + sim.state.constraint_torque))
        world.step()
        velocities, positions = signs * twin.getVelocities(), signs * twin.getPositions()
        largest = max(largest, np.abs(angle_difference(positions, sim.state.positions)).max() / sim.dt,
                      np.abs(velocities - sim.state.velocities).max())  # fmt: skip
        pushed += bool(np.any(sim.state.constraint_torque))
    assert pushed > 100  # the learned row and the box pushed in many of these steps
    assert largest < 1e-9  # rad/s: round-off of the impulse's two paths


# -- torques in the project's order and sign -----------------------------------------------------------------
@pytest.mark.parametrize("limb", list(LIMBS))
def test_a_torque_on_one_dof_moves_that_dof_forward(models, limb):
    sim = LimbSimulator(limb, model=models(limb), enforce_learned_limits=False, gravity=NO_GRAVITY)
    start = mid_pose(limb)
    for dof in range(sim.spec.n_dof):
        sim.reset(start)
        torque = np.zeros(sim.spec.n_dof)
        torque[dof] = 1.0
        for _ in range(20):
            sim.step(torque)
        moved = angle_difference(sim.positions, start)
        assert moved[dof] > 0 and sim.velocities[dof] > 0, sim.spec.dof_names[dof]
        np.testing.assert_array_equal(sim.state.torque, torque)


@pytest.mark.parametrize(
    ("limb", "dof", "point", "axis", "direction"),
    [
        ("left_arm", 3, "wrist", 2, -1.0),  # elbow flexion: the hand comes forward (-z)
        ("right_arm", 3, "wrist", 2, -1.0),
        ("left_arm", 1, "elbow", 2, +1.0),  # shoulder extension: the elbow goes back (+z)
        ("left_leg", 3, "heel", 2, +1.0),  # knee flexion: the heel goes back
        ("right_leg", 1, "knee", 2, +1.0),  # hip extension: the knee goes back
        ("left_arm", 0, "elbow", 0, +1.0),  # left shoulder adduction: the elbow moves to +x, the midline
        ("right_arm", 0, "elbow", 0, +1.0),  # right limbs keep the axes: +q1 moves it to +x, away
    ],
)
def test_torques_move_the_limb_anatomically(models, limb, dof, point, axis, direction):
    sim = LimbSimulator(limb, model=models(limb), enforce_learned_limits=False, gravity=NO_GRAVITY)
    start = np.zeros(sim.spec.n_dof)
    start[3] = 0.3  # elbow/knee slightly flexed, the limb hanging
    sim.reset(start)
    index = sim.spec.point_names.index(point)
    before = sim.joint_positions()[index, axis]
    torque = np.zeros(sim.spec.n_dof)
    torque[dof] = 2.0
    for _ in range(50):
        sim.step(torque)
    assert direction * (sim.joint_positions()[index, axis] - before) > 1e-3


# -- box and learned limits ----------------------------------------------------------------------------------
def run_random_torques(
    sim: LimbSimulator, steps: int, scale: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions, C, network evaluations the step made) at every step under scale x the exploration torques."""
    source = RandomTorque(sim.spec, scale * np.asarray(EXPLORATION_TORQUE[sim.spec.kind]), 0.2, seed)
    positions, values = np.empty((steps, sim.spec.n_dof)), np.empty(steps)
    evaluations = np.empty(steps, dtype=int)
    for k in range(steps):
        before = sim.evaluations
        sim.step(source.sample(sim.dt))
        positions[k], values[k], evaluations[k] = sim.state.positions, sim.value, sim.evaluations - before
    return positions, values, evaluations


def box_excess(spec, positions: np.ndarray) -> float:
    """How far any bounded DOF got outside the box (0 if never)."""
    excess = np.maximum(spec.lower - positions, positions - spec.upper)
    return float(np.max(np.where(spec.periodic, 0.0, excess)))


@pytest.mark.parametrize("limb", ["left_arm", "right_leg"])
def test_learned_limits_hold_under_strong_random_torques_and_box_only_does_not(models, limb):
    model = models(limb)
    start = random_valid_poses(model, 1, np.random.default_rng(3))[0]
    results = {}
    for enforce in (True, False):
        sim = LimbSimulator(limb, model=model, enforce_learned_limits=enforce)
        sim.reset(start)
        results[enforce] = run_random_torques(sim, 6000, scale=2.0, seed=11)
        assert box_excess(sim.spec, results[enforce][0]) <= LCP_LIMIT_SLACK
    # Twice the exploration torques, one chaotic run: its lowest step moves with the kernels' rounding (a fresh
    # clone's build passes -0.5 degrees; this repository's working copy, same commit, gave -0.535 on the right
    # leg), so the half degree bounds the share of steps, and the lowest may reach a degree
    # (docs/simulator.md, "Both linearisations as rows").
    assert np.mean(results[True][1] < TOLERANCE) < 1e-3
    assert results[True][1].min() >= 2.0 * TOLERANCE
    assert np.mean(results[False][1] < 0.0) > 0.2
    assert results[False][1].min() < -np.radians(10.0)


@pytest.mark.parametrize("limb", ["right_arm", "left_leg"])
def test_the_margin_is_held_and_far_from_it_no_network_is_evaluated(models, limb):
    """With margin = the safety margin, random torques never take C below it by more than half a degree; the
    steps the gradient bound keeps clear of the margin evaluate no network."""
    model = models(limb)
    start = random_valid_poses(model, 1, np.random.default_rng(13), margin=model.safety_margin + 0.1)[0]
    sim = LimbSimulator(limb, model=model, margin=model.safety_margin)
    sim.reset(start)
    _, values, evaluations = run_random_torques(sim, 4000, scale=1.0, seed=17)
    assert values.min() >= model.safety_margin + TOLERANCE
    # Pressed against the limit most of the run (a split step evaluates once a piece: the right arm at 5
    # degrees made 4,973 evaluations in these 4,000 steps), yet the bound skipped some steps.
    assert np.any(evaluations == 0) and sim.activations > 0
    resting = LimbSimulator(limb, model=model, margin=model.safety_margin, gravity=NO_GRAVITY)
    resting.reset(start)
    for _ in range(200):  # at rest far inside: the bound keeps every step clear
        resting.step(np.zeros(resting.spec.n_dof))
    assert resting.evaluations == 0


@pytest.mark.parametrize("margin", [float("nan"), 3.0, -3.0, "0.1"])
def test_the_margin_can_be_changed_but_not_to_one_that_means_nothing(models, margin):
    """The margins projection and IK take (model.MARGIN_RANGE): at 3 rad the leg was driven at its push cap
    toward C's peak, every step a violation."""
    sim = LimbSimulator("left_arm", model=models("left_arm"))
    sim.margin = 0.1
    assert sim.margin == 0.1
    with pytest.raises(ValueError, match="left_arm: margin must be a"):
        sim.margin = margin
    assert sim.margin == 0.1
    with pytest.raises(ValueError, match="left_arm: margin must be a"):
        LimbSimulator("left_arm", model=models("left_arm"), margin=margin)


def push_into_invalid(model: LimbModel, start: np.ndarray, magnitude: float) -> np.ndarray:
    """A constant torque down the constraint gradient at the start pose: straight into the invalid side."""
    _, gradient = model.evaluate(start[None])
    return -magnitude * gradient[0] / np.linalg.norm(gradient[0])


# The arms' starts are those of seeds 0-39 at which, before steps were split (sim_step.MAX_SPLIT), a step ended
# more than 0.5 degrees below the limit: near the shoulder's Euler singularity the push drives the arm to
# 40-125 rad/s (docs/simulator.md, "Strong pushes"); left arm 27 and right arm 26 are those at which, before C
# at a step's start was taken from the nearer evaluation, a step ended 0.79 and 1.80 degrees below it.
@pytest.mark.parametrize(("limb", "seed"), [("left_arm", 0), ("left_arm", 11), ("left_arm", 27), ("left_arm", 39),
                                            ("right_arm", 7), ("right_arm", 26), ("right_arm", 38),
                                            ("left_leg", 5)])  # fmt: skip
def test_a_strong_constant_push_does_not_cross_the_learned_limit(models, limb, seed):
    model = models(limb)
    start = random_valid_poses(model, 1, np.random.default_rng(seed))[0]
    torque = push_into_invalid(model, start, 100.0)
    held = LimbSimulator(limb, model=model)
    held.reset(start)
    assert min(_step_value(held, torque) for _ in range(1500)) >= TOLERANCE
    box_only = LimbSimulator(limb, model=model, enforce_learned_limits=False)
    box_only.reset(start)
    # up to the first crossing: pushed on, the free arm can spin up until its state runs away (SimulationDiverged)
    assert any(_step_value(box_only, torque) < 0.0 for _ in range(1500))


def _step_value(sim: LimbSimulator, torque: np.ndarray) -> float:
    sim.step(torque)
    return sim.value


def find_corner(model: LimbModel, rng: np.random.Generator) -> tuple[np.ndarray, int, float]:
    """A pose on a box face (one bounded DOF at a bound) that is valid but close to the learned boundary."""
    spec = model.spec
    bounded = np.flatnonzero(~spec.periodic)
    for _ in range(200):
        q = spec.sample_box(2000, rng)
        dof = rng.choice(bounded)
        side = rng.choice([-1.0, 1.0])
        q[:, dof] = spec.upper[dof] if side > 0 else spec.lower[dof]
        values = model.value(q)
        near = np.flatnonzero((values > 0.01) & (values < 0.05))
        if len(near):
            return q[near[0]], int(dof), float(side)
    raise AssertionError(f"{spec.name}: no valid pose on a box face near the learned boundary in 400,000 draws")


@pytest.mark.parametrize("limb", ["left_arm", "left_leg"])
def test_box_and_learned_limit_hold_together_at_a_corner(models, limb):
    """Pushed into a box face and into the learned boundary at once: neither gives, neither fights."""
    model = models(limb)
    start, dof, side = find_corner(model, np.random.default_rng(7))
    torque = push_into_invalid(model, start, 40.0)
    torque[dof] += side * 150.0
    sim = LimbSimulator(limb, model=model)
    sim.reset(start)
    positions, values = np.empty((2000, sim.spec.n_dof)), np.empty(2000)
    for k in range(2000):
        sim.step(torque)
        positions[k], values[k] = sim.state.positions, sim.value
    bound = sim.spec.upper[dof] if side > 0 else sim.spec.lower[dof]
    assert box_excess(sim.spec, positions) <= LCP_LIMIT_SLACK
    assert values.min() >= TOLERANCE
    assert sim.activations > 0
    assert np.min(np.abs(positions[:, dof] - bound)) < 1e-6  # the box face was in contact too


def test_box_limits_hold_without_a_network_evaluation_when_the_learned_limit_is_off(models):
    sim = LimbSimulator("left_arm", model=models("left_arm"), enforce_learned_limits=False)
    sim.reset(mid_pose("left_arm"))
    for sign in (1.0, -1.0):
        torque = np.array([0.0, 0.0, 20.0 * sign, 300.0 * sign])
        positions = np.array([_step_positions(sim, torque) for _ in range(800)])
        assert box_excess(sim.spec, positions) <= LCP_LIMIT_SLACK
        bound = (sim.spec.upper if sign > 0 else sim.spec.lower)[3]
        assert positions[-1, 3] == pytest.approx(bound, abs=1e-3)
    assert sim.evaluations == 0


def _step_positions(sim: LimbSimulator, torque: np.ndarray) -> np.ndarray:
    sim.step(torque)
    return sim.state.positions


def test_an_invalid_start_is_pushed_back_gently(models, rng):
    """Error reduction: from C = -0.1 rad the limb is valid again within half a second, without a kick."""
    model = models("left_leg")
    poses = model.spec.sample_box(4000, rng)
    start = poses[np.argmin(np.abs(model.value(poses) + 0.1))]
    sim = LimbSimulator("left_leg", model=model)
    sim.reset(start)
    assert sim.value < 0
    speeds, values = [], []
    for _ in range(3000):
        sim.step(np.zeros(sim.spec.n_dof))
        speeds.append(np.abs(sim.velocities).max())
        values.append(sim.value)
    assert sim.violations > 0
    assert np.argmax(np.array(values) >= 0.0) < 500 and values[-1] >= 0.0
    assert max(speeds[:100]) < 5.0  # rad/s: the capped push-back (and gravity), no kick


@pytest.mark.parametrize("limb", list(LIMBS))
def test_invalid_starts_held_at_the_safety_margin_are_pushed_back_without_diverging(models, limb):
    """From 20 starts at C = -0.1 rad (seeds 0-19) with margin = the safety margin, where C can peak below the
    margin or a DOF rest at its box bound: no run diverges in a second of falling, and few swing a DOF past
    50 rad/s. Before the row's increment was capped (sim_step.MAX_PUSH_SPEED), 9 of these 80 runs diverged
    and 11 more passed 50 rad/s, up to 826; after it, none diverged and 6 passed it, 3 of them on the right
    leg (docs/simulator.md); the runs are chaotic, so the bound leaves room. Nothing but the constraint adds
    energy here (no torque): before its answers were held to an energy allowance (sim_step.ENERGY_FRACTION),
    the arms gained up to 595 and 322 J, the left arm spinning at 250 rad/s; since, at most 1.3 J."""
    model = models(limb)
    fastest, gains = [], []
    for seed in range(20):
        poses = model.spec.sample_box(4000, np.random.default_rng(seed))
        sim = LimbSimulator(limb, model=model, margin=model.safety_margin)
        sim.reset(poses[np.argmin(np.abs(model.value(poses) + 0.1))])
        start_energy, speeds, energies = sim.energy(), [], []
        for _ in range(1000):
            sim.step(np.zeros(sim.spec.n_dof))  # raises SimulationDiverged on a runaway state
            speeds.append(np.abs(sim.velocities).max())
            energies.append(sim.energy())
        fastest.append(max(speeds))
        gains.append(max(energies) - start_energy)
    assert sum(speed > 50.0 for speed in fastest) <= 5, np.round(fastest, 1)
    assert max(gains) < 10.0, np.round(gains, 1)  # J


def test_enforcement_can_be_switched_at_run_time(models, rng):
    model = models("right_arm")
    poses = model.spec.sample_box(4000, rng)
    start = poses[np.argmin(np.abs(model.value(poses) + 0.2))]  # C about -0.2
    sim = LimbSimulator("right_arm", model=model, enforce_learned_limits=False, gravity=NO_GRAVITY)
    sim.reset(start)
    for _ in range(200):
        sim.step(np.zeros(sim.spec.n_dof))
    assert sim.value < 0.0 and sim.activations == 0
    sim.enforce_learned_limits = True
    assert sim.enforce_learned_limits
    for _ in range(4000):
        sim.step(np.zeros(sim.spec.n_dof))
    assert sim.value >= 0.0 and sim.activations > 0
    sim.enforce_learned_limits = False  # the box rows alone again
    evaluations = sim.evaluations
    # 300 N m on the elbow at its limit drives the passive shoulder into the Euler singularity (q2 -> 3 pi/2),
    # where the Euler rates reach ~100 rad/s: a limit enforced only once crossed (DART's) overshoots by v dt
    positions = np.array([_step_positions(sim, np.array([0.0, 0.0, 0.0, 300.0])) for _ in range(500)])
    assert box_excess(sim.spec, positions) <= LCP_LIMIT_SLACK
    assert sim.evaluations == evaluations


# -- inputs and guards --------------------------------------------------------------------------------------
def test_bad_construction_is_refused(models):
    arm = models("left_arm")
    with pytest.raises(ValueError, match="unknown limb"):
        LimbSimulator("left_tail", model=arm)
    with pytest.raises(ValueError, match="dt"):
        LimbSimulator("left_arm", dt=0.0, model=arm)
    with pytest.raises(ValueError, match="model is for left_arm"):
        LimbSimulator("right_arm", model=arm)
    with pytest.raises(ValueError, match="damping"):
        LimbSimulator("left_arm", model=arm, damping=-1.0)
    with pytest.raises(ValueError, match="gravity"):
        LimbSimulator("left_arm", model=arm, gravity=(0.0, -9.81))
    with pytest.raises(ValueError, match="segment lengths"):
        LimbSimulator("left_arm", model=arm, lengths=(0.3, -0.2))
    with pytest.raises(ValueError, match="positive, finite segment lengths"):
        LimbSimulator("left_arm", model=arm, lengths=(np.inf, 0.27))


def test_bad_poses_and_torques_are_refused_with_clear_messages(models):
    sim = LimbSimulator("left_arm", model=models("left_arm"))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        sim.reset([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not finite in left_elbow"):
        sim.reset([0.0, 0.0, 0.0, np.nan])
    with pytest.raises(ValueError, match="pose outside the training box in left_elbow"):
        sim.reset([0.0, 0.0, 0.0, 3.5])
    with pytest.raises(ValueError, match="left_shoulder_y"):
        sim.reset([0.0, 0.0, 1.2, 0.5])
    before = sim.state
    with pytest.raises(ValueError, match=r"torque must have shape \(4,\)"):
        sim.step(np.zeros(6))
    with pytest.raises(ValueError, match="torque not finite in left_shoulder_x"):
        sim.step([0.0, np.inf, 0.0, 0.0])
    with pytest.raises(ValueError, match="not finite"):
        sim.step([np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="torque must be real numbers"):
        sim.step(np.array([1j, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="pose must be real numbers"):
        sim.reset(np.array([0.0, 0.0, 0.0, 0.5 + 1j]))
    assert sim.state is before  # nothing stepped
    sim.step([0, 0, 0, 1])  # integers are numbers
    assert sim.state is not before


@pytest.mark.parametrize(
    ("dofs", "stiffness", "message"),
    [
        ([4], 100.0, r"dofs must be indices in \[0, 4\)"),
        ([-1], 100.0, "dofs must be indices"),
        ([1.7], 100.0, "dofs must be indices"),
        ([0, True], 100.0, "dofs must be indices"),
        ([0], float("nan"), "stiffness must be a finite number >= 0"),
        ([0], -100.0, "stiffness must be a finite number >= 0"),
        ([0], float("inf"), "stiffness must be a finite number >= 0"),
    ],
)
def test_bad_holds_are_refused(models, dofs, stiffness, message):
    """DART took a NaN or negative stiffness as 0 (a release) with a warning; a DOF of 1.7 held DOF 1."""
    sim = LimbSimulator("left_arm", model=models("left_arm"))
    with pytest.raises(ValueError, match=f"left_arm: {message}"):
        sim.hold(dofs, stiffness)


def test_a_full_circle_dof_reads_in_zero_to_two_pi_even_a_hair_below_zero(models):
    """x % 2 pi rounds a tiny negative angle up to 2 pi itself; SimState promises [0, 2 pi)."""
    sim = LimbSimulator("left_arm", model=models("left_arm"), gravity=NO_GRAVITY)
    sim.reset([-1e-17, 0.0, 0.0, 0.5])
    assert 0.0 <= sim.positions[0] < 2.0 * np.pi
    sim.step(np.zeros(4))
    assert np.all((sim.positions[sim.spec.periodic] >= 0.0) & (sim.positions[sim.spec.periodic] < 2.0 * np.pi))


def test_a_runaway_state_raises_and_needs_a_reset(models):
    sim = LimbSimulator("left_arm", model=models("left_arm"), enforce_learned_limits=False, gravity=NO_GRAVITY)
    sim.reset(mid_pose("left_arm"))
    with pytest.raises(SimulationDiverged, match="call reset"):
        for _ in range(10):
            sim.step([1e9, 0.0, 0.0, 0.0])
    assert np.all(np.isfinite(sim.positions)) and np.all(np.isfinite(sim.velocities))
    with pytest.raises(SimulationDiverged):
        sim.step(np.zeros(4))
    sim.reset()
    sim.step(np.zeros(4))
    assert sim.steps == 1


def test_reset_defaults_to_a_valid_pose_at_rest(models):
    for limb in LIMBS:
        sim = LimbSimulator(limb, model=models(limb))
        sim.step(np.ones(sim.spec.n_dof))
        sim.reset()
        assert sim.value > 0.0 and sim.time == 0.0 and sim.steps == 0
        assert np.all(sim.velocities == 0.0)
        assert sim.spec.in_box(sim.positions)


# -- RandomTorque ---------------------------------------------------------------------------------------------
def test_random_torque_has_the_requested_amplitude_and_correlation():
    spec = get_limb("left_leg")
    amplitude = np.array([20.0, 10.0, 5.0, 8.0, 2.0, 1.0])
    correlation_time, dt = 0.05, 0.001
    source = RandomTorque(spec, amplitude, correlation_time, seed=1)
    torques = np.array([source.sample(dt) for _ in range(200_000)])
    np.testing.assert_allclose(torques.std(axis=0), amplitude, rtol=0.06)
    np.testing.assert_allclose(torques.mean(axis=0) / amplitude, 0.0, atol=0.06)
    lag = int(correlation_time / dt)
    normalised = (torques - torques.mean(axis=0)) / torques.std(axis=0)
    correlation = np.mean(normalised[:-lag] * normalised[lag:], axis=0)
    np.testing.assert_allclose(correlation, np.exp(-1.0), atol=0.05)
    # stationary at any step: a coarser dt keeps the amplitude
    coarse = RandomTorque(spec, amplitude, correlation_time, seed=2)
    np.testing.assert_allclose(np.std([coarse.sample(0.01) for _ in range(40_000)], axis=0), amplitude, rtol=0.06)


def test_random_torque_is_reproducible_and_validated():
    spec = get_limb("left_arm")
    first, again, other = (RandomTorque(spec, 5.0, 0.2, seed=seed) for seed in (4, 4, 5))
    sequence = np.array([first.sample(0.001) for _ in range(50)])
    np.testing.assert_array_equal(sequence, [again.sample(0.001) for _ in range(50)])  # one seed, one sequence
    assert np.abs(np.diff(sequence, axis=0)).min() > 0.0  # each sample a new one, not the first repeated
    assert not np.allclose(sequence, [other.sample(0.001) for _ in range(50)])
    with pytest.raises(ValueError, match="amplitude"):
        RandomTorque(spec, -1.0, 0.2)
    with pytest.raises(ValueError):
        RandomTorque(spec, [1.0, 2.0], 0.2)
    with pytest.raises(ValueError, match="correlation_time"):
        RandomTorque(spec, 1.0, 0.0)
    with pytest.raises(ValueError, match="dt"):
        RandomTorque(spec, 1.0, 0.2).sample(-0.001)
