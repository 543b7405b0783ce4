"""solve_ik with the learned limit at a margin in radians, its answers judged by the oracle on fresh seeds."""

import numpy as np
import pytest

from human_limits_ros import ik
from human_limits_ros.ik import TOLERANCE, random_targets, reach, solve_ik
from human_limits_ros.model import load_limb_model
from human_limits_ros.sampling import oracle_valid

# IK solutions at the safety margin are oracle-valid at least this often: the target's 99 % on the arms (the
# report: 99.6-100 % of 3,000 targets); the refined legs give 99.5-99.6 % on 3,000 targets at their 6°, but 300
# targets at that rate fall below 99 % one time in fifteen, so the legs are held to 97 % here.
ORACLE_VALID = {"arm": 0.99, "leg": 0.97}


@pytest.fixture(scope="module", params=["left_arm", "left_leg"])
def model(request):
    return load_limb_model(request.param)


def reachable_targets(model, count, rng, margin):
    """End points of poses beyond the margin: targets a human limb can reach."""
    spec = model.spec
    q = spec.sample_box(100 * count, rng)
    q = q[model.value(q) > margin + np.radians(2.0)][:count]
    return model.end_point(q, jacobian=False)[0]


def test_enforced_answers_keep_the_safety_margin_and_reach(model, rng):
    """Random reachable targets: every answer at or beyond the safety margin (the default), most within 1 cm; also
    by the network's one-pose path and in a batch of another size, whose float32 round-off differs."""
    targets = reachable_targets(model, 100, rng, model.safety_margin)
    solution = solve_ik(model, targets)
    assert np.all(solution.value >= model.safety_margin) and solution.valid.all()
    assert min(model.evaluate_one(q)[0] for q in solution.positions) >= model.safety_margin
    assert np.all(model.value(solution.positions[:7]) >= model.safety_margin)
    assert np.mean(solution.reach_error < 0.01) > 0.9
    point, _ = model.end_point(solution.positions, jacobian=False)
    np.testing.assert_allclose(np.linalg.norm(point - targets, axis=1), solution.reach_error)


def test_answers_pressed_against_the_margin_keep_it_by_every_evaluation(model):
    """Targets all over the reach ball, many beyond what the limit allows: the answers end pressed against the
    margin, where float32 round-off decides; none falls below it by its own value or the one-pose path's."""
    targets = random_targets(model.spec, 100, np.random.default_rng(0))
    solution = solve_ik(model, targets, restarts=4)
    assert np.all(solution.value >= model.safety_margin)
    assert min(model.evaluate_one(q)[0] for q in solution.positions) >= model.safety_margin


def test_a_margin_given_is_kept(model, rng):
    targets = reachable_targets(model, 30, rng, np.radians(8.0))
    solution = solve_ik(model, targets, margin=np.radians(6.0))
    assert np.all(solution.value >= np.radians(6.0))


def test_answers_at_the_safety_margin_are_valid_by_the_oracle(model, oracle):
    """Random targets in the limb's reach (fresh seed): the oracle calls the solutions valid."""
    rng = np.random.default_rng(20261216)
    spec = model.spec
    reach = sum(spec.segment_lengths[: spec.point_names.index(spec.end_effector)])
    directions = rng.normal(size=(300, 3))
    targets = 0.9 * reach * rng.uniform(0, 1, (300, 1)) ** (1 / 3) * directions / np.linalg.norm(directions, axis=1,
                                                                                                  keepdims=True)
    solution = solve_ik(model, targets)
    assert oracle_valid(oracle, spec, solution.positions).mean() >= ORACLE_VALID[spec.kind]


def test_without_enforcement_answers_are_often_invalid(model, rng):
    """The paper: box limits alone let IK reach by impossible poses."""
    targets = reachable_targets(model, 100, rng, 0.0)
    free = solve_ik(model, targets, enforce_limits=False, restarts=1)  # the paper's setting: one start
    assert np.mean(free.reach_error < 0.01) > 0.5  # measured 63-69 % from the neutral pose alone
    assert model.spec.in_box(free.positions).all()
    assert np.mean(~free.valid) > 0.3


def test_unreachable_target_is_approached_by_a_pose_at_the_margin(model):
    """Behind the back and too far: with limits the limb keeps the margin and falls short."""
    far = np.array([[0.0, -0.2, 5.0]])
    solution = solve_ik(model, far)
    assert solution.value[0] >= model.safety_margin - 1e-6 and solution.reach_error[0] > 4.0


@pytest.mark.parametrize("enforce_limits", [True, False])
def test_answers_hold_their_full_circle_dofs_in_zero_to_two_pi(model, enforce_limits):
    """Far targets turn the full-circle DOFs over and over (a leg's 10 m target by 23 rad, 1 km by thousands)."""
    targets = np.array([[10.0, 10.0, 0.0], [1e3, 1e3, 0.0], [0.0, -0.2, 5.0]])
    solution = solve_ik(model, targets, enforce_limits=enforce_limits)
    periodic = solution.positions[:, model.spec.periodic]
    assert np.all((periodic >= 0.0) & (periodic < 2.0 * np.pi))
    shortest = np.linalg.norm(targets, axis=1) - reach(model.spec)  # the limb stretched toward each target
    assert np.all(solution.reach_error >= shortest - 1e-9)
    if not enforce_limits:  # the box alone: the limb points at them, stretched
        np.testing.assert_allclose(solution.reach_error, shortest, atol=1e-3)


