"""The margin survey and the gradient measures, on value functions whose answers are known."""

import numpy as np
import pytest

from human_limits_ros.limbs import LIMBS
from human_limits_ros.margins import MarginSurvey, gradient_measures, precision_lower_bound, survey_margins
from human_limits_ros.sampling import oracle_valid

ARM = LIMBS["left_arm"]
SIZES = {"uniform": 20_000, "perturbed": 5_000, "interior": 1_000}


def test_the_oracles_own_verdict_is_safe_at_the_smallest_margin(oracle, rng):
    """C = +-1 rad by the oracle: every selected pose is valid and every interior pose selected."""
    survey = survey_margins(lambda q: np.where(oracle_valid(oracle, ARM, q), 1.0, -1.0), oracle, ARM, rng, **SIZES)
    assert np.all(survey.uniform_precision == 1.0) and np.all(survey.perturbed_precision == 1.0)
    assert np.all(survey.interior_recall == 1.0)
    assert survey.safety_margin == pytest.approx(np.radians(0.5))
    # The oracle's own interior shrinks as the ball grows (the issue measured 71 % at 3 degrees for the arm).
    assert np.all(np.diff(survey.interior_share) <= 0.02) and 0.6 < survey.interior_share[3] < 0.8


def test_calling_every_pose_far_inside_is_never_safe(oracle, rng):
    survey = survey_margins(lambda q: np.ones(len(q)), oracle, ARM, rng, **SIZES)
    assert np.all(survey.uniform_precision < 0.3)  # the arm's valid share of the box is about 18 %
    assert survey.safety_margin is None
    assert survey.as_dict()["safety_margin_deg"] is None


def survey_of(level_precision: list[float], interior_recall: list[float], poses: int = 10**9) -> MarginSurvey:
    """A survey of four candidates, 1° to 4°, whose precisions on the two distributions rise with the margin,
    each measured on ``poses`` poses (by default so many that the confidence bounds are the shares)."""
    return MarginSurvey(
        margins=np.radians([1.0, 2.0, 3.0, 4.0]),
        uniform_precision=np.array([0.95, 0.991, 0.995, 0.999]),
        uniform_selected=np.full(4, poses),
        perturbed_precision=np.array([0.99, 0.985, 0.992, 0.999]),
        perturbed_selected=np.full(4, poses),
        level_precision=np.array(level_precision),
        level_selected=np.full(4, poses),
        interior_share=np.array([0.9, 0.8, 0.7, 0.6]),
        interior_recall=np.array(interior_recall),
        samples={},
    )


def test_the_safety_margin_is_the_smallest_candidate_meeting_every_target():
    survey = survey_of([0.9, 0.95, 0.991, 0.995], [0.99, 0.95, 0.93, 0.85])
    assert survey.meets().tolist() == [False, False, True, False]
    assert survey.safety_margin == np.radians(3.0)
    assert survey.as_dict()["meets_interior_recall"] is True


def test_precision_at_the_level_set_comes_before_the_range_left():
    """Where poses handed back at C = m are not valid often enough, the margin grows past the recall target."""
    survey = survey_of([0.9, 0.95, 0.98, 0.995], [0.99, 0.95, 0.93, 0.85])
    assert survey.meets().tolist() == [False, False, False, False]
    assert survey.safety_margin == np.radians(4.0)
    assert survey.as_dict()["meets_interior_recall"] is False
    none_at_the_level = survey_of([np.nan] * 4, [0.99, 0.95, 0.93, 0.85])  # no pose there: nothing handed back
    assert none_at_the_level.safety_margin == np.radians(3.0)
    assert survey_of([0.9] * 4, [0.99] * 4).safety_margin is None


