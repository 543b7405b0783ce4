"""URDF-named limbs (human_limits_ros.urdf_joints) in-process: the judgement in the URDF's joints by the chain
rule, the held DOFs of a URDF that lacks them, projection and IK in the URDF's joints within their limits (judged
by the oracle), joint motion and torques both ways, the distance with a continuous joint, renaming per body and
the refusals. Real URDFs (test/data/isb_human.urdf, ROS4HRI's where
present) and shipped networks; over DDS in the node: test_node_urdf, test_bodies."""

from __future__ import annotations

import numpy as np
import pytest
from isb_human import ISB_LINKS, ISB_URDF, narrowed_limits

from human_limits_ros.joint_map import JointProjection, project_joints, solve_joints_ik
from human_limits_ros.limbs import LIMBS
from human_limits_ros.sampling import oracle_valid
from human_limits_ros.urdf_joints import UrdfJointMap, urdf_joint_map

# Projections of poses the network calls invalid, drawn within a URDF's joint limits: ISB's four limbs (inert
# wrist joints, a continuous shoulder joint, seven leg joints) and ROS4HRI's (a leg without ankle joints).
PROJECTED = [("isb", limb) for limb in LIMBS] + [("ros4hri", "left_leg"), ("ros4hri", "right_arm")]


@pytest.fixture(scope="module")
def isb_map() -> UrdfJointMap:
    return urdf_joint_map(ISB_URDF, ISB_LINKS, list(LIMBS))


@pytest.mark.parametrize("limb", ["left_arm", "right_leg"])
def test_the_judgement_in_urdf_joints_is_the_networks_at_the_mapped_pose_with_its_chain_rule_gradient(
    isb_map, models, limb, rng
):
    model = models(limb)
    values = isb_map.maps[limb].joint_box.sample_box(40, rng)
    judgement = isb_map.judge(model, values, with_gradient=True)
    q, _ = isb_map.to_limb(limb, values, jacobian=False)
    np.testing.assert_array_equal(judgement.value, model.value(q))
    np.testing.assert_array_equal(judgement.in_box, model.spec.in_box(q))
    # dC/dq_urdf = dC/dq . dq/dq_urdf, with dq/dq_urdf by central differences of the map itself (float64; the
    # network's own gradient is test_model's, against finite differences of its float64 weights)
    step, periodic = 1e-6, model.spec.periodic
    _, gradient_q = model.evaluate(q)
    for joint in range(values.shape[1]):
        offset = np.zeros(values.shape[1])
        offset[joint] = step
        ahead, behind = (isb_map.to_limb(limb, values + sign * offset, jacobian=False)[0] for sign in (1.0, -1.0))
        moved = np.where(periodic, (ahead - behind + np.pi) % (2.0 * np.pi) - np.pi, ahead - behind) / (2 * step)
        smooth = np.linalg.norm(moved, axis=1) < 1e2  # away from the map's degenerate poses
        assert smooth.mean() > 0.9
        np.testing.assert_allclose(judgement.gradient[smooth, joint], np.sum(gradient_q * moved, axis=1)[smooth],
                                   rtol=1e-4, atol=1e-6)  # fmt: skip


def test_a_leg_without_ankle_joints_is_judged_and_searched_with_its_ankle_at_neutral(ros4hri_urdf, models, rng):
    """ROS4HRI's leg has no ankle joints: q's ankle is the limb's neutral one, and the model that projection and
    IK search with (C and dC/dx in the URDF's joints, its end point and dp/dx) is the judgement's and the chain
    rule through the map, dp/dx checked against central differences of the map."""
    body_map = urdf_joint_map(ros4hri_urdf, None, list(LIMBS), "b1")
    model = models("left_leg")
    spec = model.spec
    assert body_map.held("left_leg") == ("left_ankle_x", "left_ankle_y")
    values = body_map.maps["left_leg"].joint_box.sample_box(200, rng)
    judged = body_map.judge(model, values, with_gradient=True)
    np.testing.assert_array_equal(judged.q[:, 4:], np.broadcast_to(spec.neutral[4:], (200, 2)))
    searched = body_map.search_model(model)
    assert searched.spec.dof_names == body_map.names("left_leg")  # no inert joint here
    value, gradient = searched.evaluate(values)
    inside = judged.in_box
    np.testing.assert_array_equal(value[inside], judged.value[inside])
    np.testing.assert_allclose(gradient[inside], judged.gradient[inside], rtol=1e-12, atol=1e-15)
    point, jac = searched.end_point(values)
    np.testing.assert_array_equal(point, model.end_point(judged.q, jacobian=False)[0])
    step = 1e-6
    for joint in range(values.shape[1]):
        offset = np.zeros(values.shape[1])
        offset[joint] = step
        ahead, behind = (searched.end_point(values + sign * offset, jacobian=False)[0] for sign in (1.0, -1.0))
        np.testing.assert_allclose(jac[..., joint], (ahead - behind) / (2 * step), atol=1e-6)
    assert body_map.search_model(models("left_leg")) is searched  # one per model: its anchors are drawn once


