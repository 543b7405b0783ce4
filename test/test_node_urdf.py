"""The node with a URDF: its services over DDS speak the URDF's joints, checked against the library called directly.

The node runs in its own process on a private ROS domain with test/data/isb_human.urdf (ISB conventions:
six joints per arm, two of them inert, seven per leg; docs/urdf.md) and its links file. The test maps the
same URDF with the library (``UrdfLimb.to_limb``, ``LimbModel.evaluate``) and asks for the relations, not
for values: C at the mapped pose, dC/dq_urdf = dC/dq J, projection and IK answers in the URDF's joints that
the library judges as the node says. The node's refusals at start, with one line each, run it once per case.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml
from geometry_msgs.msg import Point
from isb_human import ISB_LINKS, ISB_URDF
from sensor_msgs.msg import JointState

from human_limits_ros.cli import LimitsClient
from human_limits_ros.joint_map import project_joints
from human_limits_ros.limbs import LIMBS
from human_limits_ros.messages import float_array
from human_limits_ros.model import load_limb_model
from human_limits_ros.parameters import PARAMETERS_BY_NAME, Settings
from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK
from human_limits_ros.testing import (
    NodeProcess,
    Recorder,
    connected_client,
    running_node,
    start_failure,
)
from human_limits_ros.urdf import body_rotation
from human_limits_ros.urdf_joints import UrdfJointMap, urdf_joint_map

pytestmark = pytest.mark.timeout(120)

URDF_PARAMETERS = {"urdf.file": str(ISB_URDF), "urdf.links_file": str(ISB_LINKS), "simulate.exploration.enabled": True}
EXTRA = {"lumbar_flexion": 0.1, "neck": 2.0}  # joints of no limb (neck is not even in the URDF): passed over


@pytest.fixture(scope="module")
def joint_map() -> UrdfJointMap:
    return urdf_joint_map(ISB_URDF, ISB_LINKS, list(LIMBS))


@pytest.fixture(scope="module")
def models(networks):
    return {limb: load_limb_model(limb, networks) for limb in LIMBS}


@pytest.fixture(scope="module")
def node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks, parameters=URDF_PARAMETERS) as process:
        yield process


@pytest.fixture(scope="module")
def client(ros, node) -> Iterator[LimitsClient]:
    with connected_client("test_node_urdf_client") as client:
        yield client


def state_of(joint_map: UrdfJointMap, values: dict[str, np.ndarray], extra: dict[str, float] | None = None):
    names = [name for limb in values for name in joint_map.names(limb)] + list(extra or {})
    positions = np.concatenate([*values.values(), list((extra or {}).values())])
    return JointState(name=names, position=positions.tolist())


def expected(model, joint_map: UrdfJointMap, values: np.ndarray):
    """The library called directly: q and J by the stage-1 map, C and dC/dq of the network, dC/dq_urdf = dC/dq J."""
    q, jac = joint_map.maps[model.name].to_limb(np.atleast_2d(values))
    value, gradient = model.evaluate(q)
    return q, value, np.einsum("ni,nij->nj", gradient, jac)


# ---------------------------------------------------------------------------------------------------------
# Parameters, in-process.


def settings_with(**changes) -> Settings:
    values = {name: spec.default for name, spec in PARAMETERS_BY_NAME.items()}
    values.update({name.replace("__", "."): value for name, value in changes.items()})
    return Settings.from_parameters(values)


def test_a_urdf_file_or_its_text_gives_the_urdfs_joints(joint_map):
    by_file = settings_with(urdf__file=str(ISB_URDF), urdf__links_file=str(ISB_LINKS))
    by_text = settings_with(urdf__robot_description=ISB_URDF.read_text(), urdf__links_file=str(ISB_LINKS))
    for settings in (by_file, by_text):
        assert {limb: settings.joint_map.names(limb) for limb in LIMBS} == joint_map.joints
        assert settings.bone_lengths["left_arm"] == pytest.approx([0.29, 0.27], abs=1e-6)  # the URDF's, for IK
    assert by_file.simulation.joint_map.names("left_arm") == joint_map.names("left_arm")
    assert settings_with().joint_map.names("left_arm") == LIMBS["left_arm"].dof_names  # without: as before


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"urdf__file": str(ISB_URDF), "urdf__robot_description": "<robot/>"}, "give one URDF, not both"),
        ({"urdf__links_file": str(ISB_LINKS)}, "parameter urdf.links_file: set without a URDF"),
        ({"urdf__file": str(ISB_URDF), "urdf__links_file": str(ISB_LINKS), "joints__left_arm": ["a", "b", "c", "d"]},
         "parameter joints.left_arm: with a URDF the joint names are the URDF's"),
        ({"urdf__file": str(ISB_URDF)}, "names links by body id ({id}): give the id"),  # ROS4HRI's links by default
        ({"urdf__file": str(ISB_URDF), "urdf__links_file": str(ISB_LINKS), "ik__bone_lengths__left_arm": [0.3, 0.3]},
         "parameter ik.bone_lengths.left_arm: with a URDF the bone lengths are the URDF's"),
        ({"bodies__enabled": True}, "parameter bodies.enabled: needs the URDF of one body"),
        ({"urdf__file": str(ISB_URDF), "urdf__links_file": str(ISB_LINKS), "bodies__enabled": True},
         "parameter bodies.enabled: the body id the URDF was expanded with is not given"),
        ({"urdf__file": str(ISB_URDF), "urdf__links_file": str(ISB_LINKS), "urdf__id": "r", "bodies__enabled": True},
         "joint names that do not end in the body id 'r': shoulder_l_plane"),
    ],
)  # fmt: skip
def test_inconsistent_urdf_parameters_are_refused(changes, message):
    with pytest.raises(ValueError) as error:
        settings_with(**changes)
    assert message in str(error.value) and "\n" not in str(error.value)


# ---------------------------------------------------------------------------------------------------------
# Services over DDS.


def test_check_pose_answers_in_the_urdfs_joints_with_chain_ruled_gradients(client, joint_map, models, rng):
    for _ in range(5):
        values = {limb: joint_map.maps[limb].joint_box.sample_box(1, rng)[0] for limb in LIMBS}
        answer = client.call("check_pose", CheckPose.Request(state=state_of(joint_map, values, EXTRA),
                                                             with_gradient=True))  # fmt: skip
        assert answer.success, answer.message
        assert [check.limb for check in answer.limbs] == list(LIMBS)
        for check in answer.limbs:
            model, limb_values = models[check.limb], values[check.limb]
            q, value, gradient = expected(model, joint_map, limb_values)
            assert tuple(check.joint_names) == joint_map.names(check.limb)
            np.testing.assert_array_equal(check.positions, limb_values)
            np.testing.assert_allclose(check.value, value[0], rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(check.gradient, gradient[0], rtol=1e-5, atol=1e-7)
            assert check.in_box == bool(model.spec.in_box(q)[0])
            assert check.valid == (check.in_box and check.value > 0)
            assert check.safe == (check.in_box and check.value >= model.default_margin)
        inert = [joint_map.names("left_arm").index(name) for name in joint_map.maps["left_arm"].inert]
        assert inert and np.all(np.asarray(answer.limbs[0].gradient)[inert] == 0.0)  # pronation moves no segment
        assert answer.valid == all(check.valid for check in answer.limbs)


def test_the_limbs_own_joint_names_are_not_the_urdfs(client):
    arm = LIMBS["left_arm"]
    answer = client.call("check_pose", CheckPose.Request(state=JointState(name=list(arm.dof_names),
                                                                          position=arm.neutral.tolist())))  # fmt: skip
    assert not answer.success and "no joints of a served limb" in answer.message
    assert "shoulder_l_plane" in answer.message  # the names it expects


def test_check_batch_takes_and_returns_the_urdfs_columns(client, joint_map, models, rng):
    values = joint_map.maps["left_leg"].joint_box.sample_box(300, rng)
    request = CheckBatch.Request(limb="left_leg", positions=float_array(values), with_gradient=True)
    answer = client.call("check_batch", request)
    assert answer.success, answer.message
    assert tuple(answer.joint_names) == joint_map.names("left_leg")
    q, value, gradient = expected(models["left_leg"], joint_map, values)
    np.testing.assert_allclose(answer.values, value, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.reshape(answer.gradients, gradient.shape), gradient, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(answer.in_box, LIMBS["left_leg"].in_box(q))
    short = CheckBatch.Request(limb="left_leg", positions=float_array(values[:, :6]))  # the limb's 6 DOFs: not these
    refused = client.call("check_batch", short)
    assert not refused.success and "N x 7 values" in refused.message and "subtalar_l" in refused.message


def invalid_values(joint_map, model, rng, count=1):
    """URDF poses the network judges invalid, inside the box."""
    values = joint_map.maps[model.name].joint_box.sample_box(400, rng)
    q, value, _ = expected(model, joint_map, values)
    return values[(value < 0) & model.spec.in_box(q)][:count]


def test_project_pose_returns_urdf_values_at_the_margin(client, joint_map, models, rng):
    model = models["left_arm"]
    starts = invalid_values(joint_map, model, rng, count=10)
    # The same library call, one pose at a time as the node has them (a batch differs by float32 round-off).
    library = [project_joints(model, joint_map, start, model.default_margin) for start in starts]
    index = next(i for i, projection in enumerate(library) if projection.success[0])  # the URDF reaches the margin
    start = starts[index]
    state = state_of(joint_map, {"left_arm": start}, EXTRA)
    answer = client.call("project_pose", ProjectPose.Request(state=state), timeout=30.0)
    assert answer.success, answer.message
    assert list(answer.projected.name) == list(state.name)
    projected = np.asarray(answer.projected.position)
    np.testing.assert_array_equal(projected[-2:], list(EXTRA.values()))  # joints of no limb are left alone
    np.testing.assert_allclose(projected[:-2], library[index].values[0], atol=1e-9)
    _, value, _ = expected(model, joint_map, projected[:-2])
    np.testing.assert_allclose(answer.limbs[0].value, value[0], rtol=1e-6, atol=1e-9)
    assert value[0] >= model.default_margin and answer.limbs[0].valid
    assert answer.distance == pytest.approx(np.linalg.norm(projected[:-2] - start), abs=1e-9)
    again = client.call("project_pose", ProjectPose.Request(state=state_of(joint_map, {"left_arm": projected[:-2]})))
    np.testing.assert_allclose(again.projected.position, projected[:-2], atol=1e-9)  # at the margin: as it is
    failed = [i for i, projection in enumerate(library) if not projection.success[0]]
    if failed:  # poses the URDF cannot bring there (its limits) are said so
        state = state_of(joint_map, {"left_arm": starts[failed[0]]})
        refused = client.call("project_pose", ProjectPose.Request(state=state), timeout=30.0)
        assert not refused.success and "that the URDF's joints reach" in refused.message


def test_a_pose_beyond_the_urdfs_limits_is_brought_within_them_and_said_so(client, joint_map, models, rng):
    """CheckPose judges the training box in q, so such a pose can be safe; ProjectPose answers within the URDF's
    limits, as IK does, and now says which joints it brought back (before: only "moved ... rad")."""
    model, limb_map = models["left_arm"], joint_map.maps["left_arm"]
    box = limb_map.joint_box
    limited = np.flatnonzero(~box.periodic)
    values = box.sample_box(4000, rng)
    joint = limited[rng.integers(len(limited), size=len(values))]
    values[np.arange(len(values)), joint] = box.upper[joint] + 0.05
    q, value, _ = expected(model, joint_map, values)
    pick = int(np.flatnonzero((value >= model.default_margin + 0.01) & model.spec.in_box(q))[0])
    state = state_of(joint_map, {"left_arm": values[pick]})
    assert client.call("check_pose", CheckPose.Request(state=state)).limbs[0].safe
    answer = client.call("project_pose", ProjectPose.Request(state=state), timeout=30.0)
    name = joint_map.names("left_arm")[joint[pick]]
    assert answer.success and f"left_arm: {name} beyond the URDF's limits, brought within them" in answer.message
    assert box.in_box(np.asarray(answer.projected.position)[None])[0]


def isb_wrist(values: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """The ISB left hand's origin from the humerus' (m, body axes) at these URDF joint values, by pinocchio on
    the whole URDF: the point a SolveIK target names."""
    model = pin.buildModelFromUrdf(str(ISB_URDF))
    q = pin.neutral(model)
    for name, value in zip(names, values, strict=True):
        q[model.joints[model.getJointId(name)].idx_q] = value
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    frame = {link: data.oMf[model.getFrameId(link, pin.FrameType.BODY)] for link in ("thorax", "humerus_l", "hand_l")}
    in_torso = frame["thorax"].rotation.T @ (frame["hand_l"].translation - frame["humerus_l"].translation)
    return body_rotation({"forward": "x", "left": "-z", "up": "y"}) @ in_torso  # the links file's body_axes


def test_solve_ik_reaches_the_target_with_the_urdfs_own_arm(client, joint_map, models, rng):
    """A target in metres is a point of the URDF's limb: the ISB arm's wrist at a pose of its joints is reached by
    the answer's joints within ik.tolerance, by pinocchio on the whole URDF (its upper arm is 0.29 m, where the
    default ik.bone_lengths' 0.30 m would miss by up to a centimetre)."""
    model, names = models["left_arm"], joint_map.names("left_arm")
    values = joint_map.maps["left_arm"].joint_box.sample_box(200, rng)
    _, value, _ = expected(model, joint_map, values)
    goal = values[value > model.default_margin + 0.05][0]
    target = isb_wrist(goal, names)
    request = SolveIK.Request(limb="left_arm", target=Point(x=target[0], y=target[1], z=target[2]),
                              enforce_limits=True)  # fmt: skip
    answer = client.call("solve_ik", request, timeout=30.0)
    assert answer.success, answer.message
    assert tuple(answer.joint_names) == names
    _, value_answer, _ = expected(model, joint_map, np.asarray(answer.positions))
    reached = isb_wrist(np.asarray(answer.positions), names)
    assert np.linalg.norm(reached - target) == pytest.approx(answer.reach_error, abs=1e-9)
    assert answer.reach_error <= PARAMETERS_BY_NAME["ik.tolerance"].default
    np.testing.assert_allclose(answer.value, value_answer[0], rtol=1e-6, atol=1e-9)
    assert answer.value >= answer.margin
    wrong = SolveIK.Request(limb="left_arm", target=request.target, initial_positions=[0.0] * 4)
    refused = client.call("solve_ik", wrong)
    assert not refused.success and "initial_positions must hold 6 values (shoulder_l_plane" in refused.message


