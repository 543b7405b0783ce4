"""Algorithm 1 of Jiang & Liu: balanced training data from the oracle.

Poses are drawn uniformly in the limb's training box and labelled by the
oracle; the category of a pose is 0 when every bone is valid, else
n_bones - (index of the first invalid bone from the root). Rejection sampling
keeps the first K poses of each category, so the classes are balanced.
The oracle and its categories: docs/oracle.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .limbs import LimbSpec
from .oracle import PosePrior

CHUNK = 100_000  # poses labelled per oracle call: bounded memory, full-speed batches


def oracle_categories(oracle: PosePrior, spec: LimbSpec, q: np.ndarray) -> np.ndarray:
    """(N,) Algorithm 1 categories of poses q (the oracle's compiled judge)."""
    return oracle.limb_categories(spec, q)


def oracle_valid(oracle: PosePrior, spec: LimbSpec, q: np.ndarray) -> np.ndarray:
    """(N,) the oracle's verdict on poses q: every bone valid (category 0)."""
    return oracle.limb_categories(spec, q) == 0


def rejection_sample(count: int, draw: Callable[[], np.ndarray]) -> np.ndarray:
    """The first ``count`` poses of successive ``draw()`` batches, each the accepted poses of one draw."""
    found, total = [], 0
    while total < count:
        found.append(draw())
        total += len(found[-1])
    return np.concatenate(found)[:count]


def oracle_invalid_poses(oracle: PosePrior, spec: LimbSpec, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, n_dof) box-uniform poses the oracle calls invalid."""

    def draw() -> np.ndarray:
        q = spec.sample_box(2 * count + 64, rng)
        return q[~oracle_valid(oracle, spec, q)]

    return rejection_sample(count, draw)


@dataclass(frozen=True)
class LabelledPoses:
    poses: np.ndarray  # (N, n_dof)
    categories: np.ndarray  # (N,) int

    @property
    def valid(self) -> np.ndarray:
        """The training label: category 0."""
        return self.categories == 0


def balanced_poses(
    oracle: PosePrior, spec: LimbSpec, per_category: int, rng: np.random.Generator, progress=None
) -> LabelledPoses:
    """Uniform samples kept K per category (the first K of each), categories in order."""
    n_categories = len(spec.oracle_bones) + 1
    kept: list[list[np.ndarray]] = [[] for _ in range(n_categories)]
    counts = np.zeros(n_categories, dtype=int)
    while counts.min() < per_category:
        q = spec.sample_box(CHUNK, rng)
        labels = oracle_categories(oracle, spec, q)
        for category in range(n_categories):
            take = q[labels == category][: per_category - counts[category]]
            kept[category].append(take)
            counts[category] += len(take)
        if progress is not None:
            progress(int(counts.clip(max=per_category).sum()))
    poses = np.concatenate([np.concatenate(chunks) for chunks in kept])
    return LabelledPoses(poses, np.repeat(np.arange(n_categories), per_category))


def uniform_labelled(oracle: PosePrior, spec: LimbSpec, count: int, rng: np.random.Generator) -> LabelledPoses:
    """Uniform samples of the box with their categories (the unbalanced view)."""
    q = spec.sample_box(count, rng)
    return LabelledPoses(q, oracle_categories(oracle, spec, q))
