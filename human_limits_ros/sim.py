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
from dataclasses import dataclass
from typing import NamedTuple

import dartpy as dart
import numpy as np
from numba import njit

from .limbs import LimbSpec, get_limb
from .model import LimbModel, load_limb_model

# The frame permutation of docs/dartpy.md: P Rx(a) Ry(b) Rz(c) P^T = Rz(a) Rx(b) Ry(c).
EULER_PERMUTATION = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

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
# linearised again halfway along its move and solved once more: C's curvature over the move would otherwise
# leave up to a degree (measured at twice the exploration torques, 46 rad/s: -0.9 degrees; relinearised at the
# impulse's end -1.5 on a leg at 80 rad/s, halfway -0.36; docs/simulator.md).
RELINEARISATION_MOVE = np.radians(0.25)
# Relative compliance on the LCP diagonal: keeps the active rows' system regular when the learned row is
# (nearly) parallel to a box row, and changes a well-posed answer by one part in 10^9 (DART's CFM too).
CONSTRAINT_FORCE_MIXING = 1e-9
GAUSS_SEIDEL_SWEEPS = 100  # only when exact pivoting fails (a singular or cycling active set)
DIVERGED_SPEED = 1e3  # rad/s: beyond this the state is no longer physical

BODY_MASS = 73.0  # kg, de Leva's male reference subject


@dataclass(frozen=True)
class Segment:
    """De Leva (1996) Table 4, males: mass share, CoM and radii of gyration as fractions of length."""

    mass_fraction: float
    com_fraction: float  # from the proximal joint along the segment
    gyration_sagittal: float  # about the antero-posterior axis
    gyration_transverse: float  # about the medio-lateral axis (flexion)
    gyration_longitudinal: float


UPPER_ARM = Segment(0.0271, 0.5772, 0.285, 0.269, 0.158)
FOREARM = Segment(0.0162, 0.4574, 0.276, 0.265, 0.121)
HAND = Segment(0.0061, 0.7900, 0.628, 0.513, 0.401)  # wrist to 3rd metacarpale
HAND_LENGTH = 0.0862  # m, de Leva's male hand (wrist joint centre to MET3)
THIGH = Segment(0.1416, 0.4095, 0.329, 0.329, 0.149)
SHANK = Segment(0.0433, 0.4459, 0.255, 0.249, 0.103)
FOOT = Segment(0.0137, 0.4415, 0.257, 0.245, 0.124)  # heel to toe tip
SEGMENTS = {"arm": (UPPER_ARM, FOREARM), "leg": (THIGH, SHANK, FOOT)}

# Viscous joint damping (N m s/rad) per DOF: a passive human joint is well damped; these keep random
# torques from spinning the Euler coordinates into gimbal lock (docs/dartpy.md) without freezing motion.
# The ankle's is as high as the hip's: the foot is light (1 kg), and with less it whips at tens of rad/s
# under a few N m, far faster than a foot moves and beyond what one linearisation per step can follow.
DEFAULT_DAMPING = {"arm": (0.5, 0.5, 0.5, 0.3), "leg": (1.0, 1.0, 1.0, 0.5, 1.0, 1.0)}
NEUTRAL_MARGIN = 0.05  # C the default pose must clear


class SimulationDiverged(RuntimeError):
    """The state became non-finite or unphysically fast; call reset()."""


def _isometry(rotation: np.ndarray, translation: Sequence[float]) -> dart.math.Isometry3:
    transform = dart.math.Isometry3()
    transform.set_rotation(np.asarray(rotation, dtype=float))
    transform.set_translation(np.asarray(translation, dtype=float))
    return transform


def _segment_inertia(segment: Segment, length: float, direction: np.ndarray, body_mass: float) -> dart.dynamics.Inertia:
    """Mass, CoM and principal moments of one segment in its body frame (long axis = ``direction``)."""
    mass = segment.mass_fraction * body_mass
    long_axis = int(np.argmax(np.abs(direction)))
    moments = np.empty(3)
    moments[0] = mass * (segment.gyration_transverse * length) ** 2  # x: medio-lateral
    other = 3 - long_axis  # y or z, whichever is not the long axis (x never is)
    moments[long_axis] = mass * (segment.gyration_longitudinal * length) ** 2
    moments[other] = mass * (segment.gyration_sagittal * length) ** 2
    return dart.dynamics.Inertia(mass, segment.com_fraction * length * direction, np.diag(moments))


