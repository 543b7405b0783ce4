"""URDF limb maps (human_limits_ros.urdf) on two real URDF humans: ROS4HRI's and test/data/isb_human.urdf.

The URDFs' own geometry is read here independently of the map, with pinocchio on the whole model: the link
origins in the torso link's frame, turned into the body frame by axes written out below.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from isb_human import ISB_LINKS, ISB_URDF

from human_limits_ros.directions import segment_directions
from human_limits_ros.kinematics import forward_kinematics
from human_limits_ros.limbs import LIMBS, TWO_PI
from human_limits_ros.urdf import LinksConfig, UrdfLimb, body_rotation, load_links

REPOSITORY = Path(__file__).resolve().parents[1]
ROS4HRI_LINKS = REPOSITORY / "config" / "ros4hri_links.yaml"
# Torso-frame coordinates (x, y, z) -> body frame (agent faces -z, +x to its right, +y up), written out.
TO_BODY = {
    "ros4hri": lambda v: np.stack([-v[..., 1], v[..., 2], -v[..., 0]], axis=-1),  # REP-103: x fwd, y left, z up
    "isb": lambda v: np.stack([v[..., 2], v[..., 1], -v[..., 0]], axis=-1),  # ISB: x fwd, y up, z right
}
CASES = [(human, limb) for human in ("ros4hri", "isb") for limb in LIMBS]
PROPERTY = settings(
    max_examples=40, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)


@pytest.fixture(scope="module")
def isb_text() -> str:
    return ISB_URDF.read_text()


def human_model(request, human: str) -> tuple[str, LinksConfig]:
    """The URDF (text or path) and links configuration of a human; ROS4HRI's skips where its model is absent."""
    if human == "isb":
        return str(ISB_URDF), load_links(ISB_LINKS)
    return request.getfixturevalue("ros4hri_urdf"), load_links(ROS4HRI_LINKS, id="b1")


@functools.cache
def _mapped(urdf: str, limb: str, links: tuple, axes: tuple) -> UrdfLimb:
    return UrdfLimb.from_urdf(urdf, limb, dict(links), dict(axes))


def mapped(request, human: str, limb: str) -> UrdfLimb:
    urdf, config = human_model(request, human)
    return _mapped(urdf, limb, tuple(config.limbs[limb].items()), tuple(config.body_axes.items()))


@functools.cache
def _full_model(urdf: str) -> pin.Model:
    return pin.buildModelFromXML(Path(urdf).read_text() if not urdf.lstrip().startswith("<") else urdf)


def reference_directions(human: str, limb: UrdfLimb, urdf: str, q_urdf: np.ndarray) -> np.ndarray:
    """(N, n_segments, 3) unit directions between the limb's link origins, body frame: the whole URDF."""
    q_urdf = np.atleast_2d(q_urdf)
    model = _full_model(urdf)
    data = model.createData()
    names = list(limb.links.values())
    frames = [model.getFrameId(name, pin.FrameType.BODY) for name in names]
    out = np.empty((len(q_urdf), len(names) - 2, 3))
    for pose, values in enumerate(q_urdf):
        configuration = pin.neutral(model)
        for name, value in zip(limb.joint_names, values, strict=True):
            joint = model.joints[model.getJointId(name)]
            configuration[joint.idx_q : joint.idx_q + joint.nq] = (
                [value] if joint.nq == 1 else [np.cos(value), np.sin(value)]
            )
        pin.framesForwardKinematics(model, data, configuration)
        torso = data.oMf[frames[0]]
        points = np.array([torso.actInv(data.oMf[f].translation) for f in frames[1:]])
        vectors = TO_BODY[human](np.diff(points, axis=0))
        out[pose] = vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)
    return out


def fk_directions(spec, q: np.ndarray) -> np.ndarray:
    """This package's segment directions of q, from kinematics.forward_kinematics itself."""
    points, _ = forward_kinematics(spec, np.atleast_2d(q))
    vectors = np.diff(points, axis=1)
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def joint_values(limb: UrdfLimb) -> st.SearchStrategy:
    """One pose of URDF joint values inside the URDF's limits (continuous joints over one turn)."""
    bounds = [(lo, hi) if np.isfinite(lo) else (-np.pi, np.pi) for lo, hi in zip(limb.lower, limb.upper, strict=True)]
    return st.tuples(*(st.floats(lo, hi) for lo, hi in bounds)).map(np.array)


