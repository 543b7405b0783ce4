import numpy as np
import pytest

from human_limits_ros.ik import PAPER_MARGIN, end_point, solve_ik
from human_limits_ros.model import load_limb_model


@pytest.fixture(scope="module", params=["left_arm", "left_leg"])
def model(request):
    return load_limb_model(request.param)


def reachable_targets(model, count, rng):
    """End points of valid poses: targets a human limb can reach."""
    spec = model.spec
    q = spec.sample_box(50 * count, rng)
    q = q[model.value(q) > 0.1][:count]
    return end_point(model, q, None, jacobian=False)[0]


def test_enforced_answers_are_valid_and_reach(model, rng):
    """100 random reachable targets: every answer valid, most within 1 cm."""
    targets = reachable_targets(model, 100, rng)
    solution = solve_ik(model, targets)
    assert solution.valid.all()
    assert np.all(solution.value >= PAPER_MARGIN - 1e-9)
    assert np.mean(solution.reach_error < 0.01) > 0.9
    point, _ = end_point(model, solution.positions, None, jacobian=False)
    np.testing.assert_allclose(np.linalg.norm(point - targets, axis=1), solution.reach_error)


def test_without_enforcement_answers_are_often_invalid(model, rng):
    """The paper: box limits alone let IK reach by impossible poses."""
    targets = reachable_targets(model, 100, rng)
    free = solve_ik(model, targets, enforce_limits=False, restarts=1)  # the paper's setting: one start
    assert np.mean(free.reach_error < 0.01) > 0.5
    assert model.spec.in_box(free.positions).all()
    assert (~free.valid).sum() > 0


def test_unreachable_target_is_approached_by_a_valid_pose(model):
    """Behind the back and too far: with limits the limb stays valid and falls short."""
    far = np.array([[0.0, -0.2, 5.0]])
    solution = solve_ik(model, far)
    assert solution.valid[0] and solution.reach_error[0] > 4.0


def test_initial_positions_are_used(model):
    spec = model.spec
    start = np.array(spec.neutral)[None]
    target = end_point(model, start, None, jacobian=False)[0]
    solution = solve_ik(model, target, initial=start, restarts=1)
    assert solution.reach_error[0] < 1e-4


@pytest.mark.parametrize("targets", [np.zeros((2, 2)), np.array([[np.nan, 0.0, 0.0]])])
def test_bad_targets_are_refused(model, targets):
    with pytest.raises(ValueError, match="targets"):
        solve_ik(model, targets)
