"""The DART skeleton of a limb: its DOFs, limits and de Leva's segments from the limb table, and its mass matrix
beside the implicit joint terms. Real DART; the motion it gives is test_sim's."""

from __future__ import annotations

import numpy as np
import pytest

from human_limits_ros.limbs import LIMBS, get_limb
from human_limits_ros.sim import DEFAULT_DAMPING
from human_limits_ros.skeleton import BODY_MASS, HAND, SEGMENTS, build_skeleton


@pytest.mark.parametrize("limb", list(LIMBS))
def test_the_skeleton_has_the_limb_tables_dofs_and_box_and_de_levas_masses(limb):
    spec = get_limb(limb)
    lengths, damping = np.asarray(spec.segment_lengths, float), 0.1 * np.arange(1, spec.n_dof + 1)
    built = build_skeleton(spec, lengths, damping, BODY_MASS)
    skeleton = built.skeleton
    assert skeleton.getNumDofs() == spec.n_dof
    assert [skeleton.getDof(dof).getName() for dof in range(spec.n_dof)] == list(spec.dof_names)
    np.testing.assert_array_equal([skeleton.getDof(dof).getDampingCoefficient() for dof in range(spec.n_dof)], damping)
    # DART holds the box of the bounded DOFs (in its signs) and leaves the full circles unbounded
    low, high = np.sort([built.dart_signs * spec.lower, built.dart_signs * spec.upper], axis=0)
    np.testing.assert_allclose(skeleton.getPositionLowerLimits(), np.where(spec.periodic, -np.inf, low), atol=1e-15)
    np.testing.assert_allclose(skeleton.getPositionUpperLimits(), np.where(spec.periodic, np.inf, high), atol=1e-15)
    bounded_points = sorted({axis.point for axis, periodic in zip(spec.joint_axes, spec.periodic, strict=True)
                             if not periodic})  # fmt: skip
    assert [joint.getName() for joint in built.limited_joints] == [spec.point_names[p] for p in bounded_points]
    # one body per segment of the table, root to tip: de Leva's share of the body mass, its CoM along the segment
    segments = SEGMENTS[spec.kind]
    assert len(built.bodies) == len(segments) == len(spec.segment_lengths)
    for body, segment, length, direction in zip(built.bodies, segments, lengths, spec.segment_directions, strict=True):
        assert body.getMass() == pytest.approx(segment.mass_fraction * BODY_MASS, rel=1e-12)
        com = segment.com_fraction * length * np.asarray(direction)
        np.testing.assert_allclose(body.getLocalCOM(), com, atol=1e-15)
    hand = skeleton.getBodyNode(f"{limb}_hand")
    if spec.kind == "arm":  # the hand rides on the forearm, beyond the wrist
        assert hand.getMass() == pytest.approx(HAND.mass_fraction * BODY_MASS, rel=1e-12)
    else:
        assert hand is None
    np.testing.assert_allclose(built.tip_offset, lengths[-1] * np.asarray(spec.segment_directions[-1]), atol=1e-15)


@pytest.mark.parametrize("limb", list(LIMBS))
def test_the_mass_matrix_plus_the_implicit_joint_terms_is_dart_s_augmented_mass_matrix(limb, rng):
    """The LCP's W inverts M + dt D + dt^2 K from getMassMatrix and the joints' damping and springs
    (lcp.solve_rows), which costs less than getAugMassMatrix: the same matrix at the simulator's dt and at a
    split step's shorter one, with springs (``hold``) and without."""
    spec = get_limb(limb)
    damping = np.array(DEFAULT_DAMPING[spec.kind], float)
    skeleton, _, _, _, signs = build_skeleton(spec, np.asarray(spec.segment_lengths, float), damping, BODY_MASS)
    for trial, (q, dt) in enumerate(zip(spec.sample_box(20, rng), np.geomspace(1e-3 / 32, 1e-2, 20), strict=True)):
        stiffness = np.where(rng.random(spec.n_dof) < 0.5, 0.0, 10.0 ** rng.uniform(0, 5, spec.n_dof)) * (trial % 2)
        for dof in range(spec.n_dof):
            skeleton.getDof(dof).setSpringStiffness(stiffness[dof])
        skeleton.setTimeStep(dt)
        skeleton.setPositions(signs * q)
        skeleton.computeForwardDynamics()
        augmented = skeleton.getMassMatrix() + np.diag(dt * damping + dt * dt * stiffness)
        np.testing.assert_allclose(augmented, skeleton.getAugMassMatrix(), rtol=1e-14, atol=1e-15)