# ---------------------------------------------------------------- the map is the URDF's own geometry


@pytest.mark.parametrize("human, limb_name", CASES)
def test_both_humans_map_every_limb(request, human, limb_name):
    limb = mapped(request, human, limb_name)
    spec = limb.spec
    if human == "ros4hri":
        side = spec.side[0]
        root, middle = ("hip", "knee") if spec.kind == "leg" else ("shoulder", "elbow")
        expected = [f"{side}_{a}_{root}_b1" for a in "ypr"] + [f"{side}_{middle}_b1"]
        assert limb.joint_names == tuple(expected)
        assert limb.held == (spec.dof_names[4:] if spec.kind == "leg" else ())  # no ankle joints, no toe link
        assert limb.inert == ()
    else:
        assert len(limb.joint_names) == (6 if spec.kind == "arm" else 7)
        assert limb.held == ()
        side = spec.side[0]
        assert limb.inert == ((f"pronation_{side}", f"wrist_{side}_flexion") if spec.kind == "arm" else ())


@pytest.mark.parametrize("human, limb_name", CASES)
def test_forward_kinematics_of_the_map_reproduces_the_urdf_directions(request, human, limb_name):
    limb = mapped(request, human, limb_name)
    urdf = human_model(request, human)[0]
    q_urdf = limb.joint_box.sample_box(2000, np.random.default_rng(0))
    q, _ = limb.to_limb(q_urdf, jacobian=False)
    theirs = reference_directions(human, limb, urdf, q_urdf)
    ours = fk_directions(limb.spec, q)[:, : theirs.shape[1]]
    assert np.abs(ours - theirs).max() < 1e-6
    np.testing.assert_allclose(limb.directions(q_urdf)[0], theirs, atol=1e-12)
    bounded = np.array([True] * 4 + [False, True])[: limb.spec.n_dof]  # docs/urdf.md: a foot pointing back
    assert limb.spec.in_box(np.where(bounded, q, limb.spec.neutral)).all()


@pytest.mark.parametrize("human, limb_name", CASES)
def test_property_to_limb_and_back_keep_the_urdf_directions(request, human, limb_name):
    limb = mapped(request, human, limb_name)
    urdf = human_model(request, human)[0]

    @PROPERTY
    @given(joint_values(limb))
    def check(q_urdf):
        q, jac = limb.to_limb(q_urdf)
        assert q.shape == (limb.spec.n_dof,) and jac.shape == (limb.spec.n_dof, limb.n_joints)
        theirs = reference_directions(human, limb, urdf, q_urdf)
        assert np.abs(fk_directions(limb.spec, q)[:, : theirs.shape[1]] - theirs).max() < 1e-6
        back = limb.from_limb(q)
        assert np.all((back >= limb.lower) & (back <= limb.upper))
        assert np.abs(reference_directions(human, limb, urdf, back) - theirs).max() < 1e-6
        assert limb.direction_error(back, q) < 1e-6

    check()


@pytest.mark.parametrize("human, limb_name", CASES)
def test_from_limb_gives_back_the_directions_from_any_seed(request, human, limb_name):
    limb = mapped(request, human, limb_name)
    rng = np.random.default_rng(1)
    q_urdf = limb.joint_box.sample_box(300, rng)
    q, _ = limb.to_limb(q_urdf, jacobian=False)
    for seed in (None, limb.joint_box.sample_box(1, rng)[0], limb.joint_box.sample_box(300, rng)):
        back = limb.from_limb(q, seed)
        assert back.shape == q_urdf.shape
        assert limb.direction_error(back, q).max() < 1e-6
    np.testing.assert_allclose(limb.from_limb(q[0], q_urdf[0]), q_urdf[0], atol=1e-9)  # a solution stays put


def well_conditioned(spec, q: np.ndarray) -> np.ndarray:
    """Poses away from the map's non-smooth places: a straight or folded elbow/knee, the Euler singularity,
    q3 at a box face (the Euler branch changes), a foot along the shank."""
    margin = 0.05
    keep = (np.abs(np.sin(q[:, 3])) > margin) & (np.abs(np.cos(q[:, 1])) > margin)
    keep &= (q[:, 2] > spec.lower[2] + margin) & (q[:, 2] < spec.upper[2] - margin)
    if spec.kind == "leg":
        keep &= np.abs(np.cos(q[:, 5])) > margin
    return keep


