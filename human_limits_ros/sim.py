"""One human limb in DART, held inside its learned joint limits, C(q) >= margin (Jiang & Liu, ICRA 2018).

The limb hangs from a torso welded to the world, with joints that reproduce ``kinematics`` exactly and
segment inertias after de Leva (1996). Each step solves one small LCP outside DART over the learned row
(on C, the signed distance to the limit, linearised where the free motion ends, speculative) and the box
rows, exactly by pivoting, and ends the step as DART's World.step would under the impulse as a generalised
force (q+ = q + dt v+, the forward dynamics run once); a step whose impulse moves it far is split into
shorter ones. Far from the limit, by the card's bound on |dC/dq|, a step evaluates no network. The
scheme and its measured reasons: docs/simulator.md; the dartpy facts it relies on: docs/dartpy.md.
"""

from __future__ import annotations

import math
import numbers
import threading
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .kinematics import checked_lengths
from .lcp import Box
from .limbs import LimbSpec, get_limb, wrapped_difference
from .model import LimbModel, check_margin, load_limb_model
from .projection import joint_distance
from .sim_step import (
    ACTIVATIONS,
    DIVERGED_SPEED,
    EVALUATIONS,
    MAX_SPLIT,
    NO_ROWS,
    RELINEARISATION_MOVE,
    VIOLATIONS,
    all_finite,
    end_step,
    evaluate_at,
    plan_box_step,
    plan_step,
    relinearise_step,
    solve_step,
    to_project,
)
from .skeleton import BODY_MASS, build_skeleton

# Viscous joint damping (N m s/rad) per DOF: a passive human joint is well damped; these keep random
# torques from spinning the Euler coordinates into gimbal lock (docs/dartpy.md) without freezing motion.
# The ankle's is as high as the hip's: the foot is light (1 kg), and with less it whips at tens of rad/s
# under a few N m, far faster than a foot moves and beyond what one linearisation per step can follow.
DEFAULT_DAMPING = {"arm": (0.5, 0.5, 0.5, 0.3), "leg": (1.0, 1.0, 1.0, 0.5, 1.0, 1.0)}
MAX_DT = 0.01  # s: the longest step a LimbSimulator takes (simulate.dt's range)
NEUTRAL_MARGIN = 0.05  # C the default pose must clear
PRESS_TORQUE = 30.0  # N m on the elbow/knee: drives a limb into its learned limit and its box within PRESS_STEPS
PRESS_STEPS = 300


class SimulationDiverged(RuntimeError):
    """The state became non-finite or unphysically fast; call reset()."""


class SimState(NamedTuple):
    """One consistent snapshot, replaced whole after each step (safe to read from another thread)."""

    time: float
    positions: np.ndarray  # project coordinates, periodic DOFs wrapped into [0, 2 pi)
    velocities: np.ndarray
    torque: np.ndarray  # the commanded torque of the last step
    constraint_torque: np.ndarray  # G^T lam / dt that the learned limit and the box added in the last step


