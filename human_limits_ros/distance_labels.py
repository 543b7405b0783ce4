"""The oracle's signed distance at sample poses, estimated by ray search: what the networks are fitted to.

Along each ray from a pose, the oracle is asked at a ladder of radii until its verdict flips, then the
flip is bisected; the estimate is the shortest flip over all rays (an upper bound of the true distance),
positive where the oracle calls the pose valid, capped at ``MAX_DISTANCE``. Rays: the joint axes both
ways, random directions, then rounds of directions in narrowing cones around the best so far. The metric
is joint space, Euclidean over the limb's DOFs (full circles on the circle). Why: docs/distance.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .limbs import LimbSpec
from .margins import unit_directions
from .oracle import PosePrior
from .sampling import oracle_valid

MAX_DISTANCE = np.radians(20.0)  # beyond this the estimate is a floor: "at least this far"
LADDER = np.radians((0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0))
BISECTIONS = 5  # the flip located to 1/32 of its ladder step (<= 0.16 deg)
CHUNK = 50_000  # poses searched together


@dataclass(frozen=True)
class RaySearch:
    """How hard to look: random directions, then (cone width in radians of direction, directions) rounds."""

    random_directions: int = 24
    refinements: tuple[tuple[float, int], ...] = ((0.3, 8), (0.12, 8))


def _first_flip(oracle: PosePrior, spec: LimbSpec, q: np.ndarray, valid: np.ndarray, direction: np.ndarray,
                shortest: np.ndarray) -> np.ndarray:  # fmt: skip
    """(N,) distance along ``direction`` to the oracle's first flip, inf where none comes before ``shortest``."""
    found, low = np.full(len(q), np.inf), np.zeros(len(q))
    pending, previous = np.ones(len(q), dtype=bool), 0.0
    for radius in LADDER:
        pending &= radius <= shortest
        index = np.flatnonzero(pending)
        if not index.size:
            break
        flipped = oracle_valid(oracle, spec, q[index] + radius * direction[index]) != valid[index]
        found[index[flipped]], low[index[flipped]] = radius, previous
        pending[index[flipped]] = False
        previous = radius
    index = np.flatnonzero(np.isfinite(found))
    low, high = low[index], found[index]
    for _ in range(BISECTIONS):
        middle = 0.5 * (low + high)
        flipped = oracle_valid(oracle, spec, q[index] + middle[:, None] * direction[index]) != valid[index]
        high, low = np.where(flipped, middle, high), np.where(flipped, low, middle)
    found[index] = high
    return found


def _closer(oracle: PosePrior, spec: LimbSpec, q: np.ndarray, valid: np.ndarray, direction: np.ndarray,
            shortest: np.ndarray, best: np.ndarray) -> None:  # fmt: skip
    """Search along ``direction``; where it finds a closer flip, update ``shortest`` and ``best`` in place."""
    reach = _first_flip(oracle, spec, q, valid, direction, shortest)
    closer = reach < shortest
    shortest[closer], best[closer] = reach[closer], direction[closer]


def signed_distance(
    oracle: PosePrior, spec: LimbSpec, q: np.ndarray, rng: np.random.Generator, search: RaySearch = RaySearch()
) -> tuple[np.ndarray, np.ndarray]:
    """(estimated signed distance (N,) in radians, the oracle's verdict (N,)) of poses q (N, n_dof)."""
    distance, verdict = np.empty(len(q)), np.empty(len(q), dtype=bool)
    for start in range(0, len(q), CHUNK):
        poses = q[start : start + CHUNK]
        n = len(poses)
        valid = oracle_valid(oracle, spec, poses)
        shortest, best = np.full(n, MAX_DISTANCE), unit_directions(rng, n, spec.n_dof)
        directions = [np.broadcast_to(sign * axis, (n, spec.n_dof)) for axis in np.eye(spec.n_dof) for sign in (1, -1)]
        directions += [unit_directions(rng, n, spec.n_dof) for _ in range(search.random_directions)]
        for direction in directions:
            _closer(oracle, spec, poses, valid, direction, shortest, best)
        for width, count in search.refinements:
            for _ in range(count):
                direction = best + width * rng.normal(size=best.shape)
                _closer(oracle, spec, poses, valid, direction / np.linalg.norm(direction, axis=1, keepdims=True),
                        shortest, best)  # fmt: skip
        distance[start : start + n] = np.where(valid, shortest, -shortest)
        verdict[start : start + n] = valid
    return distance, verdict