@pytest.mark.parametrize("human, limb_name", CASES)
def test_jacobian_matches_finite_differences(request, human, limb_name):
    limb = mapped(request, human, limb_name)
    spec = limb.spec
    q_urdf = limb.joint_box.sample_box(400, np.random.default_rng(2))
    q, jac = limb.to_limb(q_urdf)
    keep = well_conditioned(spec, q)
    assert keep.mean() > 0.5
    step = 1e-6
    numeric = np.empty_like(jac)
    for joint in range(limb.n_joints):
        delta = np.zeros(limb.n_joints)
        delta[joint] = step
        change = limb.to_limb(q_urdf + delta, jacobian=False)[0] - limb.to_limb(q_urdf - delta, jacobian=False)[0]
        change[:, spec.periodic] = (change[:, spec.periodic] + np.pi) % TWO_PI - np.pi
        numeric[..., joint] = change / (2 * step)
    error = np.abs(numeric - jac)[keep] / (1.0 + np.abs(jac[keep]))
    assert error.max() < 1e-5, np.median(error)
    for name in limb.inert:  # a joint that moves no direction: exactly zero
        assert np.all(jac[..., limb.joint_names.index(name)] == 0.0)
    for name in limb.held:
        assert np.all(jac[:, spec.dof_names.index(name)] == 0.0)
        assert np.all(q[:, spec.dof_names.index(name)] == spec.neutral[spec.dof_names.index(name)])


# ---------------------------------------------------------------- the verdict through the map


@pytest.mark.parametrize("human, limb_name", CASES)
def test_the_oracle_on_the_urdf_agrees_with_the_network_as_on_native_poses(request, human, limb_name, oracle, models):
    """The oracle judges the URDF's link positions, placed into its body by direction as place_limb places a
    native pose; the network judges to_limb's q. They agree as often as the network agrees with the oracle on
    the same poses given natively: the map adds no disagreement of its own."""
    limb = mapped(request, human, limb_name)
    spec, model = limb.spec, models(limb_name)
    q_urdf = limb.joint_box.sample_box(10000, np.random.default_rng(3))
    q, _ = limb.to_limb(q_urdf, jacobian=False)
    theirs, _ = limb.directions(q_urdf)
    directions = segment_directions(spec, q)[0]
    directions[:, : theirs.shape[1]] = theirs  # the URDF's own; a held foot as the map holds it
    lengths = np.array(spec.segment_lengths)[:, None]
    points = np.concatenate([np.zeros((len(q), 1, 3)), np.cumsum(directions * lengths, axis=1)], axis=1)
    on_urdf = oracle.bone_validity(oracle.place_points(spec, points), spec.oracle_bones).all(axis=1)
    native = oracle.limb_validity(spec, q).all(axis=1)
    network = model.is_valid(q)
    assert np.mean(on_urdf != native) < 1e-3
    through_map, on_native = np.mean(network == on_urdf), np.mean(network == native)
    assert through_map >= on_native - 1e-3
    assert through_map > 0.8  # the network on the URDF's range of poses: docs/urdf.md has the figures


# ---------------------------------------------------------------- known poses


def test_ros4hri_zero_is_this_package_zero(request):
    for name in LIMBS:
        limb = mapped(request, "ros4hri", name)
        q, _ = limb.to_limb(np.zeros(limb.n_joints))
        np.testing.assert_allclose(q, 0.0, atol=1e-12)  # arms hang, legs stand, elbows and knees straight


def test_ros4hri_arm_abducted_points_to_the_side(request):
    limb = mapped(request, "ros4hri", "left_arm")
    q, _ = limb.to_limb(np.array([0.0, np.pi / 2, 0.0, 1.0]))  # l_p_shoulder: the arm out to the left
    directions = fk_directions(limb.spec, q)[0]
    np.testing.assert_allclose(directions[0], [-1.0, 0.0, 0.0], atol=1e-12)  # -x: the agent's left
    np.testing.assert_allclose(q[3], 1.0, atol=1e-12)


