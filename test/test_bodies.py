"""Tracked bodies end to end over DDS: ROS4HRI joint states in, joint_limits and joint_states_valid out.

The node runs in its own process with ROS4HRI's human model (human-tpl.xacro from ../shared/models, expanded
for body b1; the tests skip without it) and bodies.enabled; this process publishes
/humans/bodies/<id>/joint_states for two bodies from its own node and compares what comes back with the
library called directly: the URDF map renamed for the body, the network, the projection. Then one body's
publisher goes away, and the node drops it.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from isb_human import narrowed_limits
from sensor_msgs.msg import JointState

from human_limits_ros.cli import LimitsClient, poll
from human_limits_ros.joint_map import project_joints
from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import load_limb_model
from human_limits_ros.msg import BodyLimits
from human_limits_ros.srv import CheckPose
from human_limits_ros.testing import (
    NodeProcess,
    Recorder,
    connected_client,
    running_node,
    set_parameters,
    start_failure,
)
from human_limits_ros.urdf_joints import UrdfJointMap, body_topic, urdf_joint_map

pytestmark = pytest.mark.timeout(120)

BODIES = ("alice", "bob")


@pytest.fixture(scope="module")
def urdf_file(ros4hri_urdf, tmp_path_factory):
    path = tmp_path_factory.mktemp("ros4hri") / "human_b1.urdf"
    path.write_text(ros4hri_urdf)
    return path


@pytest.fixture(scope="module")
def body_map(urdf_file) -> UrdfJointMap:
    """The library's map of body b1, ROS4HRI's links file by default."""
    return urdf_joint_map(urdf_file, None, list(LIMBS), "b1")


@pytest.fixture(scope="module")
def models(networks):
    return {limb: load_limb_model(limb, networks) for limb in LIMBS}


@pytest.fixture(scope="module")
def node(domain, networks, urdf_file) -> Iterator[NodeProcess]:
    parameters = {"urdf.file": str(urdf_file), "urdf.id": "b1", "bodies.enabled": True, "bodies.project": True,
                  "bodies.discovery_period": 0.2}  # fmt: skip
    with running_node(domain, networks, parameters=parameters) as process:
        yield process


@pytest.fixture(scope="module")
def client(ros, node) -> Iterator[LimitsClient]:
    with connected_client("test_bodies_client") as client:
        yield client


def all_joints(urdf: str, body_id: str) -> list[str]:
    """Every moving joint of the ROS4HRI model, named for the body: what a tracker publishes."""
    names = re.findall(r'<joint name="(\w+)_b1" type="(?:revolute|continuous)"', urdf)
    return [f"{name}_{body_id}" for name in names]


class Tracker:
    """A ROS4HRI body tracker's output for one body, published from this process's node."""

    def __init__(self, client: LimitsClient, body_id: str, names: list[str]) -> None:
        self.client, self.body_id, self.names = client, body_id, names
        self.publisher = client.node.create_publisher(JointState, body_topic(body_id), 10)
        self.sent: dict[tuple[int, int], JointState] = {}
        self.count = 0

    def publish(self, positions: np.ndarray) -> JointState:
        self.count += 1
        stamp = Time(sec=1000 + self.count, nanosec=hash(self.body_id) % 1000)
        message = JointState(name=self.names, position=positions.tolist())
        message.header.stamp, message.header.frame_id = stamp, f"body_{self.body_id}"
        self.sent[(stamp.sec, stamp.nanosec)] = message
        self.publisher.publish(message)
        return message

    def close(self) -> None:
        self.client.node.destroy_publisher(self.publisher)


def answered(recorder: Recorder, tracker: Tracker, positions: np.ndarray, timeout: float = 15.0):
    """Publish ``positions`` until the node's answer to one of them arrives (the node discovers the body
    first): that message and its answer."""
    deadline = time.monotonic() + timeout
    sent: dict[tuple[int, int], JointState] = {}
    while time.monotonic() < deadline:
        message = tracker.publish(positions)
        sent[(message.header.stamp.sec, message.header.stamp.nanosec)] = message
        # An answer to any of the copies sent here: one slower than 0.3 s used to be missed, and each copy more
        # was one more to judge in the node, so that under load no answer came in time for its own copy.
        answer = recorder.wait_for(lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) in sent, 0.3)
        if answer is not None:
            return sent[(answer.header.stamp.sec, answer.header.stamp.nanosec)], answer
    raise AssertionError(f"no answer for body {tracker.body_id} within {timeout:g} s")


def body_pose(body_map: UrdfJointMap, names: list[str], body_id: str, rng: np.random.Generator) -> np.ndarray:
    """Values for every joint: limbs within the URDF's limits, the others (waist, head) anywhere small."""
    positions = rng.uniform(-0.2, 0.2, len(names))
    renamed = body_map.for_body(body_id)
    for limb in LIMBS:
        limb_map = body_map.maps[limb]
        values = rng.uniform(limb_map.lower, limb_map.upper)
        positions[[names.index(name) for name in renamed.names(limb)]] = values
    return positions


