"""project_to_valid on the shipped distance networks, its answers judged by the oracle on fresh seeds."""

import numpy as np
import pytest

from human_limits_ros.margins import perturbed_valid_poses
from human_limits_ros.model import load_limb_model
from human_limits_ros.projection import (
    ROUND_OFF,
    _first_at_margin,
    joint_distance,
    nearest_anchors,
    project_to_valid,
    valid_anchors,
)
from human_limits_ros.sampling import oracle_valid

ORACLE_VALID = 0.99  # the target: projections at the safety margin are oracle-valid at least this often


@pytest.fixture(scope="module", params=["left_arm", "right_leg"])
def model(request):
    return load_limb_model(request.param)


def test_invalid_poses_move_to_the_margin(model, rng):
    spec = model.spec
    q = spec.sample_box(2000, rng)
    invalid = q[model.value(q) < 0][:300]
    margin = model.safety_margin
    result = project_to_valid(model, invalid, margin)
    assert result.success.mean() >= 0.995
    ok = result.success
    assert np.all(model.value(result.positions[ok]) >= margin) and spec.in_box(result.positions).all()
    np.testing.assert_allclose(result.distance, joint_distance(model, result.positions, invalid))
    assert result.evaluations <= 10  # the target: at most 10 batched evaluations of the N poses


def test_a_distance_is_the_way_there(model, rng):
    """C is a distance: a pose at C = -d moves about d + margin (the way along dC/dq), never much further."""
    spec = model.spec
    q = spec.sample_box(4000, rng)
    value = model.value(q)
    near = (value < 0) & (value > -np.radians(5.0))
    result = project_to_valid(model, q[near][:200], 0.0)
    moved, expected = result.distance[result.success], -value[near][:200][result.success]
    # measured on the left arm: median 1.37, 90th percentile 2.5 (|dC/dq| falls below 1 close to the boundary)
    assert np.median(moved / expected) < 1.5 and np.percentile(moved / expected, 90) < 3.0


def test_moved_answers_are_judged_at_the_margin_one_pose_at_a_time(model, rng):
    """C of a pose differs by up to ~2.4e-7 between batches: a moved answer keeps ROUND_OFF beyond the margin,
    so that CheckPose, evaluating it alone, calls it safe too. Without it, of 100,000 projections of uniform
    invalid poses the closest answer lay 8e-8 beyond the margin (left arm, 2026-12-25)."""
    spec = model.spec
    q = spec.sample_box(150_000, rng)
    invalid = q[model.value(q) < 0][:60_000]
    margin = model.safety_margin
    result = project_to_valid(model, invalid, margin)
    assert result.success.all()
    assert np.all(result.value >= margin + ROUND_OFF - 3e-7)  # the batch's own evaluation, within its spread
    closest = np.argsort(result.value)[:100]
    alone = np.array([model.value(result.positions[i : i + 1])[0] for i in closest])
    assert np.all(alone >= margin + 0.5 * ROUND_OFF)


def test_a_pose_at_the_margin_by_a_hair_comes_back_unchanged_and_successful(model, rng):
    """Poses bisected onto C = margin to within 1e-9 rad, one at a time, as ProjectPose gets them: unchanged, and
    judged at the margin by the same C (ProjectPose answered "no pose at the margin found" for half of them when
    one pose's C depended on asking for the gradient)."""
    spec, margin = model.spec, model.safety_margin
    q = spec.sample_box(40_000, rng)
    value = model.value(q)
    inside, outside = q[value > margin + 0.02][:20], q[value < margin - 0.02][:20]
    for a, b in zip(inside, outside, strict=True):
        low, high = 0.0, 1.0
        for _ in range(40):
            middle = 0.5 * (low + high)
            low, high = (middle, high) if model.value((a + middle * (b - a))[None])[0] >= margin else (low, middle)
        pose = (a + low * (b - a))[None]
        result = project_to_valid(model, pose, margin)
        np.testing.assert_array_equal(result.positions, pose)
        assert result.success[0] and model.value(pose)[0] >= margin


def test_poses_at_the_margin_come_back_unchanged(model, rng):
    spec = model.spec
    q = spec.sample_box(2000, rng)
    margin = model.safety_margin
    at_margin = q[model.value(q) >= margin][:100]
    result = project_to_valid(model, at_margin, margin)
    np.testing.assert_array_equal(result.positions, at_margin)
    assert result.success.all() and np.all(result.distance == 0)


