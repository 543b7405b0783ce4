import numpy as np
import pytest

from human_limits_ros.features import (
    BIN_CHANNELS,
    FEATURE_SETS,
    PLANES,
    FeatureMap,
    fourier_projection,
)
from human_limits_ros.limbs import LIMBS
from human_limits_ros.oracle import _spherical_bins

# Every limb with every feature set it has the bones for (planes2 reads a third bone: legs only).
LIMB_FEATURE_SETS = [(name, feature_set) for name in LIMBS for feature_set in FEATURE_SETS
                     if "planes2" not in feature_set or len(LIMBS[name].segment_directions) >= 3]  # fmt: skip


@pytest.mark.parametrize(("name", "feature_set"), LIMB_FEATURE_SETS)
def test_pullback_matches_finite_differences(name, feature_set, rng, feature_map):
    """The pullback of a random dC/dF equals the finite-difference gradient of dC/dF . F(q)."""
    features = feature_map(name, feature_set, rng)
    spec = features.spec
    q = spec.sample_box(100, rng)
    values, pullback = features(q, pullback=True)
    assert values.shape == (100, features.size)
    weights = rng.normal(size=values.shape)
    analytic = pullback(weights)
    step = 1e-6
    for dof in range(spec.n_dof):
        delta = np.zeros(spec.n_dof)
        delta[dof] = step
        numeric = np.sum(weights * (features(q + delta)[0] - features(q - delta)[0]), axis=1) / (2 * step)
        np.testing.assert_allclose(analytic[:, dof], numeric, atol=1e-7)


def test_paper_angle_encoding_of_the_arm(rng):
    spec = LIMBS["left_arm"]
    q = spec.sample_box(50, rng)
    expected = np.stack(
        [
            np.cos(q[:, 0]),
            np.sin(q[:, 0]),
            np.cos(q[:, 1]),
            np.sin(q[:, 1]),
            np.cos(q[:, 2] + 2 * np.pi / 3),
            np.cos(q[:, 3]),
        ],
        axis=1,
    )
    np.testing.assert_allclose(FeatureMap(spec, "angles")(q)[0], expected, atol=1e-12)


@pytest.mark.parametrize("kind", ["arm", "leg"])
def test_right_limb_features_are_its_mirror_images(kind, rng):
    left, right = LIMBS[f"left_{kind}"], LIMBS[f"right_{kind}"]
    projection = fourier_projection(left, 8, 3.0, rng)
    q = right.sample_box(50, rng)
    np.testing.assert_allclose(
        FeatureMap(right, "angles+directions+fourier", projection)(q)[0],
        FeatureMap(left, "angles+directions+fourier", projection)(right.to_canonical(q))[0],
    )


def test_bounded_angle_features_are_one_to_one_on_the_box():
    spec = LIMBS["left_leg"]
    features = FeatureMap(spec, "angles")
    bounded = np.flatnonzero(~spec.periodic)
    for column, dof in enumerate(bounded, start=2 * int(spec.periodic.sum())):
        q = np.tile(spec.lower, (1000, 1))
        q[:, dof] = np.linspace(spec.lower[dof], spec.upper[dof], 1000)
        assert np.all(np.diff(features(q)[0][:, column]) < 0)


def test_fourier_features_need_their_projection():
    with pytest.raises(ValueError, match="needs a fourier projection"):
        FeatureMap(LIMBS["left_arm"], "angles+directions+fourier")


def test_unknown_feature_set_is_refused():
    with pytest.raises(ValueError, match="unknown feature set"):
        FeatureMap(LIMBS["left_arm"], "quaternions")