def projections_of(body_map: UrdfJointMap, models, names: list[str], positions: np.ndarray, body_id: str) -> dict:
    renamed = body_map.for_body(body_id)
    values = renamed.split(names, positions)
    return {limb: project_joints(models[limb], renamed, v, models[limb].default_margin) for limb, v in values.items()}


def invalid_pose(body_map, models, names, body_id, rng) -> np.ndarray:
    """A body pose with at least one limb the projection moves (an invalid one)."""
    for _ in range(200):
        positions = body_pose(body_map, names, body_id, rng)
        projections = projections_of(body_map, models, names, positions, body_id)
        if any(projection.distance[0] > 1e-6 for projection in projections.values()):
            return positions
    raise AssertionError("no such pose in 200 draws")


def test_services_speak_the_ros4hri_joints(client, body_map, models, rng):
    values = {limb: rng.uniform(body_map.maps[limb].lower, body_map.maps[limb].upper) for limb in LIMBS}
    names = [name for limb in LIMBS for name in body_map.names(limb)]
    state = JointState(name=names, position=np.concatenate(list(values.values())).tolist())
    answer = client.call("check_pose", CheckPose.Request(state=state, with_gradient=True))
    assert answer.success, answer.message
    assert "held at the neutral pose (no URDF joint moves them): left_ankle_x, left_ankle_y" in answer.message
    for check in answer.limbs:
        assert check.joint_names[0].endswith("_b1")
        q, jac = body_map.maps[check.limb].to_limb(values[check.limb][None])
        value, gradient = models[check.limb].evaluate(q)
        np.testing.assert_allclose(check.value, value[0], rtol=1e-5, atol=1e-6)  # float32 batches
        chained = np.einsum("ni,nij->nj", gradient, jac)[0]  # dC/dq_urdf = dC/dq J
        np.testing.assert_allclose(check.gradient, chained, rtol=1e-5, atol=1e-7)


