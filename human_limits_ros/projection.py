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

import functools
from dataclasses import dataclass

import numpy as np

from .kinematics import check_poses
from .model import LimbModel

MAX_STEP = 0.25  # radians per iteration: keeps each step within the linearisation's reach
SLACK = 0.05  # logit units aimed past the margin, so round-off does not land just outside
CONVERGED = 1e-4  # radians: a feasible pose whose next step is shorter has settled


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


@functools.cache
def valid_anchors(model: LimbModel, margin: float, count: int = 4096, seed: int = 0) -> np.ndarray:
    """Poses (<= count, n_dof) comfortably inside the valid set, spread over the box (drawn once per model)."""
    spec = model.spec
    q = spec.sample_box(20 * count, np.random.default_rng(seed))
    return q[model.value(q) >= margin + 0.05][:count]


def _descend(model: LimbModel, q: np.ndarray, q0: np.ndarray, goal: float, active: np.ndarray, max_iterations: int):
    """Gradient steps on the logit for the poses ``active``; updates q in place, returns iterations used."""
    spec = model.spec
    trust = np.full(len(q0), MAX_STEP)  # per-pose step bound: grows on success, halves on failure
    iterations = 0
    while active.size and iterations < max_iterations:
        iterations += 1
        here, start = q[active], q0[active]
        value, grad = model.logit(here)
        feasible = value >= goal
        norm2 = np.maximum(np.sum(grad * grad, axis=1), 1e-12)
        # Infeasible: the nearest point of the linearised constraint from here (reach the boundary).
        # Feasible: the linearised problem's answer seen from q0 (slide along the boundary towards q0).
        reach = (goal + SLACK - value) / norm2
        slide = np.maximum(goal + SLACK - value - np.sum(grad * (start - here), axis=1), 0.0) / norm2
        step = np.where(feasible[:, None], start + slide[:, None] * grad - here, reach[:, None] * grad)
        length = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, trust[active] / np.maximum(length, 1e-12))[:, None]
        candidate = spec.clip_to_box(here + step)
        # A feasible pose only moves to a feasible one; an infeasible one always moves.
        accept = ~feasible | (model.logit(candidate, gradient=False)[0] >= goal)
        q[active[accept]] = candidate[accept]
        trust[active] = np.where(accept, np.minimum(trust[active] * 1.5, MAX_STEP), trust[active] * 0.5)
        small = np.minimum(length, trust[active]) < CONVERGED
        active = active[~(feasible & small)]
    return iterations


def project_to_valid(model: LimbModel, q0: np.ndarray, margin: float = 0.0, max_iterations: int = 200) -> Projection:
    """Move each pose (N, n_dof) to a nearby pose with C >= margin inside the box.

    Poses the gradient steps cannot bring to the valid set (a local maximum of
    C below the margin) restart from the first valid point on the segment to
    the nearest of a set of valid anchor poses, then slide towards the input.
    """
    spec = model.spec
    q0 = check_poses(spec, q0)
    goal = margin_logit(margin)
    q = spec.clip_to_box(q0)
    feasible = model.logit(q, gradient=False)[0] >= goal
    iterations = _descend(model, q, q0, goal, np.flatnonzero(~(feasible & np.all(q == q0, axis=1))), max_iterations)
    stuck = np.flatnonzero(model.logit(q, gradient=False)[0] < goal)
    if stuck.size:
        anchors = valid_anchors(model, margin)
        nearest = anchors[np.argmin(np.linalg.norm(q0[stuck, None] - anchors[None], axis=2), axis=1)]
        fractions = np.linspace(0.0, 1.0, 33)
        line = q[stuck, None] + fractions[None, :, None] * (nearest - q[stuck])[:, None]
        inside = model.logit(line.reshape(-1, spec.n_dof), gradient=False)[0].reshape(len(stuck), -1) >= goal
        q[stuck] = line[np.arange(len(stuck)), np.argmax(inside, axis=1)]  # the anchor itself is valid
        iterations += _descend(model, q, q0, goal, stuck, max_iterations)
    value = model.value(q)
    return Projection(
        positions=q,
        value=value,
        success=(value >= margin) & spec.in_box(q),
        distance=np.linalg.norm(q - q0, axis=1),
        iterations=iterations,
    )
