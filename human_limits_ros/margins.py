"""How far from the limit a network's C(q) can be trusted: its margins judged against the oracle.

``survey_margins`` measures, per candidate margin m, the oracle's verdict on the poses with C >= m
(uniform poses of the box, and oracle-valid poses perturbed by N(0, 10°) per DOF, as a limb moved around
real poses), on the level set C = m itself (where projection, IK and the simulator hand poses back), and how
much of the oracle's m-interior (valid poses whose m-ball is valid) has C >= m. Given the poses the package
hands back at a candidate (projections, IK answers: handed_back.py), it judges them too, candidate by
candidate in the order the rule takes them. ``MarginSurvey.safety_margin`` is the smallest candidate meeting
the precisions (each by its lower confidence bound), with the interior recall where one does; training writes
it into the model card. Why and how: docs/distance.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from .limbs import LimbSpec
from .oracle import PosePrior
from .sampling import oracle_valid, rejection_sample

CANDIDATES_DEG = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
PERTURBATION_DEG = 10.0  # standard deviation per DOF of the perturbed-valid poses
SAFE_PRECISION = 0.99  # poses with C >= m that the oracle calls valid, on both distributions, and at C = m
# ... as the lower confidence bound of the sampled share (Wilson, this many standard errors): the share is
# measured on a few thousand poses, and a margin that meets 99 % only on its sample misses it on fresh ones
CONFIDENCE_Z = 2.0
LEVEL_BAND = np.radians(0.5)  # "at C = m": the uniform and perturbed poses with m <= C < m + this
INTERIOR_RECALL = 0.90  # share of the oracle's m-interior with C >= m
BALL_DIRECTIONS = 16  # random directions probing an m-ball ...
BALL_FRACTIONS = (1.0 / 3.0, 2.0 / 3.0, 1.0)  # ... at these fractions of its radius
# The survey's sizes, for the model cards (training) and the report's full run: box-uniform poses,
# perturbed-valid poses, and valid poses whose m-balls are probed. The level sets C = m then hold 12,000-78,000
# poses per candidate, so that a share's lower confidence bound lies 0.1 points under it, not 0.3 (a tenth of
# these sizes did: docs/distance.md); about 100 s a limb, 3-8 minutes with the handed-back poses judged.
SURVEY_UNIFORM, SURVEY_PERTURBED, SURVEY_INTERIOR = 4_000_000, 1_000_000, 200_000
# ... and of the handed-back poses judged at a candidate: projections per kind of start, and IK targets
SURVEY_PROJECTIONS, SURVEY_IK_TARGETS = 3_000, 3_000


def unit_directions(rng: np.random.Generator, count: int, n_dof: int) -> np.ndarray:
    """(count, n_dof) directions uniform on the unit sphere of joint space."""
    directions = rng.normal(size=(count, n_dof))
    return directions / np.linalg.norm(directions, axis=1, keepdims=True)


def ball_valid(oracle: PosePrior, spec: LimbSpec, q: np.ndarray, radius: float, rng: np.random.Generator) -> np.ndarray:
    """(N,) whether the oracle calls q and its probed radius-ball valid (BALL_DIRECTIONS x BALL_FRACTIONS points).

    The oracle judges joint positions, so it has a verdict beyond the box faces too; the ball is not clipped."""
    inside = oracle_valid(oracle, spec, q)
    for _ in range(BALL_DIRECTIONS):
        step = radius * unit_directions(rng, len(q), spec.n_dof)
        for fraction in BALL_FRACTIONS:
            inside &= oracle_valid(oracle, spec, q + fraction * step)
    return inside


def perturbed_valid_poses(oracle: PosePrior, spec: LimbSpec, count: int, rng: np.random.Generator) -> np.ndarray:
    """Oracle-valid poses of the box, each DOF moved by N(0, PERTURBATION_DEG); those left inside the box."""

    def draw() -> np.ndarray:
        q = spec.sample_box(100_000, rng)
        q = q[oracle_valid(oracle, spec, q)]
        q = q + rng.normal(scale=np.radians(PERTURBATION_DEG), size=q.shape)
        return q[spec.in_box(q)]

    return rejection_sample(count, draw)


@dataclass(frozen=True)
class MarginSurvey:
    """Per candidate margin (radians): precision of C >= m and recall of the oracle's m-interior."""

    margins: np.ndarray
    uniform_precision: np.ndarray  # oracle-valid share of box-uniform poses with C >= m (NaN: none selected)
    uniform_selected: np.ndarray  # how many were selected
    perturbed_precision: np.ndarray
    perturbed_selected: np.ndarray
    level_precision: np.ndarray  # oracle-valid share of the uniform and perturbed poses with m <= C < m + LEVEL_BAND
    level_selected: np.ndarray
    interior_share: np.ndarray  # share of oracle-valid uniform poses whose m-ball is valid
    interior_recall: np.ndarray  # share of those with C >= m
    samples: dict  # sample sizes, for the card and the report
    # The handed-back poses judged, one row per candidate judged (margin_deg, and per kind its oracle-valid share,
    # count and lower bound), and per candidate whether they passed (None: no handed-back poses given, none judged).
    handed_back: tuple[dict, ...] = ()
    handed_back_passed: np.ndarray | None = None

    def surveyed_precise(self) -> np.ndarray:
        """(margins,) whether each candidate meets the three precisions of the survey's own poses, each by its
        lower confidence bound."""
        with np.errstate(invalid="ignore"):
            return (
                (precision_lower_bound(self.uniform_precision, self.uniform_selected) >= SAFE_PRECISION)
                & (precision_lower_bound(self.perturbed_precision, self.perturbed_selected) >= SAFE_PRECISION)
                & (np.isnan(self.level_precision)  # none there: vacuous
                   | (precision_lower_bound(self.level_precision, self.level_selected) >= SAFE_PRECISION))
            )  # fmt: skip

    def precise(self) -> np.ndarray:
        """(margins,) surveyed_precise, and where handed-back poses were given, their verdicts passed too (a
        candidate not judged does not pass)."""
        precise = self.surveyed_precise()
        return precise if self.handed_back_passed is None else precise & self.handed_back_passed

    def meets(self) -> np.ndarray:
        """(margins,) whether each candidate meets the precisions and the interior recall."""
        with np.errstate(invalid="ignore"):
            return self.precise() & (self.interior_recall >= INTERIOR_RECALL)

    def _rule_order(self) -> list[int]:
        """The candidates in the order safety_margin takes them: those meeting all targets, then the precise."""
        with np.errstate(invalid="ignore"):
            recalled = self.interior_recall >= INTERIOR_RECALL
        surveyed = self.surveyed_precise()
        return list(dict.fromkeys([*np.flatnonzero(surveyed & recalled), *np.flatnonzero(surveyed)]))

    @property
    def safety_margin(self) -> float | None:
        """The smallest candidate meeting all targets (radians); where none does, the smallest that is precise
        (what the node calls safe must be valid; the range it leaves is then below the recall target, and the
        card says so); None if no candidate is precise."""
        for chosen in (self.meets(), self.precise()):
            if chosen.any():
                return float(self.margins[np.argmax(chosen)])
        return None

    def judged(
        self, oracle: PosePrior, spec: LimbSpec, handed_back: Callable[[float], Mapping[str, np.ndarray]]
    ) -> MarginSurvey:
        """This survey with the poses ``handed_back(m)`` at its candidates judged by the oracle (inside the box
        and valid), in the rule's order up to the first candidate at which every kind passes SAFE_PRECISION by
        its lower confidence bound; that one is then the safety margin."""
        passed, rows = np.zeros(len(self.margins), dtype=bool), []
        for index in self._rule_order():
            margin = float(self.margins[index])
            row: dict = {"margin_deg": float(np.round(np.degrees(margin), 9))}
            for kind, poses in handed_back(margin).items():
                share = float(np.mean(spec.in_box(poses) & oracle_valid(oracle, spec, poses)))
                row[kind] = {"oracle_valid": share, "poses": len(poses),
                             "lower_bound": float(precision_lower_bound(share, len(poses)))}  # fmt: skip
            rows.append(row)
            if all(row[kind]["lower_bound"] >= SAFE_PRECISION for kind in row if kind != "margin_deg"):
                passed[index] = True
                break
        return dataclasses.replace(self, handed_back=tuple(rows), handed_back_passed=passed)

    def as_dict(self) -> dict:
        rows = [
            {
                "margin_deg": float(np.round(np.degrees(m), 9)),
                "uniform_precision": _number(self.uniform_precision[i]),
                "uniform_selected": int(self.uniform_selected[i]),
                "perturbed_precision": _number(self.perturbed_precision[i]),
                "perturbed_selected": int(self.perturbed_selected[i]),
                "level_precision": _number(self.level_precision[i]),
                "level_selected": int(self.level_selected[i]),
                "interior_share": _number(self.interior_share[i]),
                "interior_recall": _number(self.interior_recall[i]),
            }
            for i, m in enumerate(self.margins)
        ]
        margin = self.safety_margin
        return {
            "safety_margin_rad": margin,
            "safety_margin_deg": None if margin is None else float(np.round(np.degrees(margin), 9)),
            "meets_interior_recall": bool(margin is not None and self.meets()[self.margins == margin].any()),
            "targets": {"precision": SAFE_PRECISION, "precision_confidence_z": CONFIDENCE_Z,
                        "interior_recall": INTERIOR_RECALL,
                        "level_band_deg": float(np.degrees(LEVEL_BAND))},
            "samples": self.samples,
            "candidates": rows,
            "handed_back": None if self.handed_back_passed is None else list(self.handed_back),
        }


