import shutil

import numpy as np
import pytest
from scipy.io import loadmat, savemat

from human_limits_ros.limbs import LIMBS
from human_limits_ros.oracle import NEUTRAL_BODY, PosePrior, PosePriorError, categories
from human_limits_ros.sampling import oracle_categories


def test_test_pose_is_valid_everywhere(oracle):
    flags = oracle.bone_validity(oracle.test_pose[None])
    assert flags.shape == (1, 11) and flags.all()


def test_left_leg_categories_match_the_paper(oracle):
    """docs/oracle.md: uniform left-leg samples split 3 / 9 / 35 / 53 % into D0..D3."""
    spec = LIMBS["left_leg"]
    labels = oracle_categories(oracle, spec, spec.sample_box(200_000, np.random.default_rng(0)))
    shares = np.bincount(labels, minlength=4) / len(labels) * 100
    np.testing.assert_allclose(shares, [3, 9, 35, 53], atol=1.5)


def test_the_two_sides_are_not_symmetric(oracle, rng):
    """A mirrored left arm agrees with the right-side oracle on only about 96 % of uniform samples."""
    left, right = LIMBS["left_arm"], LIMBS["right_arm"]
    q = right.sample_box(100_000, rng)
    right_valid = categories(oracle.limb_validity(right, q)) == 0
    mirrored_valid = categories(oracle.limb_validity(left, right.to_canonical(q))) == 0
    assert 0.94 < np.mean(right_valid == mirrored_valid) < 0.98


def test_batches_equal_single_poses(oracle, rng):
    spec = LIMBS["left_leg"]
    q = spec.sample_box(300, rng)
    batch = oracle.limb_validity(spec, q)
    single = np.concatenate([oracle.limb_validity(spec, q[i : i + 1]) for i in range(len(q))])
    np.testing.assert_array_equal(batch, single)
    assert 0 < batch.mean() < 1


def test_placing_a_limb_keeps_the_rest_of_the_body(oracle):
    spec = LIMBS["right_arm"]
    poses = oracle.place_limb(spec, np.zeros((2, 4)))
    others = [j for j in range(17) if j + 1 not in spec.oracle_joints]
    np.testing.assert_allclose(poses[:, others], np.broadcast_to(NEUTRAL_BODY[others], (2, len(others), 3)))
    np.testing.assert_allclose(poses[0, 5], [0.2, 0.0, 0.0])  # right shoulder, joint 6


def test_categories_follow_the_first_invalid_bone():
    flags = np.array([[1, 1, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [0, 0, 0]], dtype=bool)
    np.testing.assert_array_equal(categories(flags), [0, 1, 2, 3, 3])


def test_bad_pose_shape_is_refused(oracle):
    with pytest.raises(ValueError, match=r"\(N, 17, 3\)"):
        oracle.bone_validity(np.zeros((2, 3, 17)))


@pytest.fixture
def table_copy(oracle, tmp_path):
    for file in oracle.path.iterdir():
        shutil.copy(file, tmp_path / file.name)
        (tmp_path / file.name).chmod(0o644)
    return tmp_path


def test_missing_table_names_the_file(table_copy):
    (table_copy / "staticPose.mat").unlink()
    with pytest.raises(PosePriorError, match=r"staticPose\.mat not found.*HUMAN_LIMITS_POSEPRIOR"):
        PosePrior(table_copy)


def test_the_check_pose_is_read_only_when_asked_for(oracle, table_copy):
    (table_copy / "testPose.mat").unlink()
    without = PosePrior(table_copy)  # judging needs the other two tables alone
    spec = LIMBS["left_arm"]
    q = spec.sample_box(1_000, np.random.default_rng(0))
    np.testing.assert_array_equal(without.limb_validity(spec, q), oracle.limb_validity(spec, q))
    with pytest.raises(PosePriorError, match=r"testPose\.mat not found"):
        without.test_pose  # noqa: B018  (read on request)


def test_damaged_table_names_the_file(table_copy):
    (table_copy / "jointAngleModel_v2.mat").write_bytes(b"not a MATLAB file at all")
    with pytest.raises(PosePriorError, match=r"jointAngleModel_v2\.mat: not a readable MATLAB table"):
        PosePrior(table_copy)


def test_table_missing_a_field_names_it(table_copy):
    static = loadmat(table_copy / "staticPose.mat")
    savemat(table_copy / "staticPose.mat", {k: v for k, v in static.items() if k != "di" and not k.startswith("__")})
    with pytest.raises(PosePriorError, match=r"staticPose\.mat: malformed oracle table, missing di"):
        PosePrior(table_copy)


def test_table_with_a_wrong_shape_names_it(table_copy):
    model = loadmat(table_copy / "jointAngleModel_v2.mat")
    model["bounds"][0, 1] = np.zeros((3, 3))
    savemat(table_copy / "jointAngleModel_v2.mat", {k: v for k, v in model.items() if not k.startswith("__")})
    with pytest.raises(PosePriorError, match=r"jointAngleModel_v2\.mat: malformed oracle table \(bounds\{2\}"):
        PosePrior(table_copy)


@pytest.mark.parametrize("name", list(LIMBS))
def test_the_compiled_judge_gives_the_procedures_categories(oracle, name):
    """limb_categories (compiled, one pose at a time) against limb_validity (the procedure, batched)."""
    spec = LIMBS[name]
    q = spec.sample_box(200_000, np.random.default_rng(3))
    np.testing.assert_array_equal(oracle.limb_categories(spec, q), categories(oracle.limb_validity(spec, q)))
    assert oracle.limb_categories(spec, q[:0]).shape == (0,)
