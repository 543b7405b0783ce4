"""What every section of the evaluation shares: sizes, seeded streams, the test sets, JSON-ready numbers.

Each (section, limb) pair draws from its own random stream, derived from the run's seed and the pair's
names, so one section gives the same numbers whether it runs alone or within the whole report.
The report's sizes and seeds: docs/report/report.md.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ..limbs import LimbSpec
from ..margins import SURVEY_IK_TARGETS, SURVEY_INTERIOR, SURVEY_PERTURBED, SURVEY_PROJECTIONS, SURVEY_UNIFORM
from ..model import LimbModel
from ..oracle import PosePrior
from ..sampling import LabelledPoses, balanced_poses, uniform_labelled

T = TypeVar("T")


@dataclass(frozen=True)
class Sizes:
    """How much each section computes; recorded in the report."""

    mode: str
    balanced_per_category: int  # Algorithm 1 test set, per category
    uniform_samples: int  # uniform samples of the box
    simulated_configurations: int  # per mode, sampled every 5 steps along random-torque runs
    simulation_episode_steps: int  # steps (1 ms) per run before a fresh start pose
    simulation_seeds: int  # experiments of that size with the learned limit, seeds seed, seed + 1, ...
    ik_targets: int
    ik_restarts: int
    range_scan_points: int  # flexion angles scanned at each held parent pose
    map_grid: int  # cells per shoulder/hip DOF of the range map
    map_scan_points: int  # flexion angles scanned per cell
    boundary_poses: int  # test poses whose distance to the oracle's boundary is estimated
    boundary_directions: int  # random perturbations per pose and radius
    gradient_samples: int  # box-uniform poses of the |dC/dq| measures
    consistency_samples: int  # poses with C > 0 probed for C < 0 within 0.8 C
    finite_difference_samples: int
    margin_uniform: int  # margin survey (margins.survey_margins): box-uniform poses ...
    margin_perturbed: int  # ... perturbed-valid poses ...
    margin_interior: int  # ... and oracle-valid poses whose m-balls are probed
    margin_projections: int  # the handed-back poses judged at a candidate (handed_back.py): projections per kind ...
    margin_ik_targets: int  # ... and IK answers
    projection_poses: int  # per kind of start (uniform invalid, perturbed valid)
    timing_repetitions: int  # single-pose calls timed
    timing_batch: int  # poses per batched call
    simulator_benchmark_steps: int


QUICK = Sizes(
    mode="quick",
    balanced_per_category=2_000,
    uniform_samples=20_000,
    simulated_configurations=2_000,
    simulation_episode_steps=2_000,
    simulation_seeds=2,
    ik_targets=32,
    ik_restarts=4,
    range_scan_points=1801,
    map_grid=24,
    map_scan_points=91,
    boundary_poses=1_000,
    boundary_directions=8,
    gradient_samples=20_000,
    consistency_samples=1_000,
    finite_difference_samples=2_000,
    margin_uniform=20_000,
    margin_perturbed=10_000,
    margin_interior=1_000,
    margin_projections=400,  # the fewest at which a share of 100 % clears 99 % by its lower confidence bound
    margin_ik_targets=400,
    projection_poses=500,
    timing_repetitions=200,
    timing_batch=10_000,
    simulator_benchmark_steps=1_000,
)
FULL = Sizes(
    mode="full",
    balanced_per_category=50_000,
    uniform_samples=200_000,
    simulated_configurations=40_000,
    simulation_episode_steps=20_000,
    simulation_seeds=5,
    ik_targets=500,
    ik_restarts=8,
    range_scan_points=1801,
    map_grid=72,
    map_scan_points=181,
    boundary_poses=10_000,
    boundary_directions=32,
    gradient_samples=200_000,
    consistency_samples=20_000,
    finite_difference_samples=20_000,
    margin_uniform=SURVEY_UNIFORM,  # the model cards' survey
    margin_perturbed=SURVEY_PERTURBED,
    margin_interior=SURVEY_INTERIOR,
    margin_projections=SURVEY_PROJECTIONS,
    margin_ik_targets=SURVEY_IK_TARGETS,
    projection_poses=10_000,
    timing_repetitions=2_000,
    timing_batch=100_000,
    simulator_benchmark_steps=60_000,
)


class SectionSkipped(Exception):
    """A section cannot run here (a missing optional dependency); the report says why."""


@dataclass
class EvalContext:
    """The oracle, the networks and the run's settings, with the test sets built once per limb."""

    oracle: PosePrior
    models: Mapping[str, LimbModel]
    sizes: Sizes
    seed: int
    network_dir: Path | None  # None: the shipped networks
    # The paper's formulation side by side (docs/distance.md), per limb; empty with paper_note saying why.
    paper_models: Mapping[str, LimbModel] = field(default_factory=dict)
    paper_note: str | None = None
    paper_dir: Path | None = None
    wall_times: dict[str, float] = field(default_factory=dict)  # seconds per section, for the timing section
    _cache: dict[tuple, Any] = field(default_factory=dict, repr=False)

    def rng(self, *names: str) -> np.random.Generator:
        """A stream of its own for one (section, limb), independent of which other sections run."""
        return np.random.default_rng([self.seed, *(zlib.crc32(name.encode()) for name in names)])

    def balanced(self, spec: LimbSpec) -> LabelledPoses:
        """A fresh Algorithm 1 test set: the same poses for every section that reads it."""
        key = ("balanced", spec.name)
        if key not in self._cache:
            self._cache[key] = balanced_poses(self.oracle, spec, self.sizes.balanced_per_category, self.rng(*key))
        return self._cache[key]

    def uniform(self, spec: LimbSpec) -> LabelledPoses:
        """Uniform samples of the box with the oracle's categories."""
        key = ("uniform", spec.name)
        if key not in self._cache:
            self._cache[key] = uniform_labelled(self.oracle, spec, self.sizes.uniform_samples, self.rng(*key))
        return self._cache[key]

    def cached(self, key: tuple, compute: Callable[[], T]) -> T:
        """compute() once per key: a run that two sections show (the IK solutions, the simulated poses) is
        computed once, from streams of its own, so each section's numbers stay the same alone or together."""
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    def seed_note(self, samples: str) -> str:
        """What every caption states: the sample size and the seed."""
        return f"{samples}; seed {self.seed}"


@dataclass(frozen=True)
class Section:
    """One part of the report: numbers per limb (measure), then figures and Markdown from those numbers."""

    key: str
    title: str
    deterministic: bool  # a rerun with the same seed gives the same numbers
    applies: Callable[[LimbSpec], bool]
    measure: Callable[[EvalContext, LimbModel], dict]
    render: Callable[[EvalContext, dict[str, dict], Any], str]  # (ctx, numbers per limb, FigureWriter) -> Markdown


def every_limb(_spec: LimbSpec) -> bool:
    return True


def sim_experiments():
    """The simulator's experiments module, or SectionSkipped where DART is not installed."""
    try:
        from .. import sim_experiments as experiments
    except ImportError as error:
        raise SectionSkipped(f"the DART simulator is unavailable here ({error})") from None
    return experiments


SIGNIFICANT_DIGITS = 6


def json_ready(value: Any) -> Any:
    """Plain JSON types, floats to 6 significant digits, NaN and inf as null: what the report prints is this."""
    if isinstance(value, Mapping):
        return {str(key): json_ready(item) for key, item in value.items()}
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, (list, tuple)):
        return [json_ready(item) for item in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value) + 0.0  # -0.0 prints as 0
        return float(f"{value:.{SIGNIFICANT_DIGITS}g}") if math.isfinite(value) else None
    return value