def precision_lower_bound(share: np.ndarray, count: np.ndarray, z: float = CONFIDENCE_Z) -> np.ndarray:
    """The Wilson lower confidence bound of shares measured on ``count`` poses each (NaN where none)."""
    share, count = np.asarray(share, dtype=float), np.asarray(count, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = z * np.sqrt(share * (1.0 - share) / count + z * z / (4.0 * count * count))
        return (share + z * z / (2.0 * count) - spread) / (1.0 + z * z / count)


def _number(value: float) -> float | None:
    return None if np.isnan(value) else float(value)


def _precision(
    values: np.ndarray, truth: np.ndarray, margins: np.ndarray, band: float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """Oracle-valid share and count of the poses with m <= C < m + band, per margin m."""
    selected = (values[None, :] >= margins[:, None]) & (values[None, :] < margins[:, None] + band)
    count = selected.sum(axis=1)
    with np.errstate(invalid="ignore"):
        return (selected & truth[None, :]).sum(axis=1) / count, count


def survey_margins(
    value: Callable[[np.ndarray], np.ndarray],
    oracle: PosePrior,
    spec: LimbSpec,
    rng: np.random.Generator,
    uniform: int = SURVEY_UNIFORM,
    perturbed: int = SURVEY_PERTURBED,
    interior: int = SURVEY_INTERIOR,
    candidates_deg: tuple[float, ...] = CANDIDATES_DEG,
    handed_back: Callable[[float], Mapping[str, np.ndarray]] | None = None,
) -> MarginSurvey:
    """Survey C = ``value(q)`` (radians) against the oracle on fresh draws of ``rng``; with ``handed_back``
    (margin -> the poses the package hands back there, by kind), judge those too (MarginSurvey.judged)."""
    margins = np.radians(np.asarray(candidates_deg, dtype=float))
    q = spec.sample_box(uniform, rng)
    c, truth = value(q), oracle_valid(oracle, spec, q)
    uniform_precision, uniform_selected = _precision(c, truth, margins)
    moved = perturbed_valid_poses(oracle, spec, perturbed, rng)
    moved_value, moved_truth = value(moved), oracle_valid(oracle, spec, moved)
    perturbed_precision, perturbed_selected = _precision(moved_value, moved_truth, margins)
    level_precision, level_selected = _precision(np.concatenate([c, moved_value]), np.concatenate([truth, moved_truth]),
                                                 margins, LEVEL_BAND)  # fmt: skip
    base, base_value = q[truth][:interior], c[truth][:interior]
    share, recall = np.empty(len(margins)), np.empty(len(margins))
    for i, m in enumerate(margins):
        inside = ball_valid(oracle, spec, base, m, rng)
        share[i] = inside.mean() if len(inside) else np.nan
        recall[i] = np.mean(base_value[inside] >= m) if inside.any() else np.nan
    samples = {"uniform": uniform, "perturbed": len(moved), "interior_base": len(base),
               "ball_directions": BALL_DIRECTIONS, "ball_fractions": list(BALL_FRACTIONS)}  # fmt: skip
    survey = MarginSurvey(margins, uniform_precision, uniform_selected, perturbed_precision, perturbed_selected,
                          level_precision, level_selected, share, recall, samples)  # fmt: skip
    return survey if handed_back is None else survey.judged(oracle, spec, handed_back)


BAND = (0.8, 1.25)  # |dC/dq| of a distance near its zero set
NEAR = np.radians(15.0)  # "near": |C| below this
CONSISTENCY_FRACTIONS = (0.2, 0.4, 0.6, 0.8)  # of C, along each probe direction


def gradient_measures(
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], spec: LimbSpec, rng: np.random.Generator,
    uniform: int = 200_000, consistency: int = 20_000, directions: int = 16,
) -> dict:  # fmt: skip
    """How much of a distance C (``evaluate(q) -> (C, dC/dq)``) is: |dC/dq| over box-uniform poses (near the
    zero set and everywhere), and the share of poses with C = d > 0 whose probed 0.8 d-ball (inside the box)
    holds no C < 0 (``directions`` random directions at CONSISTENCY_FRACTIONS of d)."""
    q = spec.sample_box(uniform, rng)
    value, gradient = evaluate(q)
    norm = np.linalg.norm(gradient, axis=1)
    near = np.abs(value) < NEAR
    inside = q[value > 0][:consistency]
    radius = value[value > 0][:consistency]
    broken = np.zeros(len(inside), dtype=bool)
    for _ in range(directions):
        step = unit_directions(rng, len(inside), spec.n_dof) * radius[:, None]
        for fraction in CONSISTENCY_FRACTIONS:
            probe = inside + fraction * step
            broken |= spec.in_box(probe) & (evaluate(probe)[0] < 0.0)
    return {
        "samples": uniform,
        "near_samples": int(near.sum()),
        "near_in_band": float(np.mean((norm[near] >= BAND[0]) & (norm[near] <= BAND[1]))),
        "box_at_least_0.3": float(np.mean(norm >= 0.3)),
        "median": float(np.median(norm)),
        "percentiles_1_5_50_95_99": np.percentile(norm, [1, 5, 50, 95, 99]).tolist(),
        "near_percentiles_1_5_50_95_99": np.percentile(norm[near], [1, 5, 50, 95, 99]).tolist() if near.any() else None,
        "max": float(norm.max()),
        "consistency_samples": len(inside),
        "consistent": float(1.0 - broken.mean()) if len(inside) else None,
    }