def projected(request, human: str, limb: str, model, rng) -> tuple[UrdfJointMap, np.ndarray, JointProjection]:
    """(the map, 200 poses within the URDF's limits that the network calls invalid, their projections)."""
    if human == "isb":
        body_map = request.getfixturevalue("isb_map")
    else:
        body_map = urdf_joint_map(request.getfixturevalue("ros4hri_urdf"), None, [limb], "b1")
    values = body_map.maps[limb].joint_box.sample_box(3000, rng)
    values = values[~body_map.judge(model, values).valid][:200]
    return body_map, values, project_joints(model, body_map, values, model.default_margin)


@pytest.mark.parametrize(("human", "limb"), PROJECTED)
def test_projection_in_urdf_joints_reaches_the_margin_within_their_limits(request, human, limb, models, rng):
    """Every answer at the safety margin as the map judges it, within the URDF's limits (a continuous joint
    anywhere), inert joints as given; the joints of a limb the URDF can set are not on a branch of q that it
    cannot reach (ROS4HRI's legs: 24-58 % of such projections reached the margin when they were made in q)."""
    model = models(limb)
    body_map, values, projection = projected(request, human, limb, model, rng)
    limb_map = body_map.maps[limb]
    assert len(values) == 200
    assert projection.success.all()
    assert np.all(projection.judgement.value >= model.default_margin)
    assert np.all((projection.values >= limb_map.lower - 1e-9) & (projection.values <= limb_map.upper + 1e-9))
    inert = [limb_map.joint_names.index(name) for name in limb_map.inert]
    np.testing.assert_array_equal(projection.values[:, inert], values[:, inert])
    np.testing.assert_allclose(projection.distance, body_map.distance(model, projection.values, values))


@pytest.mark.parametrize(("human", "limb"), PROJECTED)
def test_projections_in_urdf_joints_are_oracle_valid(request, human, limb, models, oracle, rng):
    """At the safety margin the answers are what the oracle calls valid at least 99 % of the time, as projections
    in q are (1,000 of each ROS4HRI limb: 99.5-100 %)."""
    model = models(limb)
    _, _, projection = projected(request, human, limb, model, rng)
    q = projection.judgement.q
    assert np.mean(model.spec.in_box(q) & oracle_valid(oracle, model.spec, q)) >= 0.99


@pytest.mark.parametrize(("human", "limb"), [("isb", "left_arm"), ("isb", "right_leg"), ("ros4hri", "left_leg")])
def test_ik_in_urdf_joints_reaches_what_a_safe_pose_of_them_reaches(request, human, limb, models, oracle, rng):
    """Targets at the end points of safe poses within the URDF's limits: each reached within a centimetre at the
    safety margin, within the limits, the answers valid by the oracle (a search in q, its answer mapped back within
    the limits, reached 79-97 % of 100 such targets per limb of ISB and ROS4HRI; in the joints, all of them)."""
    model = models(limb)
    if human == "isb":
        body_map = request.getfixturevalue("isb_map")
    else:
        body_map = urdf_joint_map(request.getfixturevalue("ros4hri_urdf"), None, [limb], "b1")
    limb_map, lengths = body_map.maps[limb], body_map.bone_lengths(limb)
    values = limb_map.joint_box.sample_box(3000, rng)
    judged = body_map.judge(model, values)
    q = judged.q[judged.safe & judged.in_box][:12]
    targets, _ = model.end_point(q, lengths, jacobian=False)
    answers = [solve_joints_ik(model, body_map, target, None, True, lengths, model.default_margin, 8)
               for target in targets]  # fmt: skip
    assert len(answers) == 12
    for answer in answers:
        assert answer.reach_error <= 0.01 and answer.judgement.value[0] >= model.default_margin
        assert np.all((answer.values >= limb_map.lower - 1e-9) & (answer.values <= limb_map.upper + 1e-9))
    solved = np.concatenate([answer.judgement.q for answer in answers])
    assert np.all(model.spec.in_box(solved) & oracle_valid(oracle, model.spec, solved))