@pytest.mark.parametrize("name", list(LIMBS))
def test_frames_are_the_second_bone_in_the_oracles_local_frame(name, oracle, rng):
    """Softened only a little, the features are the oracle's local direction of the second bone, away from
    where its frame turns over; on a right limb, mirrored (the frame's second axis flips)."""
    spec = LIMBS[name]
    q = spec.sample_box(4000, rng)
    first, second = spec.oracle_bones[:2]
    frames, local = oracle.local_bones(oracle.place_limb(spec, q), spec.oracle_bones)
    sharp = np.linalg.norm(np.cross(frames[first] @ oracle.fixed_vector, frames[second][:, :, 0]), axis=1) > 0.1
    expected = local[second] / np.linalg.norm(local[second], axis=1, keepdims=True)
    if spec.side == "right":
        expected[:, 1] *= -1.0
    reference = oracle.frame_reference(spec)
    features = FeatureMap(spec, "angles+directions+frames", reference=reference, softening=1e-3)(q)[0]
    assert sharp.mean() > 0.8
    np.testing.assert_allclose(features[sharp, -3:], expected[sharp], atol=1e-4)


def test_frames_need_their_reference():
    with pytest.raises(ValueError, match="needs a frame reference"):
        FeatureMap(LIMBS["left_leg"], "angles+directions+frames")


def test_a_frame_reference_of_a_wrong_shape_is_refused():
    with pytest.raises(ValueError, match=r"the frame reference must have shape \(3,\)"):
        FeatureMap(LIMBS["left_leg"], "angles+directions+frames", reference=np.zeros((2, 3)))


@pytest.mark.parametrize("name", list(LIMBS))
def test_bins_read_the_oracles_bin_of_the_first_bone(name, oracle, rng):
    """Quadratic B-splines reproduce linear functions, so a table holding each knot's column and row index
    reads back the bone's position on the oracle's grid: rounded, the oracle's own bin (docs/oracle.md, step 3)."""
    spec = LIMBS[name]
    q = spec.sample_box(4000, rng)
    rows = round(180.0 / oracle.bin_deg)
    table = np.stack(np.meshgrid(np.arange(2 * rows), np.arange(rows)), axis=-1).astype(float)
    values = FeatureMap(spec, "angles+directions+fourier+bins", np.zeros((3 * len(spec.segment_directions), 1)),
                        bin_frame=oracle.bin_frame(spec), bin_table=table)(q)[0][:, -2:]  # fmt: skip
    _, local = oracle.local_bones(oracle.place_limb(spec, q), spec.oracle_bones)
    bone = local[spec.oracle_bones[0]] / np.linalg.norm(local[spec.oracle_bones[0]], axis=1, keepdims=True)
    weight = bone[:, 0] ** 2 + bone[:, 1] ** 2  # cos^2 of the elevation
    position = values / weight[:, None]
    expected = np.stack(_spherical_bins(bone, oracle.bin_deg), axis=1)
    # Away from the azimuth's wrap and the clamped top and bottom rows, where the linear table is not linear.
    inner = (expected[:, 0] > 1) & (expected[:, 0] < 2 * rows - 2) & (expected[:, 1] > 1) & (expected[:, 1] < rows - 2)
    assert inner.mean() > 0.8
    np.testing.assert_array_equal(np.floor(position[inner] + 0.5), expected[inner])


def test_bins_need_their_table():
    with pytest.raises(ValueError, match="needs a bin frame"):
        FeatureMap(LIMBS["left_arm"], "angles+directions+fourier+bins", np.zeros((6, 4)))


def test_a_bin_table_of_a_wrong_shape_is_refused():
    with pytest.raises(ValueError, match=r"a bin table must have shape \(rows, 2 \* rows, channels\)"):
        FeatureMap(LIMBS["left_arm"], "angles+directions+fourier+bins", np.zeros((6, 4)), bin_frame=np.eye(3),
                   bin_table=np.zeros((60, 60, 8)))  # fmt: skip