def test_the_simulator_publishes_the_urdfs_joints(client, joint_map):
    recorder = Recorder(client.node, JointState, "/joint_states")
    message = recorder.next(10.0)
    names = joint_map.names("left_arm")
    assert tuple(message.name) == names
    limb_map = joint_map.maps["left_arm"]
    q, _ = limb_map.to_limb(np.asarray(message.position)[None], jacobian=False)  # (beyond the URDF's limits, maybe)
    assert LIMBS["left_arm"].in_box(q).all()  # the simulator holds its box
    inert = [names.index(name) for name in limb_map.inert]
    assert np.all(np.asarray(message.velocity)[inert] == 0.0)  # the simulator moves no inert joint
    assert len(message.velocity) == len(message.effort) == len(names)
    client.node.destroy_subscription(recorder.subscription)


# ---------------------------------------------------------------------------------------------------------
# Start refusals.


def broken_links(tmp_path: Path, limb: str, **links: str) -> Path:
    tree = yaml.safe_load(ISB_LINKS.read_text())
    tree["limbs"][limb].update(links)
    path = tmp_path / "links.yaml"
    path.write_text(yaml.safe_dump(tree))
    return path


def rigid_shoulder(tmp_path: Path) -> Path:
    path = tmp_path / "rigid.urdf"
    path.write_text(ISB_URDF.read_text().replace('<joint name="shoulder_l_rotation" type="revolute">',
                                            '<joint name="shoulder_l_rotation" type="fixed">'))  # fmt: skip
    return path


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "left_arm: link 'forearm_l' (lower) is not in the URDF"),
        ("not a chain", "left_arm: the links are not a chain: 'ulna_r' (lower) does not hang from 'humerus_l'"),
        ("unreachable", "move the segment directions in only 3 of the 4 dimensions of the arm's pose space"),
        ("no file", "URDF file /nonexistent.urdf not found"),
    ],
)
def test_a_urdf_that_cannot_serve_is_refused_at_start_with_one_line(networks, tmp_path, case, message):
    parameters = dict(URDF_PARAMETERS)
    if case == "missing":
        parameters["urdf.links_file"] = str(broken_links(tmp_path, "left_arm", lower="forearm_l"))
    elif case == "not a chain":
        parameters["urdf.links_file"] = str(broken_links(tmp_path, "left_arm", lower="ulna_r"))
    elif case == "unreachable":
        parameters["urdf.file"] = str(rigid_shoulder(tmp_path))
    else:
        parameters["urdf.file"] = "/nonexistent.urdf"
    lines = start_failure({"network_directory": str(networks), **parameters})  # exit status 1, no traceback
    assert len(lines) == 1 and lines[0].startswith("human_limits: cannot start: parameters urdf.*: "), lines
    assert message in lines[0]