class _Skeleton(NamedTuple):
    skeleton: dart.dynamics.Skeleton
    bodies: tuple  # limb bodies, root to tip, each with its origin at its proximal joint
    limited_joints: tuple  # joints with a bounded DOF: DART's position limits hold the box
    tip_offset: np.ndarray  # the last point in the last body's frame
    dart_signs: np.ndarray  # q_dart = dart_signs * q


def _build_skeleton(spec: LimbSpec, lengths: np.ndarray, damping: np.ndarray, body_mass: float) -> _Skeleton:
    """Torso welded to the world, then one joint per point of the limb table with its DOFs."""
    skeleton = dart.dynamics.Skeleton(spec.name)
    _, torso = skeleton.createWeldJointAndBodyNodePair(None)
    torso.setName("torso")
    dart_signs = np.ones(spec.n_dof)
    parent, offset, bodies, limited = torso, np.asarray(spec.root, dtype=float), [], []
    directions = np.asarray(spec.segment_directions, dtype=float)
    for point, segment in enumerate(SEGMENTS[spec.kind]):
        dofs = [i for i, axis in enumerate(spec.joint_axes) if axis.point == point]
        unit = [np.eye(3)[spec.joint_axes[i].axis] * spec.joint_axes[i].sign for i in dofs]
        if len(dofs) == 3:  # shoulder/hip: Euler z-x-y through the permutation; DART holds sign * q
            joint, body = skeleton.createEulerJointAndBodyNodePair(parent)
            joint.setTransformFromParentBodyNode(_isometry(EULER_PERMUTATION, offset))
            joint.setTransformFromChildBodyNode(_isometry(EULER_PERMUTATION, np.zeros(3)))
            dart_signs[dofs] = [spec.joint_axes[i].sign for i in dofs]
        elif len(dofs) == 2:
            joint, body = skeleton.createUniversalJointAndBodyNodePair(parent)
            joint.setAxis1(unit[0])
            joint.setAxis2(unit[1])
            joint.setTransformFromParentBodyNode(_isometry(np.eye(3), offset))
        else:
            joint, body = skeleton.createRevoluteJointAndBodyNodePair(parent)
            joint.setAxis(unit[0])
            joint.setTransformFromParentBodyNode(_isometry(np.eye(3), offset))
        joint.setName(spec.point_names[point])
        body.setName(f"{spec.name}_segment_{point}")
        body.setInertia(_segment_inertia(segment, lengths[point], directions[point], body_mass))
        for k, dof in enumerate(dofs):
            joint.setDofName(k, spec.dof_names[dof])
            joint.setDampingCoefficient(k, damping[dof])
            if not spec.periodic[dof]:
                low, high = sorted((dart_signs[dof] * spec.lower[dof], dart_signs[dof] * spec.upper[dof]))
                joint.setPositionLowerLimit(k, low)
                joint.setPositionUpperLimit(k, high)
        if any(not spec.periodic[dof] for dof in dofs):
            limited.append(joint)
        parent, offset = body, lengths[point] * directions[point]
        bodies.append(body)
    if spec.kind == "arm":  # the hand rides rigidly on the forearm, beyond the wrist
        weld, hand = skeleton.createWeldJointAndBodyNodePair(parent)
        weld.setTransformFromParentBodyNode(_isometry(np.eye(3), offset))
        hand.setName(f"{spec.name}_hand")
        hand.setInertia(_segment_inertia(HAND, HAND_LENGTH, directions[-1], body_mass))
    return _Skeleton(skeleton, tuple(bodies), tuple(limited), offset, dart_signs)


# ---------------------------------------------------------------------------------------------------------
# The LCP of the step, in DART's coordinates (q_dart = signs * q).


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


class _Box(NamedTuple):
    """The training box in DART's coordinates (q_dart = signs * q), as the compiled row builders read it."""

    signs: np.ndarray
    bounded_dofs: np.ndarray  # the DOFs with box rows, in row order
    lower: np.ndarray
    upper: np.ndarray


@njit(cache=True, nogil=True)
def _build_rows(q, goal, value_at, gradient_at, v_at, v_free, dt, box, rows, targets):  # pragma: no cover - compiled
    """The learned row linearised where velocity v_at ends the step, G v+ >= G v_at + (goal - C(q + dt v_at)) / dt,
    and the box rows' targets (their G is fixed). Returns whether v_free violates any row: if not, lam = 0."""
    at, free = 0.0, 0.0
    for j in range(q.shape[0]):
        rows[0, j] = gradient_at[j] * box.signs[j]
        at += rows[0, j] * v_at[j]
        free += rows[0, j] * v_free[j]
    targets[0] = at + (goal - value_at) / dt
    box_violated = _box_violated(q, box, v_free, dt, targets[1:])  # fills the targets
    return box_violated or free < targets[0]