@pytest.mark.parametrize("name", ["left_leg", "right_leg"])
def test_bins2_read_the_oracles_bin_of_the_second_bone(name, oracle, rng):
    """As for bins: a linear table reads back, rounded, the second bone's oracle bin (the shank's, which picks
    the foot's plane and box), where the frame built from the first bone is defined."""
    spec = LIMBS[name]
    q = spec.sample_box(4000, rng)
    rows = round(180.0 / oracle.bin_deg)
    table = np.stack(np.meshgrid(np.arange(2 * rows), np.arange(rows)), axis=-1).astype(float)
    values = FeatureMap(spec, "angles+directions+frames+fourier+bins+bins2",
                        np.zeros((3 * len(spec.segment_directions), 1)), oracle.frame_reference(spec),
                        bin_frame=oracle.bin_frame(spec), bin_table=table, bin_table2=table)(q)[0][:, -2:]  # fmt: skip
    _, local = oracle.local_bones(oracle.place_limb(spec, q), spec.oracle_bones)
    second = spec.oracle_bones[1]
    bone = local[second] / np.linalg.norm(local[second], axis=1, keepdims=True)
    if spec.side == "right":  # the features' frame is the mirror image's: its second axis the other way
        bone[:, 1] = -bone[:, 1]  # (the bins' azimuth edges are symmetric, so the table still sees the oracle's)
    first = -FeatureMap(spec, "directions")(q)[0][:, :3]
    s2 = np.sum(np.cross(oracle.frame_reference(spec), first) ** 2, axis=1)
    weight = (bone[:, 0] ** 2 + bone[:, 1] ** 2) * s2
    position = values / weight[:, None]
    expected = np.stack(_spherical_bins(bone, oracle.bin_deg), axis=1)
    inner = (expected[:, 0] > 1) & (expected[:, 0] < 2 * rows - 2) & (expected[:, 1] > 1) & (expected[:, 1] < rows - 2)
    inner &= s2 > 0.01  # the frame defined, away from the first bone along the reference
    assert inner.mean() > 0.5
    np.testing.assert_array_equal(np.floor(position[inner] + 0.5), expected[inner])


@pytest.mark.parametrize("name", list(LIMBS))
def test_planes_read_the_oracles_local_bones(name, oracle, rng):
    """planes (and a leg's planes2) are linear in the local direction of the bone the oracle tests by its
    parent bin's plane and box: with a table holding the unit axes as planes, they point along the second
    (third) bone's oracle-local vector, up to the weight; a right limb's frame is its mirror image's."""
    spec = LIMBS[name]
    leg = spec.kind == "leg"
    feature_set = "angles+directions+frames+fourier+bins+bins2+planes+planes2" if leg else \
        "angles+directions+fourier+bins+planes"  # fmt: skip
    axes = np.zeros(4 * PLANES)
    axes[[0, 5, 10]] = 1.0  # planes 0, 1, 2: d_x, d_y, d_z
    table = np.broadcast_to(np.concatenate([np.zeros(BIN_CHANNELS), axes]), (60, 120, BIN_CHANNELS + 4 * PLANES))
    q = spec.sample_box(2000, rng)
    features = FeatureMap(spec, feature_set, np.zeros((3 * len(spec.segment_directions), 1)),
                          oracle.frame_reference(spec), bin_frame=oracle.bin_frame(spec), bin_table=table,
                          bin_table2=table if leg else None)  # fmt: skip
    values = features(q)[0][:, -2 * PLANES :] if leg else features(q)[0][:, -PLANES:]
    _, local = oracle.local_bones(oracle.place_limb(spec, q), spec.oracle_bones)
    for index, bone in enumerate(spec.oracle_bones[1:]):
        found = values[:, index * PLANES : index * PLANES + 3]
        norm = np.linalg.norm(found, axis=1, keepdims=True)
        defined = norm[:, 0] > 1e-6
        assert defined.mean() > 0.9
        expected = local[bone] / np.linalg.norm(local[bone], axis=1, keepdims=True)
        if spec.side == "right":
            expected[:, 1] = -expected[:, 1]
        np.testing.assert_allclose(found[defined] / norm[defined], expected[defined], atol=1e-9)
        np.testing.assert_array_equal(values[:, index * PLANES + 3 : (index + 1) * PLANES], 0.0)