def test_isb_t_pose_at_zero(request):
    for side, sign in (("left", -1.0), ("right", 1.0)):
        limb = mapped(request, "isb", f"{side}_arm")
        q, _ = limb.to_limb(np.zeros(limb.n_joints))
        upper, lower = fk_directions(limb.spec, q)[0]
        np.testing.assert_allclose(upper, [sign, 0.0, 0.0], atol=1e-12)  # sideways, in the T-pose
        assert q[3] == pytest.approx(0.17)  # the carrying angle
        assert lower[1] > 0  # tilted up by it
    leg = mapped(request, "isb", "left_leg")
    q, _ = leg.to_limb(np.zeros(leg.n_joints))
    thigh, _, foot = fk_directions(leg.spec, q)[0]
    np.testing.assert_allclose(thigh, [0.0, -1.0, 0.0], atol=1e-12)
    assert foot[2] < -0.9 and foot[1] < 0  # forward and a little down


def test_body_axes_turn_the_torso_frame():
    np.testing.assert_allclose(body_rotation(), TO_BODY["ros4hri"](np.eye(3)).T, atol=0)
    isb = body_rotation({"forward": "x", "left": "-z", "up": "y"})
    np.testing.assert_allclose(isb, TO_BODY["isb"](np.eye(3)).T, atol=0)
    np.testing.assert_allclose(body_rotation({"forward": [1, 0, 0], "left": [0, 0, -1], "up": "+y"}), isb)


def test_the_isb_human_needs_its_body_axes(request):
    """With the default (REP-103) axes the same URDF maps elsewhere: the axes are what makes it right."""
    urdf, config = human_model(request, "isb")
    wrong = UrdfLimb.from_urdf(urdf, "left_arm", config.limbs["left_arm"])
    q, _ = wrong.to_limb(np.zeros(wrong.n_joints))
    assert not np.allclose(fk_directions(wrong.spec, q)[0, 0], [-1.0, 0.0, 0.0], atol=0.1)


# ---------------------------------------------------------------- refusals


def one_line(error: pytest.ExceptionInfo) -> str:
    message = str(error.value)
    assert "\n" not in message
    return message


def test_a_missing_link_is_refused(isb_text):
    links = load_links(ISB_LINKS).limbs["left_arm"] | {"lower": "forearm_l"}
    with pytest.raises(ValueError) as error:
        UrdfLimb.from_urdf(isb_text, "left_arm", links)
    assert "'forearm_l' (lower) is not in the URDF" in one_line(error)


def test_links_that_are_not_a_chain_are_refused(isb_text):
    links = load_links(ISB_LINKS).limbs["left_arm"] | {"lower": "ulna_r"}
    with pytest.raises(ValueError) as error:
        UrdfLimb.from_urdf(isb_text, "left_arm", links)
    assert "not a chain: 'ulna_r' (lower) does not hang from 'humerus_l' (upper)" in one_line(error)
    links = load_links(ISB_LINKS).limbs["left_leg"] | {"upper": "shank_l", "lower": "femur_l"}
    with pytest.raises(ValueError, match="not a chain"):
        UrdfLimb.from_urdf(isb_text, "left_leg", links)


def with_joint(urdf: str, name: str, kind: str) -> str:
    """The URDF with joint ``name`` of another type."""
    changed, count = re.subn(rf'(<joint name="{name}" type=")\w+"', rf'\g<1>{kind}"', urdf)
    assert count == 1
    return changed


def test_a_chain_that_cannot_reach_the_pose_space_is_refused(isb_text):
    config = load_links(ISB_LINKS)
    no_rotation = with_joint(isb_text, "shoulder_l_rotation", "fixed")  # the bend plane cannot turn
    with pytest.raises(ValueError) as error:
        UrdfLimb.from_urdf(no_rotation, "left_arm", config.limbs["left_arm"], config.body_axes)
    assert "move the segment directions in only 3 of the 4 dimensions of the arm's pose space" in one_line(error)
    rigid_foot = with_joint(with_joint(isb_text, "ankle_l_flexion", "fixed"), "subtalar_l", "fixed")  # tibial
    # rotation alone still turns the foot about the shank: one dimension of the two the ankle had
    with pytest.raises(ValueError, match="only 5 of the 6 dimensions of the leg's pose space"):
        UrdfLimb.from_urdf(rigid_foot, "left_leg", config.limbs["left_leg"], config.body_axes)
    without_toe = {k: v for k, v in config.limbs["left_leg"].items() if k != "toe"}
    assert UrdfLimb.from_urdf(rigid_foot, "left_leg", without_toe, config.body_axes).held  # ankle held instead