def test_initial_positions_are_used(model):
    spec = model.spec
    start = np.array(spec.neutral)[None]
    target = model.end_point(start, jacobian=False)[0]
    solution = solve_ik(model, target, initial=start, restarts=1, margin=min(0.0, model.value(start)[0]))
    assert solution.reach_error[0] < 1e-4


class PoseByPose:
    """The network evaluated one pose at a time (its compiled one-pose path): a pose's C and dC/dq then do not depend
    on the batch it is in, as the float32 matrix products' last bits do. Records the batch sizes asked of the
    network (``sizes``) and of the kinematics (``point_sizes``)."""

    def __init__(self, model):
        self.spec, self._model, self.sizes, self.point_sizes = model.spec, model, [], []

    def end_point(self, q, lengths=None, jacobian=True):
        self.point_sizes.append(len(q))
        return self._model.end_point(q, lengths, jacobian)

    def evaluate(self, q):
        self.sizes.append(len(q))
        pairs = [self._model.evaluate_one(row) for row in q]
        return np.array([c for c, _ in pairs]), np.array([g for _, g in pairs]).reshape(len(q), -1)

    def value(self, q):
        return np.array([self._model.evaluate_one(row)[0] for row in q])


def descent_problem(model, count=12):
    """(targets, starts) of _descend: starts beyond the margin; half the targets a millimetre from their start's end
    point (reached in a step or two), half anywhere in the reach ball (most take many steps or are never reached)."""
    rng = np.random.default_rng(7)
    q = model.spec.sample_box(2000 * count, rng)
    q = q[model.value(q) > model.safety_margin + np.radians(2.0)][: 2 * count]
    assert len(q) == 2 * count
    near = model.end_point(q[:count], jacobian=False)[0] + 1e-3 * rng.standard_normal((count, 3)) / np.sqrt(3)
    return np.concatenate([near, random_targets(model.spec, count, rng)]), q


def test_a_row_descends_alone_whatever_the_others_do(model):
    """With C's evaluation batch-invariant, every row's answer is bit for bit the same solved with all the others, with
    half of them or a few iterations fewer once it has converged: a converged row keeps the pose it converged to."""
    targets, starts = descent_problem(model)
    margin = model.safety_margin
    counted = PoseByPose(model)
    q, error = ik._descend(counted, targets, starts, True, margin, None, 200)
    # The kinematics are asked for every row, then for the candidate steps of the rows still descending; the
    # network for every row, then for those candidates that reach closer only: one call each an iteration.
    descending, sizes = np.array(counted.point_sizes), np.array(counted.sizes)
    assert descending[0] == sizes[0] == len(starts) and len(descending) == len(sizes)
    assert np.all(np.diff(descending) <= 0) and descending[-1] <= len(starts) // 2 + 1
    assert np.all(sizes <= descending) and sizes[1:].sum() < descending[1:].sum()
    for part in (np.arange(0, len(starts), 2), np.arange(1, len(starts), 2)):
        q_part, error_part = ik._descend(PoseByPose(model), targets[part], starts[part], True, margin, None, 200)
        assert np.array_equal(q_part, q[part]) and np.array_equal(error_part, error[part])
    early_q, early_error = ik._descend(PoseByPose(model), targets, starts, True, margin, None, 3)
    converged = early_error <= TOLERANCE
    assert converged.sum() >= len(starts) // 4
    assert np.array_equal(q[converged], early_q[converged]) and np.array_equal(error[converged], early_error[converged])


@pytest.mark.parametrize("targets", [np.zeros((2, 2)), np.array([[np.nan, 0.0, 0.0]])])
def test_bad_targets_are_refused(model, targets):
    with pytest.raises(ValueError, match="targets"):
        solve_ik(model, targets)


@pytest.mark.parametrize(("settings", "message"), [({"restarts": 0}, "restarts must be a whole number >= 1, got 0"),
                                                  ({"restarts": 2.5}, "restarts must be a whole number >= 1"),
                                                  ({"iterations": -1}, "iterations must be a whole number >= 0")])
def test_bad_restarts_and_iterations_are_refused_not_clamped(model, settings, message):
    with pytest.raises(ValueError, match=message):
        solve_ik(model, np.zeros((1, 3)), **settings)


def test_no_targets_give_no_answers(model):
    solution = solve_ik(model, np.zeros((0, 3)))
    assert solution.positions.shape == (0, model.spec.n_dof) and solution.reach_error.shape == (0,)
    assert solution.value.shape == solution.valid.shape == (0,)


@pytest.mark.parametrize("margin", [np.nan, 1.0])
def test_bad_margins_are_refused(model, margin):
    with pytest.raises(ValueError, match="margin"):
        solve_ik(model, np.zeros((1, 3)), margin=margin)


def test_a_margin_beyond_what_the_network_reaches_is_refused():
    model = load_limb_model("left_leg")
    with pytest.raises(ValueError, match=r"left_leg: margin 0\.5000 rad .* is beyond what the network reaches"):
        solve_ik(model, np.array([[0.0, -0.5, 0.1]]), margin=0.5)


def test_without_the_limit_the_margin_is_not_used():
    """The same answers whatever the (unused) margin, one the network reaches or not."""
    model = load_limb_model("left_leg")
    target = np.array([[0.0, -0.5, 0.1]])
    at_default, beyond_reach = (solve_ik(model, target, enforce_limits=False, margin=margin) for margin in (None, 0.5))
    np.testing.assert_array_equal(beyond_reach.positions, at_default.positions)
    assert beyond_reach.reach_error[0] < TOLERANCE