def test_a_negative_margin_is_reached_within_the_box_too(isb_map, models):
    """Poses the ISB leg's joints map outside the training box (a straight knee: 65 of 200,000 within its limits)
    count as short of every margin accepted, -5° too: at -5° two of them stopped there, outside the box, when
    such poses counted as short of 0 only."""
    model = models("left_leg")
    values = isb_map.maps["left_leg"].joint_box.sample_box(200_000, np.random.default_rng(0))
    outside = values[~isb_map.judge(model, values).in_box]
    assert len(outside) > 50
    projection = project_joints(model, isb_map, outside, -np.radians(5.0))
    assert projection.success.all() and projection.judgement.in_box.all()


# The ISB left leg with its hip extended 26-29°, adducted 20-23° and the knee flexed 132-138°: no pose within these
# limits has C at the leg's safety margin (at most -15°).
NO_SAFE_LEG = {"hip_l_flexion": (-0.5, -0.45), "hip_l_adduction": (0.35, 0.4), "knee_l_flexion": (2.3, 2.4)}


def test_limits_that_reach_no_pose_at_the_margin_refuse_the_margin_not_the_box_only_ik(models):
    """IK with the learned limit says that the URDF's limits hold no pose at the margin; without it, its restarts
    start from poses across the URDF's box (they started from poses at the safety margin, and were refused)."""
    body_map = urdf_joint_map(narrowed_limits(ISB_URDF.read_text(), NO_SAFE_LEG), ISB_LINKS, ["left_leg"])
    model, lengths = models("left_leg"), body_map.bone_lengths("left_leg")
    target = np.array([0.0, -0.5, 0.3])
    with pytest.raises(ValueError, match=r"left_leg within the URDF's joint limits: margin 0\.1047 rad .* beyond"):
        solve_joints_ik(model, body_map, target, None, True, lengths, model.default_margin, 8)
    answer = solve_joints_ik(model, body_map, target, None, False, lengths, model.default_margin, 8)
    limb_map = body_map.maps["left_leg"]
    assert np.all((answer.values >= limb_map.lower) & (answer.values <= limb_map.upper))


def test_inert_joints_start_at_the_urdfs_zero_clipped_to_their_limits(models):
    """Without initial_positions, IK's inert joints (ISB's pronation and wrist, which move no segment) are the
    URDF's zero clipped to their limits, as from_limb's are: 0 would lie outside pronation's narrowed limits."""
    body_map = urdf_joint_map(narrowed_limits(ISB_URDF.read_text(), {"pronation_l": (0.2, 1.5)}), ISB_LINKS,
                              ["left_arm"])  # fmt: skip
    model = models("left_arm")
    limb_map = body_map.maps["left_arm"]
    assert "pronation_l" in limb_map.inert
    answer = solve_joints_ik(model, body_map, np.array([0.1, -0.4, -0.1]), None, True,
                             body_map.bone_lengths("left_arm"), model.default_margin, 8)  # fmt: skip
    assert answer.values[limb_map.joint_names.index("pronation_l")] == 0.2


def test_a_knee_beyond_the_urdfs_limit_is_projected_within_it(ros4hri_urdf, models):
    """ROS4HRI's knee bends to negative values: at +0.05 rad, beyond its limit of 0, the map puts the leg on
    another branch of q (the thigh turned half round) that the URDF cannot reach; the projection straightens it."""
    body_map, model = urdf_joint_map(ros4hri_urdf, None, ["left_leg"], "b1"), models("left_leg")
    projection = project_joints(model, body_map, np.array([[0.0, 0.0, 0.0, 0.05]]), model.default_margin)
    assert projection.success[0]
    assert projection.distance[0] < 0.1