def stick_arm(elbow: str, lower_offset: float = -0.3) -> str:
    """A URDF arm of fixed joints but one hinge at the wrist: no joint can move its upper arm."""
    return f"""<robot name="stick">
      <link name="t"/><link name="u"/><link name="l"/><link name="e"/>
      <joint name="shoulder" type="fixed"><parent link="t"/><child link="u"/><origin xyz="0 0.2 0"/></joint>
      <joint name="elbow" type="{elbow}"><parent link="u"/><child link="l"/><origin xyz="0 0 {lower_offset}"/>
        <axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <joint name="wrist" type="revolute"><parent link="l"/><child link="e"/><origin xyz="0 0 -0.25"/>
        <axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
    </robot>"""


def test_chains_without_a_moving_joint_or_with_coinciding_links_are_refused():
    links = {"torso": "t", "upper": "u", "lower": "l", "end": "e"}
    with pytest.raises(ValueError) as error:
        UrdfLimb.from_urdf(stick_arm("fixed").replace('type="revolute"', 'type="fixed"'), "left_arm", links)
    assert "'t' and 'e' (none) move the segment directions in only 0 of the 4" in one_line(error)
    with pytest.raises(ValueError, match=r"\(elbow, wrist\) move the segment directions in only 1 of the 4"):
        UrdfLimb.from_urdf(stick_arm("revolute"), "left_arm", links)
    with pytest.raises(ValueError, match="links 'u' and 'l' coincide: that segment has no direction"):
        UrdfLimb.from_urdf(stick_arm("revolute", lower_offset=0.0), "left_arm", links)


def test_a_prismatic_joint_in_the_chain_is_refused(isb_text):
    config = load_links(ISB_LINKS)
    urdf = with_joint(isb_text, "pronation_l", "prismatic")
    with pytest.raises(ValueError) as error:
        UrdfLimb.from_urdf(urdf, "left_arm", config.limbs["left_arm"], config.body_axes)
    assert "joint 'pronation_l'" in one_line(error) and "only revolute joints" in one_line(error)


@pytest.mark.parametrize(
    "limb, links, body_axes, message",
    [
        ("left_wing", {}, None, "unknown limb 'left_wing'"),
        ("left_arm", {"torso": "thorax", "upper": "humerus_l"}, None, "missing: lower, end"),
        ("left_arm", {"torso": "thorax", "upper": "humerus_l", "lower": "ulna_l", "end": "hand_l", "toe": "x"},
         None, "unknown: toe"),
        ("left_arm", {"torso": "thorax", "upper": "humerus_l", "lower": "humerus_l", "end": "hand_l"}, None,
         "a link is named twice"),
        ("left_arm", None, {"forward": "x", "left": "x", "up": "y"}, "orthogonal and right-handed"),
        ("left_arm", None, {"forward": "x", "left": "z", "up": "y"}, "orthogonal and right-handed"),
        ("left_arm", None, {"forward": "w", "left": "z", "up": "y"}, "like 'x' or '-z'"),
        ("left_arm", None, {"forward": "x", "up": "y"}, "exactly the keys forward, left, up"),
    ],
)  # fmt: skip
def test_bad_arguments_are_refused(isb_text, limb, links, body_axes, message):
    links = load_links(ISB_LINKS).limbs["left_arm"] if links is None else links
    with pytest.raises(ValueError) as error:
        UrdfLimb.from_urdf(isb_text, limb, links, body_axes)
    assert message in one_line(error)


def test_unreadable_urdfs_are_refused(tmp_path):
    links = load_links(ISB_LINKS).limbs["left_arm"]
    with pytest.raises(ValueError, match="not found"):
        UrdfLimb.from_urdf(tmp_path / "none.urdf", "left_arm", links)
    with pytest.raises(ValueError) as error:
        UrdfLimb.from_urdf("<robot name='broken'><link name='a'/>", "left_arm", links)
    assert "not a readable URDF" in one_line(error)