@njit(cache=True, nogil=True)
def _box_violated(q, box, v_free, dt, targets):  # pragma: no cover - compiled
    """The box rows' targets alone (the learned constraint off); returns whether v_free violates one."""
    violated, row = False, 0
    for j in box.bounded_dofs:
        targets[row] = (box.lower[j] - q[j]) / dt
        targets[row + 1] = (q[j] - box.upper[j]) / dt
        violated |= v_free[j] < targets[row] or -v_free[j] < targets[row + 1]
        row += 2
    return violated


@njit(cache=True, nogil=True)
def _solve_rows(rows, targets, v_free, aug_mass, dt, impulses, force, v_plus):  # pragma: no cover - compiled
    """The step's LCP: lam >= 0, G v+ - b >= 0, complementary, v+ = v_free + W G^T lam; force = G^T lam / dt.

    Writes force and v+; returns the first row's slack G_0 v+ - b_0 (>= 0, 0 where it pushes)."""
    m, n = rows.shape
    # W G^T by Cholesky of the (symmetric positive definite) augmented mass matrix: n <= 6, by hand.
    factor = np.zeros((n, n))
    for j in range(n):
        total = aug_mass[j, j]
        for k in range(j):
            total -= factor[j, k] * factor[j, k]
        factor[j, j] = np.sqrt(total)
        for i in range(j + 1, n):
            total = aug_mass[i, j]
            for k in range(j):
                total -= factor[i, k] * factor[j, k]
            factor[i, j] = total / factor[j, j]
    w_rows = np.empty((n, m))
    for r in range(m):
        for i in range(n):  # forward substitution, L y = g_r
            total = rows[r, i]
            for k in range(i):
                total -= factor[i, k] * w_rows[k, r]
            w_rows[i, r] = total / factor[i, i]
        for i in range(n - 1, -1, -1):  # back substitution, L^T x = y
            total = w_rows[i, r]
            for k in range(i + 1, n):
                total -= factor[k, i] * w_rows[k, r]
            w_rows[i, r] = total / factor[i, i]
    delassus = rows @ w_rows
    for i in range(m):
        delassus[i, i] *= 1.0 + CONSTRAINT_FORCE_MIXING
    residual = rows @ v_free - targets
    if not _pivot(delassus, residual, impulses):
        _gauss_seidel(delassus, residual, impulses)
    slack = -targets[0]
    for j in range(n):
        total, change = 0.0, 0.0
        for i in range(m):
            total += rows[i, j] * impulses[i]
            change += w_rows[j, i] * impulses[i]
        force[j] = total / dt
        v_plus[j] = v_free[j] + change
        slack += rows[0, j] * v_plus[j]
    return slack


@njit(cache=True, nogil=True)
def _pivot(delassus, residual, impulses):  # pragma: no cover - compiled
    """Exact LCP (A lam + r >= 0, lam >= 0, complementary) by active-set pivoting: the active rows' equations
    are solved exactly, a negative impulse leaves the set, the worst violated row joins it. Returns False
    if it cycles or meets a singular set (then Gauss-Seidel takes over from where it stopped)."""
    m = residual.shape[0]
    active = residual < 0.0
    slack_tolerance = 1e-9 * (1.0 + np.abs(residual).max())
    for _ in range(4 * m):
        impulses[:] = 0.0
        index = np.flatnonzero(active)
        k = index.shape[0]
        if k:
            matrix, rhs = np.empty((k, k)), np.empty(k)
            for a in range(k):
                rhs[a] = -residual[index[a]]
                for b in range(k):
                    matrix[a, b] = delassus[index[a], index[b]]
            singular = 1e-12 * np.abs(matrix).max()
            for c in range(k):  # Gaussian elimination with partial pivoting
                p = c + np.argmax(np.abs(matrix[c:, c]))
                if abs(matrix[p, c]) <= singular:
                    return False
                if p != c:
                    for b in range(k):
                        matrix[c, b], matrix[p, b] = matrix[p, b], matrix[c, b]
                    rhs[c], rhs[p] = rhs[p], rhs[c]
                for r in range(c + 1, k):
                    f = matrix[r, c] / matrix[c, c]
                    for b in range(c, k):
                        matrix[r, b] -= f * matrix[c, b]
                    rhs[r] -= f * rhs[c]
            for c in range(k - 1, -1, -1):
                total = rhs[c]
                for b in range(c + 1, k):
                    total -= matrix[c, b] * impulses[index[b]]
                impulses[index[c]] = total / matrix[c, c]
            worst = index[np.argmin(impulses[index])]
            if impulses[worst] < 0.0:
                active[worst] = False
                continue
        slack = delassus @ impulses + residual
        worst, lowest = -1, -slack_tolerance
        for i in range(m):
            if not active[i] and slack[i] < lowest:
                worst, lowest = i, slack[i]
        if worst < 0:
            return True
        active[worst] = True
    return False