def test_joint_motion_keeps_the_pose_its_velocity_and_the_torques_work(isb_map, models, rng):
    """Velocities: J v = q dot (J of full row rank on the ISB arm); efforts: the torque's power at every velocity
    of the joints (efforts . v = tau . J v); limb_torque turns such efforts back into the torque."""
    model = models("left_arm")
    spec = model.spec
    values = isb_map.maps["left_arm"].joint_box.sample_box(1, rng)[0]
    q, _ = isb_map.to_limb("left_arm", values, jacobian=False)
    q = q[0]
    velocity, torque = rng.normal(size=spec.n_dof), rng.normal(size=spec.n_dof)
    joints, joint_velocity, efforts = isb_map.joint_motion("left_arm", q, velocity, torque)
    mapped, jac = isb_map.to_limb("left_arm", joints)
    np.testing.assert_allclose(mapped[0], q, atol=1e-7)
    np.testing.assert_allclose(jac[0] @ joint_velocity, velocity, atol=1e-9)
    for other in rng.normal(size=(5, len(joints))):
        assert efforts @ other == pytest.approx(torque @ (jac[0] @ other), abs=1e-9)
    np.testing.assert_allclose(isb_map.limb_torque("left_arm", joints, efforts), torque, atol=1e-9)


def test_continuous_joints_are_on_the_circle_in_the_distance(isb_map, models):
    """The ISB right arm's shoulder plane is a continuous joint: pi - 0.1 and -pi + 0.1 are 0.2 apart; a bounded
    joint's difference is its plain one."""
    limb_map, model = isb_map.maps["right_arm"], models("right_arm")
    circular = np.isinf(limb_map.lower) & np.isinf(limb_map.upper)
    assert [name for name, c in zip(limb_map.joint_names, circular, strict=True) if c] == ["shoulder_r_plane"]
    turning, bounded = int(np.flatnonzero(circular)[0]), int(np.flatnonzero(~circular)[0])
    a, b = np.zeros(limb_map.n_joints), np.zeros(limb_map.n_joints)
    a[turning], b[turning] = np.pi - 0.1, -np.pi + 0.1
    assert isb_map.distance(model, a, b)[0] == pytest.approx(0.2)
    a[bounded], b[bounded] = 0.3, -0.2
    assert isb_map.distance(model, a, b)[0] == pytest.approx(np.hypot(0.2, 0.5))


def test_a_body_map_renames_every_joint_for_another_body(ros4hri_urdf, isb_map):
    body_map = urdf_joint_map(ros4hri_urdf, None, ["left_arm", "left_leg"], "b1")
    renamed = body_map.for_body("alice")
    for limb in ("left_arm", "left_leg"):
        assert renamed.names(limb) == tuple(name[: -len("b1")] + "alice" for name in body_map.names(limb))
        assert renamed.maps[limb] is body_map.maps[limb]  # the same geometry: bodies differ in size only
    with pytest.raises(ValueError, match="body id the URDF was expanded with is not given"):
        isb_map.for_body("alice")


def test_maps_that_would_read_a_joint_twice_or_lack_a_limb_are_refused(isb_map, tmp_path):
    with pytest.raises(ValueError, match=r"URDF joints read by two limbs: .*left_arm, right_arm"):
        UrdfJointMap.from_maps({"left_arm": isb_map.maps["left_arm"], "right_arm": isb_map.maps["left_arm"]})
    with pytest.raises(ValueError, match="no limbs to serve"):
        UrdfJointMap.from_maps({})
    only_arm = tmp_path / "links.yaml"
    only_arm.write_text("body_axes: {forward: x, left: -z, up: y}\n"
                        "limbs:\n  left_arm: {torso: thorax, upper: humerus_l, lower: ulna_l, end: hand_l}\n")
    with pytest.raises(ValueError, match="has no left_leg"):
        urdf_joint_map(ISB_URDF, only_arm, ["left_arm", "left_leg"])
    with pytest.raises(ValueError, match="names links by body id"):
        urdf_joint_map(ISB_URDF, None, ["left_arm"])
    # ROS4HRI's links file wants the id too, but a URDF that is not there is what to mend first
    with pytest.raises(ValueError, match=r"URDF file /nonexistent\.urdf not found"):
        urdf_joint_map("/nonexistent.urdf", None, ["left_arm"])