def test_a_precision_met_only_on_a_small_sample_is_not_trusted():
    """99.2 % of 2,000 poses at C = 3° is, within two standard errors, as consistent with 98.7 %: the margin
    waits for the candidate whose lower confidence bound reaches 99 %."""
    level, recall = [0.9, 0.95, 0.992, 0.999], [0.99, 0.95, 0.93, 0.85]
    assert survey_of(level, recall).safety_margin == np.radians(3.0)
    assert survey_of(level, recall, poses=2_000).safety_margin == np.radians(4.0)
    assert precision_lower_bound(np.array([0.992]), np.array([2_000]))[0] == pytest.approx(0.9869, abs=1e-4)


def test_an_exact_distance_has_unit_gradient_and_is_consistent():
    """C = the distance to the plane q2 = pi (signed): |dC/dq| = 1 everywhere, and self-consistent."""

    def plane(q):
        value = np.pi - q[:, 1]
        gradient = np.zeros_like(q)
        gradient[:, 1] = -1.0
        return value, gradient

    measures = gradient_measures(plane, ARM, np.random.default_rng(0), uniform=20_000, consistency=2_000)
    assert measures["near_in_band"] == 1.0 and measures["box_at_least_0.3"] == 1.0
    assert measures["consistent"] == 1.0 and measures["max"] == 1.0


def test_a_distance_too_steep_is_caught():
    def steep(q):
        value = 3.0 * (np.pi - q[:, 1])
        gradient = np.zeros_like(q)
        gradient[:, 1] = -3.0
        return value, gradient

    measures = gradient_measures(steep, ARM, np.random.default_rng(0), uniform=20_000, consistency=2_000)
    assert measures["near_in_band"] == 0.0 and measures["consistent"] < 0.9


def poses_judged(oracle, valid_from_deg: float, count: int = 400):
    """handed_back for the arm that hands back oracle-invalid box poses below ``valid_from_deg`` and oracle-valid
    ones from it on, recording the margins it was asked at."""
    rng = np.random.default_rng(5)
    q = ARM.sample_box(20 * count, rng)
    valid = oracle_valid(oracle, ARM, q)
    asked = []

    def handed_back(margin: float) -> dict[str, np.ndarray]:
        asked.append(round(float(np.degrees(margin)), 6))
        return {"ik": q[valid][:count] if asked[-1] >= valid_from_deg else q[~valid][:count]}

    return handed_back, asked


def test_the_poses_handed_back_are_judged_in_the_rules_order_up_to_the_first_that_passes(oracle):
    """Candidates 3° (meets every target) and 4° (precise only): at 3° projection or IK hand back invalid poses,
    so the rule goes on to 4°, and judges nothing beyond."""
    survey = survey_of([0.9, 0.95, 0.991, 0.995], [0.99, 0.95, 0.93, 0.85])
    handed_back, asked = poses_judged(oracle, valid_from_deg=4.0)
    judged = survey.judged(oracle, ARM, handed_back)
    assert asked == [3.0, 4.0]
    assert judged.safety_margin == np.radians(4.0) and judged.as_dict()["meets_interior_recall"] is False
    rows = judged.as_dict()["handed_back"]
    assert [row["margin_deg"] for row in rows] == [3.0, 4.0]
    assert rows[0]["ik"]["oracle_valid"] == 0.0 and rows[1]["ik"] == {
        "oracle_valid": 1.0, "poses": 400, "lower_bound": pytest.approx(400 / 404)}  # fmt: skip


def test_a_margin_whose_handed_back_poses_pass_is_kept_and_too_few_poses_never_pass(oracle):
    survey = survey_of([0.9, 0.95, 0.991, 0.995], [0.99, 0.95, 0.93, 0.85])
    handed_back, asked = poses_judged(oracle, valid_from_deg=0.0)
    assert survey.judged(oracle, ARM, handed_back).safety_margin == np.radians(3.0) and asked == [3.0]
    # 100 % of 300 poses is, within two standard errors, as consistent with 98.7 %: no candidate passes
    few, asked = poses_judged(oracle, valid_from_deg=0.0, count=300)
    judged = survey.judged(oracle, ARM, few)
    assert asked == [3.0, 4.0] and judged.safety_margin is None
    assert survey.as_dict()["handed_back"] is None  # not judged at all