@njit(cache=True, nogil=True)
def _gauss_seidel(delassus, residual, impulses):  # pragma: no cover - compiled
    """Projected Gauss-Seidel, warm-started from ``impulses`` (clipped to >= 0): the fallback of _pivot."""
    m = residual.shape[0]
    for i in range(m):
        impulses[i] = max(impulses[i], 0.0)
    for _ in range(GAUSS_SEIDEL_SWEEPS):
        change = 0.0
        for i in range(m):
            if delassus[i, i] <= 0.0:  # a zero row (a flat network) cannot push
                continue
            slack = residual[i]
            for k in range(m):
                slack += delassus[i, k] * impulses[k]
            updated = max(0.0, impulses[i] - slack / delassus[i, i])
            change = max(change, abs(updated - impulses[i]) * delassus[i, i])
            impulses[i] = updated
        if change < 1e-12:
            break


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
        built = _build_skeleton(spec, lengths, damping, body_mass)
        self._skeleton, self._bodies, self._limited_joints, self._tip, self._signs = built
        self._world = dart.simulation.World()
        self._world.setTimeStep(self.dt)
        self._world.setGravity(gravity)
        self._world.addSkeleton(self._skeleton)
        self._gradient = np.zeros(n)  # dC/dq of the last evaluation, this limb's coordinates
        self._periodic = np.array(spec.periodic, dtype=bool)
        bounded_dofs = np.flatnonzero(~self._periodic)
        lower, upper = np.sort([self._signs * spec.lower, self._signs * spec.upper], axis=0)
        self._box = _Box(self._signs, bounded_dofs, lower, upper)
        self._rows = np.zeros((1 + 2 * len(bounded_dofs), n))
        for k, dof in enumerate(bounded_dofs):
            self._rows[1 + 2 * k, dof], self._rows[2 + 2 * k, dof] = 1.0, -1.0
        self._targets, self._impulses = np.zeros(len(self._rows)), np.zeros(len(self._rows))
        self._box_rows = np.ascontiguousarray(self._rows[1:])  # the box rows alone, for the learned limit off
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
        goal = self._margin + TARGET_CLEARANCE
        clear = self._lipschitz is not None and _distance_bound(
            self._anchor_value, self._anchor, self._end_pose, self._periodic, self._lipschitz
        ) >= self._margin + SKIP_CLEARANCE
        if not self._enforce or clear:
            force = None
            if _box_violated(self._q, self._box, self._v_free, dt, self._box_targets):
                force = np.empty(self.spec.n_dof)
                _solve_rows(self._box_rows, self._box_targets, self._v_free, skeleton.getAugMassMatrix(), dt,
                            self._box_impulses, force, self._v_plus)  # fmt: skip
                skeleton.setForces(tau + force)
            self._advance()
            return force
        value_free = self._evaluate(self._end_pose)
        self.evaluations += 1
        # C where the step begins, to first order from where the free motion ends (C is a smooth distance).
        value_now = value_free - float(self._gradient @ (self._end_pose - self._positions))
        if value_now < self._margin:
            self.violations += 1
            goal = value_now + min(ERROR_REDUCTION * (goal - value_now), MAX_ERROR_REDUCTION_VELOCITY * dt)
        force = None
        if _build_rows(self._q, goal, value_free, self._gradient, self._v_free, self._v_free, dt, self._box,
                       self._rows, self._targets):  # fmt: skip
            force, mass = np.empty(self.spec.n_dof), skeleton.getAugMassMatrix()
            _solve_rows(self._rows, self._targets, self._v_free, mass, dt, self._impulses, force, self._v_plus)
            if dt * np.abs(self._v_plus - self._v_free).max() > RELINEARISATION_MOVE:
                v_at = 0.5 * (self._v_free + self._v_plus)
                value_at = self._evaluate(self._positions + dt * self._signs * v_at)
                self.evaluations += 1
                _build_rows(self._q, goal, value_at, self._gradient, v_at, self._v_free, dt, self._box, self._rows,
                            self._targets)  # fmt: skip
                _solve_rows(self._rows, self._targets, self._v_free, mass, dt, self._impulses, force, self._v_plus)
            self.activations += self._impulses[0] > 0.0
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