def test_two_bodies_get_joint_limits_and_valid_states_that_match_the_library(client, node, urdf_file, body_map,
                                                                              models, rng):  # fmt: skip
    urdf = urdf_file.read_text()
    trackers = {body_id: Tracker(client, body_id, all_joints(urdf, body_id)) for body_id in BODIES}
    limits = {body_id: Recorder(client.node, BodyLimits, body_topic(body_id, "joint_limits")) for body_id in BODIES}
    valid_states = {body_id: Recorder(client.node, JointState, body_topic(body_id, "joint_states_valid"))
                    for body_id in BODIES}  # fmt: skip
    try:
        for body_id, tracker in trackers.items():
            renamed = body_map.for_body(body_id)
            positions = invalid_pose(body_map, models, tracker.names, body_id, rng)
            message, answer = answered(limits[body_id], tracker, positions)
            assert answer.body_id == body_id and answer.header.frame_id == f"body_{body_id}"
            assert [check.limb for check in answer.limbs] == list(LIMBS)
            values = renamed.split(message.name, message.position)
            for check in answer.limbs:
                assert tuple(check.joint_names) == renamed.names(check.limb)
                assert all(name.endswith(f"_{body_id}") for name in check.joint_names)
                q, _ = body_map.maps[check.limb].to_limb(values[check.limb][None], jacobian=False)
                value, _ = models[check.limb].evaluate(q, gradient=False)
                np.testing.assert_allclose(check.value, value[0], rtol=1e-5, atol=1e-6)  # float32 batches
                np.testing.assert_array_equal(check.positions, values[check.limb])
                assert len(check.gradient) == 0  # bodies.with_gradient is off
            assert answer.valid == all(check.valid for check in answer.limbs)
            stamp = (message.header.stamp.sec, message.header.stamp.nanosec)
            projections = projections_of(body_map, models, tracker.names, positions, body_id)
            projected = valid_states[body_id].wait_for(
                lambda m, stamp=stamp: (m.header.stamp.sec, m.header.stamp.nanosec) == stamp, 10.0)
            # Every limb's projection reaches the margin within the URDF's limits (it searches in the URDF's joints).
            assert all(projection.success[0] for projection in projections.values())
            assert projected is not None, "no joint_states_valid for a state the library projects"
            assert list(projected.name) == list(message.name)
            out = renamed.split(projected.name, projected.position)
            for limb, projection in projections.items():
                # The node projects the messages that arrived together as one batch, and float32 gradients
                # differ by ~1e-6 between batch sizes; Newton steps of up to a radian carry that to the
                # answer: up to 1.3e-5 rad over 400 box poses per limb, batches of 1 against 3, 17 and 400.
                np.testing.assert_allclose(out[limb], projection.values[0], atol=1e-4)
                judged = renamed.judge(models[limb], out[limb][None])
                assert judged.in_box[0] and judged.value[0] >= models[limb].default_margin
            others = [i for i, name in enumerate(message.name) if not any(name in renamed.names(limb)
                                                                          for limb in LIMBS)]  # fmt: skip
            np.testing.assert_array_equal(np.asarray(projected.position)[others],
                                          np.asarray(message.position)[others])  # fmt: skip

        # bodies.with_gradient, changed at run time: gradients dC/dq_urdf = dC/dq J.
        alice = trackers["alice"]
        assert set_parameters(client, {"bodies.with_gradient": True})[0].successful
        renamed = body_map.for_body("alice")
        message, answer = answered(limits["alice"], alice, body_pose(body_map, alice.names, "alice", rng))
        while not answer.limbs[0].gradient:  # an answer to a message sent before the change
            message, answer = answered(limits["alice"], alice, body_pose(body_map, alice.names, "alice", rng))
        values = renamed.split(message.name, message.position)
        for check in answer.limbs:
            q, jac = body_map.maps[check.limb].to_limb(values[check.limb][None])
            _, gradient = models[check.limb].evaluate(q)
            np.testing.assert_allclose(check.gradient, np.einsum("ni,nij->nj", gradient, jac)[0], rtol=1e-4, atol=1e-6)
        assert set_parameters(client, {"bodies.with_gradient": False})[0].successful

        # A malformed message is dropped with a warning; the body keeps being judged.
        bad = body_pose(body_map, alice.names, "alice", rng)
        bad[alice.names.index("l_elbow_alice")] = np.nan
        start = len(node.lines)
        dropped = alice.publish(bad)
        assert node.wait_for_line(r"/humans/bodies/alice/joint_states: message dropped .*l_elbow_alice", 10.0, start)
        stamp = (dropped.header.stamp.sec, dropped.header.stamp.nanosec)
        assert limits["alice"].wait_for(lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == stamp, 0.5) is None
        answered(limits["alice"], alice, body_pose(body_map, alice.names, "alice", rng))

        # Bob's tracker leaves: the node drops him, its subscription and publishers go; Alice stays.
        start = len(node.lines)
        trackers.pop("bob").close()
        assert node.wait_for_line(r"body bob: dropped", 15.0, start), node.output()
        poll(lambda: not (client.node.count_subscribers(body_topic("bob")) or
                          client.node.count_publishers(body_topic("bob", "joint_limits"))), 10.0)  # fmt: skip
        assert client.node.count_subscribers(body_topic("bob")) == 0
        assert client.node.count_publishers(body_topic("bob", "joint_limits")) == 0
        assert client.node.count_publishers(body_topic("bob", "joint_states_valid")) == 0
        answered(limits["alice"], alice, body_pose(body_map, alice.names, "alice", rng))
    finally:
        for tracker in trackers.values():
            tracker.close()
        for recorder in [*limits.values(), *valid_states.values()]:
            client.node.destroy_subscription(recorder.subscription)


def test_projected_bodies_whose_limits_reach_no_pose_at_the_margin_are_refused_at_start(networks, ros4hri_urdf,
                                                                                         tmp_path):  # fmt: skip
    """The left hip flexed 183-189° and rolled outward, the knee straight: no pose within those limits has C at
    the leg's safety margin (at most -20°), so joint_states_valid could never carry a state."""
    urdf = tmp_path / "narrowed.urdf"
    urdf.write_text(narrowed_limits(ros4hri_urdf, {"l_p_hip_b1": (3.2, 3.3), "l_r_hip_b1": (0.6, 0.7),
                                                   "l_knee_b1": (-0.05, 0.0)}))  # fmt: skip
    lines = start_failure({"network_directory": str(networks), "urdf.file": str(urdf), "urdf.id": "b1",
                           "bodies.enabled": True, "bodies.project": True, "simulate.enabled": False})  # fmt: skip
    assert len(lines) == 1, lines  # exit status 1, no traceback: start_failure
    expected = ("human_limits: cannot start: parameter bodies.project: left_leg within the URDF's joint limits: "
                "margin 0.1047 rad (6.0°) is beyond what the network reaches")
    assert lines[0].startswith(expected), lines[0]