def test_a_path_works_as_the_urdf(isb_text):
    config = load_links(ISB_LINKS)
    by_path = UrdfLimb.from_urdf(ISB_URDF, "right_leg", config.limbs["right_leg"], config.body_axes)
    by_text = UrdfLimb.from_urdf(isb_text, "right_leg", config.limbs["right_leg"], config.body_axes)
    q_urdf = by_path.joint_box.sample_box(20, np.random.default_rng(4))
    np.testing.assert_array_equal(by_path.to_limb(q_urdf)[0], by_text.to_limb(q_urdf)[0])


def test_bad_joint_values_are_refused():
    config = load_links(ISB_LINKS)
    limb = config.limb_map(ISB_URDF, "left_arm")
    with pytest.raises(ValueError, match=r"shape \(6,\) or \(N, 6\)"):
        limb.to_limb(np.zeros(4))
    with pytest.raises(ValueError, match="NaN or inf"):
        limb.to_limb(np.full(6, np.nan))
    with pytest.raises(ValueError, match="shape"):
        limb.from_limb(np.zeros(3))


def test_links_configuration_substitutes_the_body_id(tmp_path):
    config = load_links(ROS4HRI_LINKS, id="b7")
    assert config.limbs["left_leg"] == {"torso": "body_b7", "upper": "l_hip_b7", "lower": "l_knee_b7",
                                        "end": "l_ankle_b7"}  # fmt: skip
    assert config.body_axes == {"forward": "x", "left": "y", "up": "z"}
    with pytest.raises(ValueError, match=r"\{id\} in 'torso_\{id\}' needs a value"):
        load_links(ROS4HRI_LINKS)
    with pytest.raises(ValueError, match="has no left_leg"):
        LinksConfig(limbs={}, body_axes=None).limb_map(ISB_URDF, "left_leg")
    (tmp_path / "bad.yaml").write_text("limbs: [1, 2]\n")
    with pytest.raises(ValueError, match="needs a mapping"):
        load_links(tmp_path / "bad.yaml")


def isb_links_with(tmp_path: Path, body_axes: str) -> Path:
    """The ISB human's links file with its body_axes line replaced."""
    path = tmp_path / "links.yaml"
    path.write_text(ISB_LINKS.read_text().replace("body_axes: {forward: x, left: -z, up: y}", body_axes))
    return path


def test_body_axes_as_3_vectors_map_as_their_axis_names(tmp_path):
    """docs/urdf.md's 3-vector form of body_axes, mixed with names: the same map as the names alone. They were
    turned into the strings '[1, 0, 0]' and refused."""
    path = isb_links_with(tmp_path, "body_axes: {forward: [1, 0, 0], left: [0, 0.0, -2], up: +y}")
    config = load_links(path)
    assert config.body_axes == {"forward": (1.0, 0.0, 0.0), "left": (0.0, 0.0, -2.0), "up": "+y"}
    named = load_links(ISB_LINKS)
    for limb in ("left_arm", "right_leg"):
        by_vectors, by_names = config.limb_map(ISB_URDF, limb), named.limb_map(ISB_URDF, limb)
        q_urdf = by_names.joint_box.sample_box(20, np.random.default_rng(6))
        np.testing.assert_allclose(by_vectors.to_limb(q_urdf)[0], by_names.to_limb(q_urdf)[0], atol=1e-12)


