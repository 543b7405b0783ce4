import numpy as np
import pytest

from human_limits_ros.model import load_limb_model
from human_limits_ros.projection import project_to_valid


@pytest.fixture(scope="module", params=["left_arm", "right_leg"])
def model(request):
    return load_limb_model(request.param)


def test_invalid_poses_move_to_valid_ones(model, rng):
    spec = model.spec
    q = spec.sample_box(200, rng)
    invalid = q[model.value(q) < 0][:60]
    result = project_to_valid(model, invalid, margin=0.05)
    assert result.success.mean() > 0.9
    ok = result.success
    assert np.all(model.value(result.positions[ok]) >= 0.05)
    assert spec.in_box(result.positions[ok]).all()
    np.testing.assert_allclose(result.distance, np.linalg.norm(result.positions - invalid, axis=1))


def test_valid_poses_come_back_unchanged(model, rng):
    spec = model.spec
    q = spec.sample_box(500, rng)
    valid = q[model.value(q) >= 0.1][:50]
    result = project_to_valid(model, valid, margin=0.1)
    np.testing.assert_array_equal(result.positions, valid)
    assert result.success.all() and np.all(result.distance == 0)


def test_projection_is_local(model, rng):
    """A pose just outside the boundary lands near it, not at some far valid pose."""
    spec = model.spec
    q = spec.sample_box(4000, rng)
    value = model.value(q)
    near = q[(value < 0) & (value > -0.1)][:40]
    result = project_to_valid(model, near)
    assert np.median(result.distance[result.success]) < 0.3


def test_outside_the_box_is_brought_inside(model):
    spec = model.spec
    q = np.array(spec.neutral)[None].copy()
    bounded = int(np.flatnonzero(~spec.periodic)[-1])
    q[0, bounded] = spec.upper[bounded] + 0.3
    result = project_to_valid(model, q)
    assert result.success[0] and spec.in_box(result.positions)[0]


def test_margin_out_of_range_is_refused(model):
    with pytest.raises(ValueError, match="margin"):
        project_to_valid(model, model.spec.neutral[None], margin=0.7)
