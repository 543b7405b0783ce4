"""One human limb in DART, held inside its learned joint limits, C(q) >= margin (Jiang & Liu, ICRA 2018).

The limb hangs from a torso welded to the world, with joints that reproduce ``kinematics`` exactly and
segment inertias after de Leva (1996). Each step solves one small LCP outside DART over the learned row
(on C, the signed distance to the limit, linearised where the free motion ends, speculative) and the box
rows, exactly by pivoting, and applies the impulse as a generalised force. Far from the limit, by the
card's bound on |dC/dq|, a step evaluates no network. The scheme and its measured reasons:
docs/simulator.md; the dartpy facts it relies on: docs/dartpy.md.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import NamedTuple

import dartpy as dart
import numpy as np
from numba import njit

from .lcp import Box, box_violated, build_rows, solve_rows
from .limbs import LimbSpec, get_limb
from .model import LimbModel, load_limb_model
from .skeleton import BODY_MASS, build_skeleton

# The learned row aims a hair beyond the margin: a limb pressed against the limit rests at C = margin + this
# instead of straddling the margin by round-off.
TARGET_CLEARANCE = np.radians(0.05)
# Error reduction once the margin is violated: each step asks back ERROR_REDUCTION of the violation, at most
# MAX_ERROR_REDUCTION_VELOCITY dt, so that a pose started deep in the invalid set is pushed back without a
# kick (radians of C per second; from C = -30 degrees, at the margin again within half a second).
ERROR_REDUCTION = 0.2
MAX_ERROR_REDUCTION_VELOCITY = 1.0
# A step whose free motion ends, by the gradient bound, at least this far beyond the margin cannot meet the
# learned limit: it runs with the box rows alone and evaluates no network (docs/simulator.md).
SKIP_CLEARANCE = np.radians(0.5)
# An impulse that moves the step's end this far from where the row was linearised (at tens of rad/s) is
# linearised again halfway along its move and solved once more, with both linearisations as rows: C's
# curvature over the move would otherwise leave up to a degree (measured at twice the exploration torques,
# 46 rad/s: -0.9 degrees; relinearised at the impulse's end -1.5 on a leg at 80 rad/s, halfway -0.36), and the
# halfway row alone, past a ridge of C where its gradient turns, up to -1.05 (docs/simulator.md).
RELINEARISATION_MOVE = np.radians(0.25)
DIVERGED_SPEED = 1e3  # rad/s: beyond this the state is no longer physical

# Viscous joint damping (N m s/rad) per DOF: a passive human joint is well damped; these keep random
# torques from spinning the Euler coordinates into gimbal lock (docs/dartpy.md) without freezing motion.
# The ankle's is as high as the hip's: the foot is light (1 kg), and with less it whips at tens of rad/s
# under a few N m, far faster than a foot moves and beyond what one linearisation per step can follow.
DEFAULT_DAMPING = {"arm": (0.5, 0.5, 0.5, 0.3), "leg": (1.0, 1.0, 1.0, 0.5, 1.0, 1.0)}
NEUTRAL_MARGIN = 0.05  # C the default pose must clear


class SimulationDiverged(RuntimeError):
    """The state became non-finite or unphysically fast; call reset()."""


@njit(cache=True, nogil=True)
def _free_motion(v, acceleration, positions, signs, dt, v_free, end_pose):  # pragma: no cover - compiled
    """v_free = v + dt a (DART coordinates) and the pose it ends at, q_f = q + dt v_free (project's)."""
    for j in range(v.shape[0]):
        v_free[j] = v[j] + dt * acceleration[j]
        end_pose[j] = positions[j] + dt * signs[j] * v_free[j]


@njit(cache=True, nogil=True)
def _distance_bound(value, anchor, pose, periodic, lipschitz):  # pragma: no cover - compiled
    """The least C can be at ``pose`` given C = value at ``anchor`` and |dC/dq| <= lipschitz (full circles on
    the circle)."""
    total = 0.0
    for j in range(pose.shape[0]):
        difference = pose[j] - anchor[j]
        if periodic[j]:
            difference = (difference + np.pi) % (2.0 * np.pi) - np.pi
        total += difference * difference
    return value - lipschitz * np.sqrt(total)


@njit(cache=True, nogil=True)
def _row_goal(value_free, gradient, end_pose, positions, margin, dt):  # pragma: no cover - compiled
    """The learned row's goal, and whether the step begins below the margin: C where it begins is C(q_f)
    carried back along the free motion to first order; below the margin the goal is an error-reduction step."""
    value_now = value_free
    for j in range(end_pose.shape[0]):
        value_now -= gradient[j] * (end_pose[j] - positions[j])
    goal = margin + TARGET_CLEARANCE
    if value_now >= margin:
        return goal, False
    return value_now + min(ERROR_REDUCTION * (goal - value_now), MAX_ERROR_REDUCTION_VELOCITY * dt), True


@njit(cache=True, nogil=True)
def _largest_change(after, before):  # pragma: no cover - compiled
    """max |after - before| over the DOFs."""
    change = 0.0
    for j in range(after.shape[0]):
        change = max(change, abs(after[j] - before[j]))
    return change


@njit(cache=True, nogil=True)
def _to_project(q, v, signs, periodic, positions, velocities):  # pragma: no cover - compiled
    """DART state to project coordinates (periodic DOFs wrapped into [0, 2 pi)); False if not sane."""
    sane = True
    for j in range(q.shape[0]):
        sane &= np.isfinite(q[j]) and np.isfinite(v[j]) and abs(v[j]) < DIVERGED_SPEED
        positions[j] = signs[j] * q[j]
        if periodic[j]:
            positions[j] %= 2.0 * np.pi
        velocities[j] = signs[j] * v[j]
    return sane


@njit(cache=True, nogil=True)
def _all_finite(values):  # pragma: no cover - compiled
    return np.isfinite(values).all()


class SimState(NamedTuple):
    """One consistent snapshot, replaced whole after each step (safe to read from another thread)."""

    time: float
    positions: np.ndarray  # project coordinates, periodic DOFs wrapped into [0, 2 pi)
    velocities: np.ndarray
    torque: np.ndarray  # the commanded torque of the last step
    constraint_torque: np.ndarray  # G^T lam / dt that the learned limit and the box added in the last step


class LimbSimulator:
    """One limb with a fixed torso; ``step(torque)`` advances dt holding C(q) >= margin (docs/simulator.md).

    ``margin`` is in C's units: radians of distance to the limit for the shipped networks.
    Thread-safe: every public call holds one lock, and ``state`` is replaced whole after each step."""

    def __init__(
        self,
        limb: str,
        dt: float = 0.001,
        enforce_learned_limits: bool = True,
        margin: float = 0.0,
        model: LimbModel | None = None,
        gravity: Sequence[float] = (0.0, -9.81, 0.0),
        damping: float | Sequence[float] | None = None,
        lengths: Sequence[float] | None = None,
        body_mass: float = BODY_MASS,
    ) -> None:
        self.spec = spec = get_limb(limb)
        n = spec.n_dof
        if not (np.isfinite(dt) and 0.0 < dt <= 0.01):
            raise ValueError(f"{spec.name}: dt must lie in (0, 0.01] s, got {dt}")
        self.model = load_limb_model(spec.name) if model is None else model
        if self.model.spec.name != spec.name:
            raise ValueError(f"model is for {self.model.spec.name}, not {spec.name}")
        lengths = np.asarray(spec.segment_lengths if lengths is None else lengths, dtype=float)
        if lengths.shape != (len(spec.segment_lengths),) or not np.all(lengths > 0):
            raise ValueError(f"{spec.name}: need {len(spec.segment_lengths)} positive segment lengths, got {lengths}")
        damping = np.array(np.broadcast_to(DEFAULT_DAMPING[spec.kind] if damping is None else damping, (n,)), float)
        if not np.all(np.isfinite(damping) & (damping >= 0)):
            raise ValueError(f"{spec.name}: damping must be finite and >= 0, got {damping}")
        gravity = np.asarray(gravity, dtype=float)
        if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
            raise ValueError(f"gravity must be 3 finite numbers, got {gravity}")
        if not (np.isfinite(body_mass) and body_mass > 0):
            raise ValueError(f"body_mass must be positive, got {body_mass}")
        self.dt, self.lengths, self.damping = float(dt), lengths, damping
        built = build_skeleton(spec, lengths, damping, body_mass)
        self._skeleton, self._bodies, self._limited_joints, self._tip, self._signs = built
        self._world = dart.simulation.World()
        self._world.setTimeStep(self.dt)
        self._world.setGravity(gravity)
        self._world.addSkeleton(self._skeleton)
        self._gradient = np.zeros(n)  # dC/dq of the last evaluation, this limb's coordinates
        self._periodic = np.array(spec.periodic, dtype=bool)
        bounded_dofs = np.flatnonzero(~self._periodic)
        lower, upper = np.sort([self._signs * spec.lower, self._signs * spec.upper], axis=0)
        self._box = Box(self._signs, bounded_dofs, lower, upper)
        # The LCP's rows in one array: a relinearised step's learned row where the free motion ends, the learned
        # row (where the free motion ends, or halfway along the impulse's move), then the box rows.
        self._both_rows = np.zeros((2 + 2 * len(bounded_dofs), n))
        for k, dof in enumerate(bounded_dofs):
            self._both_rows[2 + 2 * k, dof], self._both_rows[3 + 2 * k, dof] = 1.0, -1.0
        self._both_targets, self._both_impulses = np.zeros(len(self._both_rows)), np.zeros(len(self._both_rows))
        self._rows, self._targets = self._both_rows[1:], self._both_targets[1:]  # one learned row, the box rows
        self._impulses = np.zeros(len(self._rows))
        self._box_rows = self._both_rows[2:]  # the box rows alone, for the learned limit off
        self._box_targets, self._box_impulses = np.zeros(len(self._box_rows)), np.zeros(len(self._box_rows))
        self._v_free, self._v_plus, self._end_pose = np.zeros(n), np.zeros(n), np.zeros(n)
        self._no_torque = np.zeros(n)
        self._no_torque.setflags(write=False)
        self._lock = threading.RLock()
        self._lipschitz = self.model.lipschitz  # None: evaluate every step
        self._anchor = np.zeros(n)  # where C was last evaluated, and its value there (the gradient bound's base)
        self._anchor_value = -np.inf
        self.margin = margin
        self._enforce = bool(enforce_learned_limits)
        self.enforce_learned_limits = enforce_learned_limits
        self.reset()

    @property
    def margin(self) -> float:
        """The C the learned limit holds the limb at or above; settable at run time."""
        return self._margin

    @margin.setter
    def margin(self, margin: float) -> None:
        margin = float(margin)
        if not np.isfinite(margin):
            raise ValueError(f"{self.spec.name}: margin must be finite, got {margin}")
        with self._lock:
            self._margin = margin

    @property
    def enforce_learned_limits(self) -> bool:
        """Whether the learned limit is enforced; settable at run time (takes effect at the next step)."""
        return self._enforce

    @enforce_learned_limits.setter
    def enforce_learned_limits(self, enforce: bool) -> None:
        # The box rows are always this simulator's LCP (with the learned row or alone), never DART's.
        with self._lock:
            self._enforce = bool(enforce)
            for joint in self._limited_joints:  # the box rows are always this simulator's (docs/simulator.md)
                joint.setLimitEnforcement(False)

    # -- state ----------------------------------------------------------------------------------------
    def neutral_pose(self) -> np.ndarray:
        """The limb table's neutral pose if the network calls it valid, else the nearest clearly valid sample."""
        spec = self.spec
        if self.model.value(spec.neutral[None])[0] > NEUTRAL_MARGIN:
            return np.array(spec.neutral)
        samples = spec.sample_box(8192, np.random.default_rng(0))
        valid = samples[self.model.value(samples) > NEUTRAL_MARGIN]
        if len(valid) == 0:
            raise RuntimeError(f"{spec.name}: the network finds no clearly valid pose")
        return valid[np.argmin(np.linalg.norm(valid - spec.neutral, axis=1))]

    def reset(self, q: Sequence[float] | None = None, velocities: Sequence[float] | None = None) -> None:
        """Start over at time 0 at pose q (default: neutral_pose()), at rest unless velocities are given.

        A pose outside the training box is refused; an invalid one (C < 0) inside it is accepted, and the
        learned constraint, if enforced, pushes it back at the capped error-reduction speed."""
        spec = self.spec
        q = self.neutral_pose() if q is None else self._checked(q, "pose")
        if not spec.in_box(q):
            bounds = zip(spec.dof_names, q, spec.lower, spec.upper, spec.periodic, strict=True)
            outside = [f"{name} = {x:.4g} not in [{lo:.4g}, {hi:.4g}]" for name, x, lo, hi, periodic in bounds
                       if not periodic and not lo <= x <= hi]  # fmt: skip
            raise ValueError(f"{spec.name}: pose outside the training box: {'; '.join(outside)}")
        v = np.zeros(spec.n_dof) if velocities is None else self._checked(velocities, "velocities")
        with self._lock:
            self._world.reset()
            self._skeleton.setPositions(self._signs * q)
            self._skeleton.setVelocities(self._signs * v)
            self._skeleton.resetGeneralizedForces()
            self._q, self._v = self._skeleton.getPositions(), self._skeleton.getVelocities()
            self._positions, self._velocities = np.empty(spec.n_dof), np.empty(spec.n_dof)
            _to_project(self._q, self._v, self._signs, self._periodic, self._positions, self._velocities)
            self.steps = 0
            self.activations = 0  # steps in which the learned row pushed (lam_0 > 0)
            self.violations = 0  # enforced steps that began below the margin
            self.evaluations = 0  # network evaluations by step(): at most one per step, none far from the limit
            self._diverged = False
            self._state = SimState(0.0, self._positions, self._velocities, self._no_torque, self._no_torque)
            self._value = self._evaluate(self._positions)

    def _checked(self, values: Sequence[float], what: str) -> np.ndarray:
        values = np.array(values, dtype=float)
        if values.shape != (self.spec.n_dof,):
            raise ValueError(
                f"{self.spec.name}: {what} must have shape ({self.spec.n_dof},) "
                f"({', '.join(self.spec.dof_names)}), got {values.shape}"
            )
        if not np.all(np.isfinite(values)):
            bad = [name for name, x in zip(self.spec.dof_names, values, strict=True) if not np.isfinite(x)]
            raise ValueError(f"{self.spec.name}: {what} not finite in {', '.join(bad)}")
        return values

    # -- stepping -------------------------------------------------------------------------------------
    def step(self, torque: Sequence[float]) -> None:
        """Advance one dt under generalised torques (N m) in the project's q order and sign."""
        torque = np.array(torque, dtype=float)  # a copy: the snapshot keeps it
        if torque.shape != self._no_torque.shape or not _all_finite(torque):
            self._checked(torque, "torque")
        with self._lock:
            if self._diverged:
                raise SimulationDiverged(f"{self.spec.name}: the simulation diverged; call reset()")
            force = self._step(self._signs * torque)
            self.steps += 1
            constraint_torque = self._no_torque if force is None else self._signs * force
            self._state = SimState(self._world.getTime(), self._positions, self._velocities, torque, constraint_torque)

    def _advance(self) -> None:
        """DART's step with the forces set; reads the new state, refusing a non-finite or runaway one."""
        self._world.step()
        q, v = self._skeleton.getPositions(), self._skeleton.getVelocities()
        positions, velocities = np.empty(self.spec.n_dof), np.empty(self.spec.n_dof)
        if not _to_project(q, v, self._signs, self._periodic, positions, velocities):
            self._diverged = True
            raise SimulationDiverged(
                f"{self.spec.name}: non-finite or runaway state (|v| >= {DIVERGED_SPEED:g} rad/s) after "
                f"t = {self._state.time:.3f} s, q = {self._positions}; the last sane state is kept, call reset()"
            )
        self._q, self._v, self._positions, self._velocities = q, v, positions, velocities

    def _step(self, tau: np.ndarray) -> np.ndarray | None:
        """One step of dt (docs/simulator.md); returns the constraint force (DART coordinates) or None.

        The free motion's end q_f is where the learned row is linearised, with one network evaluation there;
        where the gradient bound from the last evaluation keeps C(q_f) clear of the margin, the step needs no
        evaluation and runs with the box rows alone, as does every step with the learned limit off."""
        skeleton, dt = self._skeleton, self.dt
        skeleton.setForces(tau)
        skeleton.computeForwardDynamics()
        _free_motion(self._v, skeleton.getAccelerations(), self._positions, self._signs, dt, self._v_free,
                     self._end_pose)  # fmt: skip
        self._value = None
        clear = self._lipschitz is not None and _distance_bound(
            self._anchor_value, self._anchor, self._end_pose, self._periodic, self._lipschitz
        ) >= self._margin + SKIP_CLEARANCE
        if not self._enforce or clear:
            force = None
            if box_violated(self._q, self._box, self._v_free, dt, self._box_targets):
                force = np.empty(self.spec.n_dof)
                solve_rows(self._box_rows, self._box_targets, self._v_free, skeleton.getAugMassMatrix(), dt,
                            self._box_impulses, force, self._v_plus)  # fmt: skip
                skeleton.setForces(tau + force)
            self._advance()
            return force
        value_free = self._evaluate(self._end_pose)
        self.evaluations += 1
        goal, below = _row_goal(value_free, self._gradient, self._end_pose, self._positions, self._margin, dt)
        self.violations += below
        force = None
        if build_rows(self._q, goal, value_free, self._gradient, self._v_free, self._v_free, dt, self._box,
                       self._rows, self._targets):  # fmt: skip
            force, mass = np.empty(self.spec.n_dof), skeleton.getAugMassMatrix()
            solve_rows(self._rows, self._targets, self._v_free, mass, dt, self._impulses, force, self._v_plus)
            learned_impulse = self._impulses[0]
            if dt * _largest_change(self._v_plus, self._v_free) > RELINEARISATION_MOVE:
                v_at = 0.5 * (self._v_free + self._v_plus)
                value_at = self._evaluate(self._positions + dt * self._signs * v_at)
                self.evaluations += 1
                rows, targets = self._both_rows, self._both_targets
                rows[0], targets[0] = self._rows[0], self._targets[0]  # the first linearisation stays a row
                build_rows(self._q, goal, value_at, self._gradient, v_at, self._v_free, dt, self._box, self._rows,
                            self._targets)  # fmt: skip
                solve_rows(rows, targets, self._v_free, mass, dt, self._both_impulses, force, self._v_plus)
                learned_impulse = self._both_impulses[0] + self._both_impulses[1]
            self.activations += learned_impulse > 0.0
            skeleton.setForces(tau + force)
        self._advance()
        return force

    def _evaluate(self, q: np.ndarray) -> float:
        """C at one pose (project coordinates), the network's one-pose path; dC/dq lands in self._gradient, and
        the pose becomes the gradient bound's base."""
        value, self._gradient = self.model.evaluate_one(q)
        self._anchor[:], self._anchor_value = q, value
        return value

    # -- reading --------------------------------------------------------------------------------------
    @property
    def state(self) -> SimState:
        """Time, positions, velocities, last commanded and constraint torques, all from the same step."""
        return self._state

    @property
    def positions(self) -> np.ndarray:
        return self._state.positions.copy()

    @property
    def velocities(self) -> np.ndarray:
        return self._state.velocities.copy()

    @property
    def time(self) -> float:
        return self._state.time

    @property
    def value(self) -> float:
        """C at the current pose, evaluated on first request after a step (a step evaluates the network where
        its free motion ends, if at all)."""
        with self._lock:
            if self._value is None:
                self._value = self.model.evaluate_one(self._state.positions)[0]
            return self._value

    def joint_positions(self) -> np.ndarray:
        """(n_points, 3) body-frame points (spec.point_names) from DART's bodies, for markers."""
        with self._lock:
            points = [body.getWorldTransform().translation() for body in self._bodies]
            last = self._bodies[-1].getWorldTransform()
            points.append(last.rotation() @ self._tip + last.translation())
            return np.array(points)

    def energy(self) -> float:
        """Kinetic plus potential (gravity, joint springs) energy in J."""
        with self._lock:
            return self._skeleton.computeKineticEnergy() + self._skeleton.computePotentialEnergy()

    def hold(self, dofs: Sequence[int], stiffness: float, at: Sequence[float] | None = None) -> None:
        """Hold DOFs (indices) at the current pose, or at ``at`` (project coordinates), by joint springs.

        DART integrates joint springs implicitly (they enter W = (M + dt D + dt^2 K)^-1), so a stiff hold
        stays stable and the constraint solve stays exact. Stiffness 0 releases."""
        target = self.positions if at is None else self._checked(at, "hold pose")
        with self._lock:
            # DART keeps periodic angles unwrapped: rest at its own coordinate plus the shortest way there.
            offset = target - self._positions
            offset = np.where(self._periodic, (offset + np.pi) % (2.0 * np.pi) - np.pi, offset)
            rest = self._q + self._signs * offset
            for dof in dofs:
                handle = self._skeleton.getDof(int(dof))
                handle.setSpringStiffness(float(stiffness))
                handle.setRestPosition(float(rest[dof]))


# Exploration torques, standard deviation per DOF (N m): strong against gravity on the limb (about 9 N m
# at the shoulder, 45 N m at the hip with the limb horizontal) so that random torques reach every corner
# of the box, yet a fraction of human peak torques, so that speeds stay human (tens of rad/s at most).
EXPLORATION_TORQUE = {"arm": (8.0, 8.0, 3.0, 5.0), "leg": (25.0, 25.0, 8.0, 12.0, 3.0, 3.0)}
CORRELATION_TIME = 0.2  # s: torques change on the time scale of a limb's swing


class RandomTorque:
    """Exploration torques: an Ornstein-Uhlenbeck process per DOF, stationary from the first sample.

    Each DOF has standard deviation ``amplitude`` (N m, a number or one per DOF) and autocorrelation
    exp(-lag / correlation_time); the exact discretisation makes the statistics independent of dt."""

    def __init__(
        self,
        spec: LimbSpec,
        amplitude: float | Sequence[float],
        correlation_time: float,
        seed: int | Sequence[int] | None = None,
    ) -> None:
        amplitude = np.asarray(amplitude, dtype=float)
        if amplitude.shape not in ((), (spec.n_dof,)):
            raise ValueError(f"{spec.name}: amplitude must be one number or {spec.n_dof}, got {amplitude.shape}")
        amplitude = np.array(np.broadcast_to(amplitude, (spec.n_dof,)))
        if not np.all(np.isfinite(amplitude) & (amplitude >= 0)):
            raise ValueError(f"{spec.name}: amplitude must be finite and >= 0, got {amplitude}")
        if not (np.isfinite(correlation_time) and correlation_time > 0):
            raise ValueError(f"correlation_time must be positive, got {correlation_time}")
        self.spec, self.amplitude, self.correlation_time = spec, amplitude, float(correlation_time)
        self._rng = np.random.default_rng(seed)
        self._torque = amplitude * self._rng.standard_normal(spec.n_dof)
        self._noise, self._used = np.empty((0, spec.n_dof)), 0
        self._dt, self._decay, self._kick = None, 1.0, np.zeros(spec.n_dof)

    def sample(self, dt: float) -> np.ndarray:
        """The torque after advancing dt seconds (a fresh array)."""
        if dt != self._dt:
            if not (np.isfinite(dt) and dt > 0):
                raise ValueError(f"dt must be positive, got {dt}")
            self._dt, self._decay = dt, float(np.exp(-dt / self.correlation_time))
            self._kick = self.amplitude * np.sqrt(1.0 - self._decay**2)
        if self._used == len(self._noise):  # normals drawn in blocks: one generator call per 4096 samples
            self._noise, self._used = self._rng.standard_normal((4096, self.spec.n_dof)), 0
        self._torque = self._decay * self._torque + self._kick * self._noise[self._used]
        self._used += 1
        return self._torque.copy()