@pytest.mark.parametrize(
    ("body_axes", "message"),
    [
        ("body_axes: x", "body_axes must map forward, left and up each to an axis like 'x' or '-z' or 3 numbers"),
        ("body_axes: [x, -z, y]", "body_axes must map forward, left and up"),
        ("body_axes: {forward: 1, left: -z, up: y}", "body_axes: forward must be an axis like 'x' or '-z' or 3 "
                                                     "numbers like [1, 0, 0], got 1"),
        ("body_axes: {forward: [1, a, 0], left: -z, up: y}", "body_axes: forward must be an axis"),
        ("body_axes: {forward: [true, false, false], left: -z, up: y}", "body_axes: forward must be an axis"),
        ("body_axes: {forward: {x: 1}, left: -z, up: y}", "body_axes: forward must be an axis"),
        (f"body_axes: {{forward: [1{'0' * 400}, 0, 0], left: -z, up: y}}", "body_axes: forward must be an axis"),
        ("body_axes: {forward: [1, 0], left: -z, up: y}", "body_axes: forward must be 3 finite numbers"),
        ("body_axes: {forward: [.nan, 0, 0], left: -z, up: y}", "body_axes: forward must be 3 finite numbers"),
        ("body_axes: {forward: '[1, 0, 0]', left: -z, up: y}", "body_axes: forward must be an axis of the torso"),
        ("body_axes: {forward: w, left: -z, up: y}", "body_axes: forward must be an axis of the torso frame"),
        ("body_axes: {forward: x, left: x, up: y}", "body_axes must be orthogonal and right-handed"),
        ("body_axes: {forward: x, up: y}", "body_axes needs exactly the keys forward, left, up"),
        ("body_axes: {}", "body_axes needs exactly the keys forward, left, up"),
    ],
)  # fmt: skip
def test_bad_body_axes_in_a_links_file_are_refused_naming_it(tmp_path, body_axes, message):
    """At load_links, as a ValueError of one line naming the file and body_axes: a body_axes that is no mapping
    raised AttributeError (a traceback from the node's start and the audit), the others came later, unnamed."""
    path = isb_links_with(tmp_path, body_axes)
    with pytest.raises(ValueError) as error:
        load_links(path)
    assert one_line(error).startswith(f"{path}: ") and message in str(error.value), str(error.value)


def test_a_links_file_that_is_no_text_or_a_folder_is_refused_naming_it(tmp_path):
    (tmp_path / "binary.yaml").write_bytes(b"\xff\xfe\x00limbs" * 8)
    for path in (tmp_path / "binary.yaml", tmp_path):
        with pytest.raises(ValueError) as error:
            load_links(path)
        assert one_line(error).startswith(f"{path}: not a readable links configuration ("), str(error.value)


def test_from_limb_beyond_the_limits_and_tracking_reach_every_box_pose(request, rng):
    """What the node's simulator publishes: poses beyond the URDF's limits reached exactly (within_limits=False),
    and a motion followed from its previous answer (tracking)."""
    arm = load_links(ROS4HRI_LINKS, id="b1").limb_map(request.getfixturevalue("ros4hri_urdf"), "left_arm")
    q = LIMBS["left_arm"].sample_box(50, rng)
    free = arm.from_limb(q, within_limits=False)
    assert np.max(arm.direction_error(free, q)) < 1e-6
    assert np.any((free < arm.lower) | (free > arm.upper))  # the box reaches beyond ROS4HRI's limits
    within = arm.from_limb(q)
    assert np.all((within >= arm.lower) & (within <= arm.upper))
    path = q[0] + np.linspace(0.0, 1.0, 40)[:, None] * (q[1] - q[0])  # a motion across the box, 40 ticks
    answer = arm.from_limb(path[0], within_limits=False)
    for pose in path[1:]:
        answer = arm.from_limb(pose, seed=answer, tracking=True, within_limits=False)
        assert arm.direction_error(answer, pose) < 1e-6


@pytest.mark.parametrize("human", ["isb", "ros4hri"])
@pytest.mark.parametrize("limb", list(LIMBS))
def test_segment_lengths_are_the_distances_between_the_links_origins(request, human, limb):
    """By pinocchio on the whole URDF at its neutral configuration (the ISB knee's rotation moves the shank's end
    by 2 cm, so the ISB shank is compared at the zero pose, as the property defines)."""
    urdf, config = human_model(request, human)
    limb_map = mapped(request, human, limb)
    model = pin.buildModelFromXML(urdf if human == "ros4hri" else ISB_URDF.read_text())
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    links = [config.limbs[limb][role] for role in ("upper", "lower", "end", "toe") if role in config.limbs[limb]]
    origins = np.array([data.oMf[model.getFrameId(link, pin.FrameType.BODY)].translation for link in links])
    np.testing.assert_allclose(limb_map.segment_lengths, np.linalg.norm(np.diff(origins, axis=0), axis=1), atol=1e-12)