def test_poses_at_the_margin_within_the_box_tolerance_of_a_face_come_back_unchanged(model, rng):
    """in_box counts a pose within BOX_TOLERANCE of a face as inside (a simulator resting on it sits there)."""
    spec = model.spec
    q = spec.sample_box(40_000, rng)  # a leg has 0.4 % of them at the margin with a DOF on a face
    dof = rng.choice(np.flatnonzero(~spec.periodic), size=len(q))
    rows = np.arange(len(q))
    q[rows, dof] = np.where(rng.random(len(q)) < 0.5, spec.lower[dof] - 5e-7, spec.upper[dof] + 5e-7)
    q = q[model.value(q) >= model.safety_margin][:20]
    assert len(q) == 20 and spec.in_box(q).all()
    result = project_to_valid(model, q)
    np.testing.assert_array_equal(result.positions, q)
    assert result.success.all() and np.all(result.distance == 0)


def test_projections_at_the_safety_margin_are_valid_by_the_oracle(model, oracle):
    """Fresh seeds: uniform invalid poses and perturbed valid ones, projected, then judged by the oracle."""
    rng = np.random.default_rng(20261216)
    spec = model.spec
    q = spec.sample_box(20_000, rng)
    uniform_invalid = q[~oracle_valid(oracle, spec, q)][:3000]
    perturbed = perturbed_valid_poses(oracle, spec, 3000, rng)
    for poses in (uniform_invalid, perturbed):
        result = project_to_valid(model, poses, model.safety_margin)
        assert result.success.all()
        assert oracle_valid(oracle, spec, result.positions).mean() >= ORACLE_VALID


def test_outside_the_box_is_brought_inside(model):
    spec = model.spec
    q = np.array(spec.neutral)[None].copy()
    bounded = int(np.flatnonzero(~spec.periodic)[-1])
    q[0, bounded] = spec.upper[bounded] + 0.3
    result = project_to_valid(model, q)
    assert result.success[0] and spec.in_box(result.positions)[0]
    assert result.value[0] >= model.safety_margin  # by default the limb's safety margin, as solve_ik's


@pytest.mark.parametrize("margin", [np.nan, np.inf, -0.2, 0.7, "0.1"])
def test_margins_that_mean_nothing_are_refused(model, margin):
    with pytest.raises(ValueError, match="margin must be a"):
        project_to_valid(model, model.spec.neutral[None], margin=margin)


def test_a_margin_beyond_what_the_network_reaches_is_refused():
    """A leg's C reaches about 0.47 rad over its box, below the largest margin that means something (30°):
    such a margin is refused whether or not a pose would need an anchor (the fuzzer found an IndexError)."""
    model = load_limb_model("right_leg")
    for poses in (model.spec.neutral[None], model.spec.sample_box(50, np.random.default_rng(3))):
        with pytest.raises(ValueError, match=r"right_leg: margin 0\.5236 rad \(30\.0°\) is beyond what the network"):
            project_to_valid(model, poses, margin=np.radians(30.0))


def test_nearest_anchors_are_the_nearest_by_joint_distance(model, rng):
    """The k-d tree on the torus finds what a search of every anchor by joint_distance finds."""
    anchors = model.spec.sample_box(500, rng)
    q = model.spec.sample_box(300, rng)
    brute = anchors[np.argmin(joint_distance(model, q[:, None], anchors[None]), axis=1)]
    found = nearest_anchors(model, q, anchors)
    np.testing.assert_allclose(joint_distance(model, q, found), joint_distance(model, q, brute), atol=1e-12)


def test_the_way_to_an_anchor_goes_the_short_way_round_a_full_circle_dof(model):
    """A start 0.3 rad past an anchor across 2 pi on the first (full-circle) DOF: the point found on the way lies
    on that 0.3 rad arc, not on the 2 pi - 0.3 rad one the other way round."""
    assert model.spec.periodic[0]
    anchors = valid_anchors(model, 0.0)
    anchor = anchors[np.argmax(anchors[:, 0])]  # the closest to 2 pi
    start = anchor.copy()
    start[0] = anchor[0] + 0.3 - 2.0 * np.pi  # a little above 0: 0.3 rad away round the circle
    (found,), _ = _first_at_margin(model, start[None], anchor[None], 0.0)
    assert joint_distance(model, found[None], start[None])[0] <= 0.3 + 1e-9
    assert joint_distance(model, found[None], anchor[None])[0] <= 0.3 + 1e-9
