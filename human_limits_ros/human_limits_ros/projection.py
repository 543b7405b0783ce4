"""The nearest valid pose: C(q) >= margin and inside the box, found by gradient steps.

Each iteration solves the linearised problem exactly,
min |q - q0|^2 subject to z(q_k) + dz/dq (q - q_k) >= z_margin,
whose answer is q0 moved along the constraint gradient, then projects onto the
box. z is the network's logit (C = sigmoid(z) - 0.5), which keeps its gradient
far from the boundary. Steps are capped so the linearisation holds; the best
feasible iterate (closest to q0) is returned. Poses already valid with the
margin come back unchanged. Vectorised over poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import check_poses
from .model import LimbModel

MAX_STEP = 0.25  # radians per iteration: keeps each step within the linearisation's reach
SLACK = 0.05  # logit units aimed past the margin, so round-off does not land just outside


def margin_logit(margin: float) -> float:
    """The logit z at which C = margin."""
    if not -0.5 < margin < 0.5:
        raise ValueError(f"margin must lie in (-0.5, 0.5), got {margin}")
    p = margin + 0.5
    return float(np.log(p / (1.0 - p)))


@dataclass(frozen=True)
class Projection:
    positions: np.ndarray  # (N, n_dof)
    value: np.ndarray  # (N,) C at the answer
    success: np.ndarray  # (N,) bool: inside the box with C >= margin
    distance: np.ndarray  # (N,) |answer - input| in radians
    iterations: int


def project_to_valid(model: LimbModel, q0: np.ndarray, margin: float = 0.0, max_iterations: int = 200) -> Projection:
    """Move each pose (N, n_dof) to a nearby pose with C >= margin inside the box."""
    spec = model.spec
    q0 = check_poses(spec, q0)
    goal = margin_logit(margin)
    q = spec.clip_to_box(q0)
    best = q0.copy()
    best_distance = np.full(len(q0), np.inf)
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 - the count is reported
        z, grad = model.logit(q)
        feasible = (z >= goal) & spec.in_box(q)
        distance = np.linalg.norm(q - q0, axis=1)
        better = feasible & (distance < best_distance - 1e-12)
        best[better], best_distance[better] = q[better], distance[better]
        # The linearised problem's answer, from q0: move along grad just enough to reach goal + SLACK.
        shortfall = goal + SLACK - z - np.sum(grad * (q0 - q), axis=1)
        target = q0 + (np.maximum(shortfall, 0.0) / np.maximum(np.sum(grad * grad, axis=1), 1e-12))[:, None] * grad
        step = np.where((best_distance == 0.0)[:, None], 0.0, target - q)  # valid inputs stay put
        length = np.linalg.norm(step, axis=1, keepdims=True)
        step *= np.minimum(1.0, MAX_STEP / np.maximum(length, 1e-12))
        q = spec.clip_to_box(q + step)
        if np.all(np.isfinite(best_distance)) and np.all(length[:, 0] < 1e-6):
            break
    found = np.isfinite(best_distance)
    positions = np.where(found[:, None], best, q)
    value = model.value(positions)
    return Projection(
        positions=positions,
        value=value,
        success=found & (value >= margin) & spec.in_box(positions),
        distance=np.linalg.norm(positions - q0, axis=1),
        iterations=iterations,
    )