class LimbSimulator:
    """One limb with a fixed torso; ``step(torque)`` advances dt holding C(q) >= margin (docs/simulator.md).

    ``margin`` is in C's units: radians of distance to the limit for the shipped networks, within
    model.MARGIN_RANGE. Thread-safe: every public call holds one lock, and ``state`` is replaced whole after
    each step."""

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
        if not (np.isfinite(dt) and 0.0 < dt <= MAX_DT):
            raise ValueError(f"{spec.name}: dt must lie in (0, {MAX_DT:g}] s, got {dt}")
        self.model = load_limb_model(spec.name) if model is None else model
        if self.model.spec.name != spec.name:
            raise ValueError(f"model is for {self.model.spec.name}, not {spec.name}")
        lengths = checked_lengths(spec, lengths)
        damping = np.array(np.broadcast_to(DEFAULT_DAMPING[spec.kind] if damping is None else damping, (n,)), float)
        if not np.all(np.isfinite(damping) & (damping >= 0)):
            raise ValueError(f"{spec.name}: damping must be finite and >= 0, got {damping}")
        gravity = np.asarray(gravity, dtype=float)
        if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
            raise ValueError(f"gravity must be 3 finite numbers, got {gravity}")
        if not (np.isfinite(body_mass) and body_mass > 0):
            raise ValueError(f"body_mass must be positive, got {body_mass}")
        self.dt, self.lengths = float(dt), lengths
        built = build_skeleton(spec, lengths, damping, body_mass)
        self._skeleton, self._bodies, self._limited_joints, self._tip, self._signs = built
        # No dart World: its step would run the forward dynamics a second time and a collision pass for a
        # skeleton that has no shapes; the step integrates as it does (end_step, docs/simulator.md).
        # The joints' damping and spring stiffness (``hold``), which DART integrates implicitly: the LCP adds them
        # to the mass matrix as getAugMassMatrix would (lcp.solve_rows). ``damping`` reads the first row.
        self._implicit = np.stack([damping, np.zeros(n)])
        self.damping = self._implicit[0]
        self.damping.setflags(write=False)  # DART's damping is set once, here
        self._skeleton.setGravity(gravity)
        self._skeleton.setTimeStep(self.dt)  # the implicit damping's and springs' dt (a World would set it)
        self._periodic = np.array(spec.periodic, dtype=bool)
        bounded_dofs = np.flatnonzero(~self._periodic)
        lower, upper = np.sort([self._signs * spec.lower, self._signs * spec.upper], axis=0)
        self._box = tuple(Box(self._signs, bounded_dofs, lower, upper))  # plain: numba reads it faster
        # The LCP's rows in one array: a relinearised step's learned row where the free motion ends, the learned
        # row (where the free motion ends, or halfway along the impulse's move), then the box rows.
        rows = np.zeros((2 + 2 * len(bounded_dofs), n))
        for k, dof in enumerate(bounded_dofs):
            rows[2 + 2 * k, dof], rows[3 + 2 * k, dof] = 1.0, -1.0
        self._gradient = np.zeros(n)  # dC/dq of the last evaluation, this limb's coordinates
        self._anchor = np.zeros(n)  # where C was last evaluated (the gradient bound's base; its C in _scalars)
        # What the step's kernels read and write (sim_step.py): free and constrained velocities, the free
        # motion's end, the last evaluation, the LCP's rows, targets and impulses; their scalars and counters.
        self._work = (np.zeros(n), np.zeros(n), np.zeros(n), self._gradient, self._anchor, rows,
                      np.zeros(len(rows)), np.zeros(len(rows)))  # fmt: skip
        self._scalars, self._counts = np.zeros(4), np.zeros(3, dtype=np.int64)
        self._no_torque = np.zeros(n)
        self._no_torque.setflags(write=False)
        self._lock = threading.RLock()
        # The card's bound on |dC/dq|; without one (inf) every enforced step evaluates the network.
        self._lipschitz = np.inf if self.model.lipschitz is None else self.model.lipschitz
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
        try:
            margin = check_margin(margin)
        except ValueError as error:
            raise ValueError(f"{self.spec.name}: {error}") from None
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
        return valid[np.argmin(joint_distance(self.model, valid, spec.neutral[None]))]

    def reset(self, q: Sequence[float] | None = None, velocities: Sequence[float] | None = None) -> None:
        """Start over at time 0 at pose q (default: neutral_pose()), at rest unless velocities are given.

        A pose outside the training box is refused; an invalid one (C < 0) inside it is accepted, and the
        learned constraint, if enforced, pushes it back at the capped error-reduction speed."""
        spec = self.spec
        q = self.neutral_pose() if q is None else self._checked(q, "pose")
        if not spec.in_box(q):
            raise ValueError(f"{spec.name}: pose {spec.outside_box(q)}")
        v = np.zeros(spec.n_dof) if velocities is None else self._checked(velocities, "velocities")
        with self._lock:
            self._time = 0.0
            self._skeleton.setPositions(self._signs * q)
            self._skeleton.setVelocities(self._signs * v)
            self._skeleton.resetGeneralizedForces()
            self._q, self._v = self._skeleton.getPositions(), self._skeleton.getVelocities()
            self._positions, self._velocities = np.empty(spec.n_dof), np.empty(spec.n_dof)
            to_project(self._q, self._v, self._signs, self._periodic, self._positions, self._velocities)
            self.steps = self.splits = 0  # steps taken, and of them split (sim_step.MAX_SPLIT)
            self._counts[:] = 0
            self._diverged = False
            self._state = SimState(0.0, self._positions, self._velocities, self._no_torque, self._no_torque)
            self._value = evaluate_at(self._positions, self.model.network, self._gradient, self._anchor,
                                      self._scalars)  # fmt: skip

    @property
    def evaluations(self) -> int:
        """Network evaluations by step() since the last reset: one or two a step near the limit, none far."""
        return int(self._counts[EVALUATIONS])

    @property
    def violations(self) -> int:
        """Enforced steps since the last reset that began below the margin (a split step's pieces each count)."""
        return int(self._counts[VIOLATIONS])

    @property
    def activations(self) -> int:
        """Steps since the last reset in which the learned row pushed (its impulse > 0; pieces each count)."""
        return int(self._counts[ACTIVATIONS])

    def _checked(self, values: Sequence[float], what: str) -> np.ndarray:
        if np.iscomplexobj(values):
            raise ValueError(f"{self.spec.name}: {what} must be real numbers, got complex ones")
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
        torque = np.array(torque)  # a copy: the snapshot keeps it
        if torque.dtype != np.float64 or torque.shape != self._no_torque.shape or not all_finite(torque):
            torque = self._checked(torque, "torque")  # refuses what is not n_dof finite real numbers
        with self._lock:
            if self._diverged:
                raise SimulationDiverged(f"{self.spec.name}: the simulation diverged; call reset()")
            force = self._step(self._signs * torque, self.dt)
            self.steps += 1
            constraint_torque = self._no_torque if force is None else self._signs * force
            self._state = SimState(self._time, self._positions, self._velocities, torque, constraint_torque)

    def _advance(self, v_next: np.ndarray, dt: float) -> None:
        """Integrates the step's end velocities into DART's state, refusing a non-finite or runaway one."""
        n = self.spec.n_dof
        q, v, positions, velocities = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        if not end_step(self._q, v_next, dt, self._signs, self._periodic, q, v, positions, velocities):
            self._diverged = True
            raise SimulationDiverged(
                f"{self.spec.name}: non-finite or runaway state (|v| >= {DIVERGED_SPEED:g} rad/s) after "
                f"t = {self._state.time:.3f} s, q = {self._positions}; the last sane state is kept, call reset()"
            )
        self._skeleton.setPositions(q)
        self._skeleton.setVelocities(v)
        self._q, self._v, self._positions, self._velocities = q, v, positions, velocities
        self._time += dt

    def _step(self, tau: np.ndarray, dt: float, may_split: bool = True) -> np.ndarray | None:
        """One step of dt (docs/simulator.md); returns the constraint force (DART coordinates) or None.

        The free motion's end q_f is where the learned row is linearised, with one network evaluation there;
        where the gradient bound from the last evaluation keeps C(q_f) clear of the margin, the step needs no
        evaluation and runs with the box rows alone, as does every step with the learned limit off. A step
        whose impulse moves its end far is split; within a split, such a piece is solved again with a second
        linearisation."""
        skeleton = self._skeleton
        skeleton.setForces(tau)
        skeleton.computeForwardDynamics()
        self._value = None
        acceleration, work = skeleton.getAccelerations(), self._work
        if self._enforce:
            left = plan_step(self._q, self._v, acceleration, self._positions, dt, self._margin, self._lipschitz,
                             self._periodic, self.model.network, self._box, work, self._scalars,
                             self._counts)  # fmt: skip
        else:
            left = plan_box_step(self._q, self._v, acceleration, self._positions, dt, self._box, work)
        force = None
        if left != NO_ROWS:
            force, mass = np.empty(self.spec.n_dof), skeleton.getMassMatrix()  # the LCP adds the implicit joint terms
            move = solve_step(left, mass, self._implicit, dt, work, self._scalars, self._counts, force)
            if move and may_split:
                return self._split(tau, min(math.ceil(move / RELINEARISATION_MOVE), MAX_SPLIT))
            if move:
                relinearise_step(self._q, self._positions, mass, self._implicit, dt, self.model.network, self._box,
                                 work, self._scalars, self._counts, force)  # fmt: skip
        self._advance(work[0] if force is None else work[1], dt)  # v_free, or v+ with the impulse
        return force

    def _relinearise(self) -> None:
        """relinearise_step on the last step's rows, as a piece of a split step does; for press_into_limits,
        whose throwaway simulator is not stepped again (its work arrays and force are overwritten)."""
        relinearise_step(self._q, self._positions, self._skeleton.getMassMatrix(), self._implicit, self.dt,
                         self.model.network, self._box, self._work, self._scalars, self._counts,
                         np.empty(self.spec.n_dof))  # fmt: skip

    def _split(self, tau: np.ndarray, pieces: int) -> np.ndarray:
        """The step as ``pieces`` steps of dt / pieces under the same torque; their mean constraint force."""
        piece = self.dt / pieces
        total = np.zeros(self.spec.n_dof)
        self.splits += 1
        self._skeleton.setTimeStep(piece)
        try:
            for _ in range(pieces):
                force = self._step(tau, piece, may_split=False)
                if force is not None:
                    total += force
        finally:
            self._skeleton.setTimeStep(self.dt)
        return total / pieces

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
        stays stable and the constraint solve stays exact. Stiffness (N m / rad, finite, >= 0) 0 releases."""
        n_dof, dofs = self.spec.n_dof, list(dofs)
        if not all(isinstance(dof, numbers.Integral) and not isinstance(dof, bool) and 0 <= dof < n_dof
                   for dof in dofs):  # fmt: skip
            raise ValueError(f"{self.spec.name}: dofs must be indices in [0, {n_dof}), got {list(dofs)}")
        if isinstance(stiffness, bool) or not isinstance(stiffness, numbers.Real) or not 0 <= stiffness < np.inf:
            raise ValueError(f"{self.spec.name}: stiffness must be a finite number >= 0, got {stiffness!r}")
        target = self.positions if at is None else self._checked(at, "hold pose")
        with self._lock:
            # DART keeps periodic angles unwrapped: rest at its own coordinate plus the shortest way there.
            rest = self._q + self._signs * wrapped_difference(target, self._positions, self._periodic)
            for dof in dofs:
                handle = self._skeleton.getDof(int(dof))
                handle.setSpringStiffness(float(stiffness))
                handle.setRestPosition(float(rest[dof]))
                self._implicit[1, dof] = handle.getSpringStiffness()


# Exploration torques, standard deviation per DOF (N m): strong against gravity on the limb (about 9 N m
# at the shoulder, 45 N m at the hip with the limb horizontal) so that random torques reach every corner
# of the box, yet a fraction of human peak torques, so that speeds stay human (tens of rad/s at most).
EXPLORATION_TORQUE = {"arm": (8.0, 8.0, 3.0, 5.0), "leg": (25.0, 25.0, 8.0, 12.0, 3.0, 3.0)}
CORRELATION_TIME = 0.2  # s: torques change on the time scale of a limb's swing


def press_into_limits(model: LimbModel) -> None:
    """Step throwaway simulators of the model's limb, the learned limit on and off, pressed against it and
    its box: every compiled kernel of a step runs once. numba loads a kernel's machine code from its cache
    on the first call (20-90 ms), a stall in a real-time loop's first ticks; precompile compiles by this run."""
    torque = np.zeros(model.spec.n_dof)
    torque[3] = PRESS_TORQUE
    for enforce in (False, True):
        simulator = LimbSimulator(model.spec.name, model=model, enforce_learned_limits=enforce)
        for _ in range(PRESS_STEPS):
            simulator.step(torque)
        simulator.value  # noqa: B018  (evaluated on request)
    # A split step relinearises only where an impact moves a piece far, which a press reaches by chance (the
    # left leg's at 30, 60 and 100 N m: no, yes, no): the kernel runs once on the pressed simulator's last rows.
    simulator._relinearise()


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
