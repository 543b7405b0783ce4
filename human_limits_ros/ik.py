"""Inverse kinematics of a limb's end point with the learned limits as a hard constraint, C(q) >= margin.

Each iteration solves the damped Gauss-Newton step for the reach error subject to the linearised
constraint C(q) + dC/dq dq >= margin exactly (one inequality: a closed-form KKT solution), clips to the
box, and keeps the step only if the new pose keeps the margin and reaches closer. Started from a pose at
the margin, every iterate keeps it, so an unreachable target ends at the closest such pose found, never
at an impossible one. Several starts (the given pose projected to the margin, plus poses beyond it whose
end points lie nearest the target) run side by side, vectorised; the best is kept. The margin is in C's
units: radians of distance for the shipped networks, by default the limb's safety margin.
Why and how well: docs/distance.md ("Using the distance").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .kinematics import check_poses
from .limbs import LimbSpec, wrapped_angle
from .model import LimbModel, check_margin, valid
from .projection import ROUND_OFF, project_to_valid, start_anchors, valid_anchors

TOLERANCE = 1e-4  # metres: converged
TARGET_BALL = 0.9  # random IK targets fill a ball of this share of the limb's reach
RESTARTS = 8  # starts per target: the given pose and the valid anchors nearest the target (the node's default too)


@dataclass(frozen=True)
class IKSolution:
    positions: np.ndarray  # (N, n_dof)
    reach_error: np.ndarray  # (N,) metres
    value: np.ndarray  # (N,) C
    valid: np.ndarray  # (N,) inside the box and C > 0


def reach(spec: LimbSpec) -> float:
    """Root to end effector, stretched (m)."""
    return float(sum(spec.segment_lengths[: spec.point_names.index(spec.end_effector)]))


def random_targets(spec: LimbSpec, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) points uniform in a ball around the root (limb frame, m): TARGET_BALL of the limb's reach."""
    directions = rng.standard_normal((count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return TARGET_BALL * reach(spec) * rng.uniform(0.0, 1.0, (count, 1)) ** (1.0 / 3.0) * directions


def _nearest_starts(model: LimbModel, targets: np.ndarray, count: int, anchors: np.ndarray, lengths) -> np.ndarray:
    """Per target, the anchor poses (N, count, n_dof) whose end points lie nearest to it."""
    reach, _ = model.end_point(anchors, lengths, jacobian=False)
    distance = np.linalg.norm(targets[:, None] - reach[None], axis=2)
    nearest = np.argpartition(distance, min(count, len(anchors) - 1), axis=1)[:, :count]
    return anchors[nearest]


def _descend(model, targets, q, enforce, goal, lengths, iterations):
    """Damped Gauss-Newton with the linearised constraint; vectorised over (targets, starts).

    Each iteration evaluates the network and the kinematics for the rows still descending only, once, at their
    candidate steps: a row keeps C and dC/dq where it stands, as it keeps its end point and Jacobian. A row within
    TOLERANCE of its target never moves again (a step is kept only if it reaches closer), so it keeps the pose it
    converged to at no further cost."""
    spec = model.spec
    n = spec.n_dof
    q = np.array(q, dtype=float)  # updated in place, row by row
    damping = np.full(len(q), 1e-3)
    point, jac = model.end_point(q, lengths)
    if enforce:
        value, grad = model.evaluate(q)
    error = np.linalg.norm(targets - point, axis=1)
    for _ in range(iterations):
        rows = np.flatnonzero(error > TOLERANCE)
        if not len(rows):
            break
        at, at_jac, at_damping, at_target = q[rows], jac[rows], damping[rows], targets[rows]
        residual = at_target - point[rows]
        hessian = np.einsum("nki,nkj->nij", at_jac, at_jac) + at_damping[:, None, None] * np.eye(n)
        step = np.linalg.solve(hessian, np.einsum("nki,nk->ni", at_jac, residual)[..., None])[..., 0]
        if enforce:
            at_grad = grad[rows]
            slack = value[rows] + np.sum(at_grad * step, axis=1) - goal
            h_grad = np.linalg.solve(hessian, at_grad[..., None])[..., 0]
            lam = np.maximum(0.0, -slack) / np.maximum(np.sum(at_grad * h_grad, axis=1), 1e-12)
            step += lam[:, None] * h_grad
        candidate = spec.clip_to_box(at + step)
        new_point, new_jac = model.end_point(candidate, lengths)
        new_error = np.linalg.norm(at_target - new_point, axis=1)
        accept = new_error < error[rows]
        if enforce:  # C only where the step reaches closer
            closer = np.flatnonzero(accept)
            new_value, new_grad = model.evaluate(candidate[closer])
            # ROUND_OFF beyond the margin: judged here among the rows still descending, the answers are judged
            # again among all rows, a different batch (at the margin exactly, the report once found 8-15 % below)
            held = new_value >= goal + ROUND_OFF
            accept[closer[~held]] = False
            value[rows[closer[held]]], grad[rows[closer[held]]] = new_value[held], new_grad[held]
        taken = rows[accept]
        q[taken], point[taken], jac[taken] = candidate[accept], new_point[accept], new_jac[accept]
        error[taken] = new_error[accept]
        damping[rows] = np.where(accept, np.maximum(at_damping / 3.0, 1e-6), np.minimum(at_damping * 4.0, 1e6))
    return q, error


def solve_ik(
    model: LimbModel,
    targets: np.ndarray,
    initial: np.ndarray | None = None,
    enforce_limits: bool = True,
    lengths: Sequence[float] | None = None,
    margin: float | None = None,
    restarts: int = RESTARTS,
    iterations: int = 200,
) -> IKSolution:
    """Poses reaching targets (N, 3) (limb frame, metres) as closely as the limits allow.

    ``initial`` (N, n_dof) or None (the neutral pose). With ``enforce_limits`` the answers keep
    C >= margin (None: the limb's safety margin); without, only the box holds and ``margin``, checked, is
    not used: the restarts start from poses at the safety margin (projection.start_anchors). A start that
    cannot be brought to the margin starts clipped to the box. ``restarts``: starts per target, at least 1.
    The answers' full-circle DOFs lie in [0, 2 pi).
    """
    spec = model.spec
    targets = np.asarray(targets, dtype=float)
    if targets.ndim != 2 or targets.shape[1] != 3 or not np.all(np.isfinite(targets)):
        raise ValueError(f"targets must be finite points of shape (N, 3), got shape {targets.shape}")
    for name, number, least in (("restarts", restarts, 1), ("iterations", iterations, 0)):
        if isinstance(number, bool) or not isinstance(number, int | np.integer) or number < least:
            raise ValueError(f"{name} must be a whole number >= {least}, got {number!r}")
    count = len(targets)
    first = np.tile(spec.neutral, (count, 1)) if initial is None else check_poses(spec, initial)
    if len(first) != count:
        raise ValueError(f"{len(first)} initial poses for {count} targets")
    goal = check_margin(model.default_margin if margin is None else margin)
    if not count:  # as a batched evaluation or projection of no poses
        empty = np.zeros(0)
        return IKSolution(positions=first, reach_error=empty, value=empty, valid=np.zeros(0, dtype=bool))
    first = spec.clip_to_box(first)
    if enforce_limits:
        projected = project_to_valid(model, first, goal)
        first = np.where(projected.success[:, None], projected.positions, first)
    if restarts > 1:
        anchors = valid_anchors(model, goal) if enforce_limits else start_anchors(model)
        extra = _nearest_starts(model, targets, restarts - 1, anchors, lengths)
    else:
        extra = first[:, None][:, :0]
    starts = np.concatenate([first[:, None], extra], axis=1)
    flat_q, flat_error = _descend(
        model,
        np.repeat(targets, starts.shape[1], axis=0),
        starts.reshape(-1, spec.n_dof),
        enforce_limits,
        goal,
        lengths,
        iterations,
    )
    # The full-circle DOFs in [0, 2 pi), as the box samples them: far targets turn them by thousands of radians
    flat_q = np.where(spec.periodic, wrapped_angle(flat_q), flat_q)
    flat_error, flat_value = flat_error.reshape(count, -1), model.value(flat_q).reshape(count, -1)
    if enforce_limits:  # a start that could not be made valid must not win
        flat_error = np.where(flat_value >= goal, flat_error, np.inf)
    best = np.argmin(flat_error, axis=1)
    positions = flat_q.reshape(count, -1, spec.n_dof)[np.arange(count), best]
    value = flat_value[np.arange(count), best]  # the evaluation that judged it
    point, _ = model.end_point(positions, lengths, jacobian=False)
    return IKSolution(
        positions=positions,
        reach_error=np.linalg.norm(targets - point, axis=1),
        value=value,
        valid=valid(spec.in_box(positions), value),
    )
