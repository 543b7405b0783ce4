"""The poses the package hands back at a margin, drawn once for the margin survey to judge by the oracle.

What a caller of the projection and IK services gets at a candidate margin: projections of box-uniform poses
the oracle calls invalid and of perturbed-valid poses (``project_to_valid``), and IK answers for random
targets (``solve_ik``). ``margins.MarginSurvey.judged`` asks for them candidate by candidate; the safety
margin is one at which every kind is oracle-valid at least 99 % of the time (docs/distance.md).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .ik import RESTARTS, random_targets, solve_ik
from .margins import SURVEY_IK_TARGETS, SURVEY_PROJECTIONS, perturbed_valid_poses
from .model import LimbModel
from .oracle import PosePrior
from .projection import project_to_valid
from .sampling import oracle_invalid_poses


def handed_back_poses(
    model: LimbModel,
    oracle: PosePrior,
    rng: np.random.Generator,
    projections: int = SURVEY_PROJECTIONS,
    ik_targets: int = SURVEY_IK_TARGETS,
    ik_restarts: int = RESTARTS,
) -> Callable[[float], dict[str, np.ndarray]]:
    """margin -> the poses handed back at it, by kind; the starts and targets are drawn here, once, so that
    every candidate is judged on the same ones."""
    spec = model.spec
    uniform_invalid = oracle_invalid_poses(oracle, spec, projections, rng)
    perturbed_valid = perturbed_valid_poses(oracle, spec, projections, rng)
    targets = random_targets(spec, ik_targets, rng)

    def at(margin: float) -> dict[str, np.ndarray]:
        return {
            "projection_uniform_invalid": project_to_valid(model, uniform_invalid, margin).positions,
            "projection_perturbed_valid": project_to_valid(model, perturbed_valid, margin).positions,
            "ik": solve_ik(model, targets, margin=margin, restarts=ik_restarts).positions,
        }

    return at
