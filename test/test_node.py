"""The human_limits node in its own process, called over DDS and checked against the library called directly.

One node in the default configuration (the package's parameter file: all limbs
served, the left arm simulated) and one remapped in a namespace, both started
once for the module on a private ROS_DOMAIN_ID. The networks both sides load are
a private copy of the shipped ones, so that a
retraining that replaces the shipped files mid-run cannot make node and test disagree.
"""

from __future__ import annotations

import math
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Point
from rcl_interfaces.srv import DescribeParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import Marker, MarkerArray

from human_limits_ros.cli import LimitsClient, poll
from human_limits_ros.ik import solve_ik
from human_limits_ros.limbs import LIMBS
from human_limits_ros.messages import float_array
from human_limits_ros.model import load_limb_model
from human_limits_ros.node import answers_bad_input
from human_limits_ros.parameters import PARAMETERS, PARAMETERS_BY_NAME
from human_limits_ros.projection import project_to_valid
from human_limits_ros.simulation import MAX_CATCH_UP
from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK
from human_limits_ros.testing import (
    READY_LINE,
    STAMP_GUARD,
    NodeProcess,
    Recorder,
    call_service,
    connected_client,
    copy_networks,
    falling_limb,
    first_answer,
    get_parameter,
    grid_after,
    off_the_fall,
    running_node,
    set_parameters,
    stamp_ns,
    start_failure,
)

pytestmark = pytest.mark.timeout(90)


ARM = LIMBS["left_arm"]
LEG = LIMBS["left_leg"]
REMAPPED_ARM = ["l_shoulder_yaw", "l_shoulder_pitch", "l_shoulder_roll", "l_elbow"]
REMAPPED = {
    "limbs": ["left_arm", "right_leg"],
    "joints.left_arm": REMAPPED_ARM,
    "max_batch_size": 50,
    "simulate.exploration.enabled": False,
}


def pose_state(poses: dict[str, np.ndarray], extra: dict[str, float] | None = None) -> JointState:
    """A JointState of the given limbs under their default names, plus extra joints."""
    names = [name for limb in poses for name in LIMBS[limb].dof_names] + list(extra or {})
    values = np.concatenate([*poses.values(), list((extra or {}).values())])
    return JointState(name=names, position=values.tolist())


# ---------------------------------------------------------------------------------------------------------
# Fixtures.


@pytest.fixture(scope="module")
def models(networks):
    return {limb: load_limb_model(limb, networks) for limb in LIMBS}


@pytest.fixture(scope="module")
def node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks) as process:
        yield process


@pytest.fixture(scope="module")
def remapped_node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks, parameters=REMAPPED, namespace="/remapped") as process:
        yield process



@pytest.fixture(scope="module")
def client(ros, node) -> Iterator[LimitsClient]:
    with connected_client("test_node_client") as client:
        yield client


@pytest.fixture(scope="module")
def remapped_client(ros, remapped_node) -> Iterator[LimitsClient]:
    with connected_client("test_node_remapped_client", "/remapped/human_limits") as client:
        yield client


@pytest.fixture(scope="module")
def joint_states(client) -> Recorder:
    """Deep enough that a busy test process loses none (DDS keeps them while the executor is late)."""
    return Recorder(client.node, JointState, "/joint_states", depth=1000)


def assert_still_answering(client: LimitsClient) -> None:
    state = pose_state({"left_arm": np.array(ARM.neutral)})
    assert client.call("check_pose", CheckPose.Request(state=state)).success


# ---------------------------------------------------------------------------------------------------------
# Start.


def test_a_start_compiles_nothing_answers_and_ticks_on_time(ros, domain, networks):
    """scripts/setup.sh compiled the numba kernels (human_limits_ros.precompile): a start loads them all from
    numba's cache, so the node answers at once (test_colcon checks the same of a fresh colcon install), and
    the simulation loads every kernel of a step before its first tick, so that its first seconds skip none
    (loaded in the first ticks, they stalled them 0.2 s). How long the start takes, beside a bare rclpy
    node's, is measured by human-limits-bench (docs/packaging.md)."""
    client = LimitsClient("/first_start/human_limits", client_name="test_node_first_start_client")
    diagnostics = Recorder(client.node, DiagnosticArray, "/diagnostics")
    process = NodeProcess(domain, {"network_directory": str(networks)}, namespace="/first_start",
                          environment=dict(os.environ, NUMBA_DEBUG_CACHE="1"))  # fmt: skip
    try:
        answer, _ = first_answer(process, client)
        assert answer.success, answer.message
        assert process.compiled_kernels() == [], "compiled at start; after editing the sources: make setup"
        time.sleep(2.0)  # the exploration presses the limbs against their limits within these seconds
        _, status = arm_diagnostics(diagnostics, node="/first_start/human_limits")
        values = {value.key: value.value for value in status.values}
        # The first answer loads no kernel: the start loaded them (LimbModel.load_kernels); loaded in the first
        # requests, their CPU burst once starved the first ticks of the simulation process (23 ticks skipped).
        late = [line for line in process.lines[first_serving_line(process):] if "[cache] data loaded from" in line]
        assert late == [], late
        assert values["skipped_ticks"] == "0", values
    finally:
        client.close()
        assert process.stop() == 0, process.output()


def first_serving_line(process: NodeProcess) -> int:
    """The index of the node's first "serving" log line in its output."""
    return next(index for index, line in enumerate(process.lines) if READY_LINE.search(line))


# ---------------------------------------------------------------------------------------------------------
# Configuration.


def test_parameters_are_described(client):
    names = [spec.name for spec in PARAMETERS]
    described = call_service(client, DescribeParameters, "describe_parameters", DescribeParameters.Request(names=names))
    for descriptor in described.descriptors:
        assert descriptor.description, descriptor.name
    assert {d.name for d in described.descriptors if d.read_only} >= {"limbs", "network_directory", "simulate.dt"}


def test_parameter_clients_see_the_ranges(client):
    """DescribeParameters: each range as the descriptor's closed range, its words as additional_constraints."""
    request = DescribeParameters.Request(names=[spec.name for spec in PARAMETERS])
    answer = call_service(client, DescribeParameters, "describe_parameters", request)
    described = {descriptor.name: descriptor for descriptor in answer.descriptors}
    for spec in PARAMETERS:
        assert described[spec.name].additional_constraints == spec.needs, spec.name
        assert bool(described[spec.name].floating_point_range or described[spec.name].integer_range) == bool(
            spec.values
        ), spec.name
    margin = described["simulate.margin"].floating_point_range[0]
    assert (margin.from_value, margin.to_value, margin.step) == pytest.approx((-0.0873, 0.5236, 0.0), abs=1e-4)
    restarts = described["ik.restarts"].integer_range[0]
    assert (restarts.from_value, restarts.to_value, restarts.step) == (1, 64, 1)
    assert described["simulate.dt"].floating_point_range[0].to_value == 0.01
    assert described["simulate.dt"].read_only and described["simulate.dt"].type == Parameter.Type.DOUBLE.value
    assert described["ik.tolerance"].floating_point_range[0].to_value == sys.float_info.max


@pytest.mark.parametrize(
    ("values", "reason"),
    [
        ({"simulate.margin": 0.7},
         "parameter simulate.margin: must be in [-0.08726646259971647, 0.5235987755982988] rad, got 0.7"),
        ({"max_batch_size": 0}, "parameter max_batch_size: must be an integer >= 1"),
        ({"simulate.publish_rate": 0.0}, "parameter simulate.publish_rate: must be in [1, 1000] Hz"),
        ({"joints.left_arm": list(LIMBS["right_arm"].dof_names)}, "used twice: right_shoulder_z"),
        ({"simulate.max_effort": 0.0}, "parameter simulate.max_effort: must be > 0 and finite, got 0.0"),  # open end
        ({"ik.restarts": 65}, "parameter ik.restarts: must be an integer in [1, 64], got 65"),
        ({"ik.bone_lengths.left_leg": [0.4, -0.4, 0.2]},
         "ik.bone_lengths.left_leg: must be 3 numbers, each > 0 and finite"),
        ({"simulate.initial_positions.left_arm": [0.0, 0.0, 2.0, 0.5]}, "outside the training box in left_shoul"),
        ({"simulate.exploration.amplitude.left_arm": [1.0, -1.0, 1.0, 1.0]}, "must be 4 numbers, each >= 0 and"),
        ({"simulate.max_effort": math.inf}, "parameter simulate.max_effort: must be > 0 and finite, got inf"),
        ({"simulate.margin": "high"}, "Wrong parameter type"),
        ({"limbs": ["left_arm"]}, "read-only"),
    ],
)
def test_bad_runtime_parameters_are_refused_with_a_reason(client, values, reason):
    """Refused with the reason, and read back the old value stays in force."""
    before = {name: get_parameter(client, name) for name in values}
    (result,) = set_parameters(client, values)
    assert not result.successful
    assert reason in result.reason
    assert {name: get_parameter(client, name) for name in values} == before
    assert_still_answering(client)


def test_joint_names_renamed_at_run_time_are_used_in_and_out(client, joint_states, models, rng):
    """joints.left_arm changed over DDS: check_pose takes the new names (and no longer the old ones), and the
    simulator publishes them."""
    renamed = [f"arm_{index}" for index in range(ARM.n_dof)]
    assert set_parameters(client, {"joints.left_arm": renamed})[0].successful
    try:
        q = ARM.sample_box(1, rng)[0]
        answer = client.call("check_pose", CheckPose.Request(state=JointState(name=renamed, position=q.tolist())))
        assert answer.success, answer.message
        assert answer.limbs[0].value == pytest.approx(models["left_arm"].value(q[None])[0], abs=1e-12)
        old_names = client.call("check_pose", CheckPose.Request(state=pose_state({"left_arm": q})))
        assert not old_names.success and "no joints of a served limb" in old_names.message
        state = joint_states.wait_for(lambda message: list(message.name) == renamed, timeout=5.0)
        assert state is not None, "joint_states never used the new names"
    finally:
        assert set_parameters(client, {"joints.left_arm": list(ARM.dof_names)})[0].successful


def test_runtime_parameter_change_takes_effect(client):
    assert set_parameters(client, {"max_batch_size": 10})[0].successful
    try:
        request = CheckBatch.Request(limb="left_arm", positions=float_array(np.tile(ARM.neutral, 11)))
        answer = client.call("check_batch", request)
        assert not answer.success and "batch of 11 poses exceeds max_batch_size = 10" in answer.message
    finally:
        assert set_parameters(client, {"max_batch_size": 100_000})[0].successful


@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        ({"network_directory": "/nonexistent"}, "no network for left_arm: /nonexistent/left_arm.json not found"),
        ({"simulate.dt": 0.5}, "parameter simulate.dt: must be in [0.0001, 0.01] s, got 0.5"),
        ({"simulate.dt": 1}, "expecting type 'DOUBLE'"),
        ({"simulate.limbs": ["left_leg"], "limbs": ["left_arm"]}, "simulate.limbs: left_leg not among the served"),
        # a leg's C reaches about 0.47 rad: held at 0.45 rad (+ 3° of clearance) the leg would chase nothing
        ({"simulate.limbs": ["left_leg"], "limbs": ["left_leg"], "simulate.margin": 0.45},
         "parameter simulate.margin: left_leg: margin 0.4500 rad (25.8°) is beyond what the network reaches"),
        ("corrupt", "does not match its model card"),
    ],
)
def test_bad_start_exits_with_one_clear_line(networks, tmp_path, parameters, message):
    if parameters == "corrupt":
        corrupt = copy_networks(tmp_path / "networks")
        weights = corrupt / "left_arm.npz"
        data = bytearray(weights.read_bytes())
        data[len(data) // 2] ^= 0xFF
        weights.write_bytes(bytes(data))
        parameters = {"network_directory": str(corrupt)}
    lines = start_failure({"network_directory": str(networks), **parameters})  # exit status 1, no traceback
    assert len(lines) == 1 and lines[0].startswith("human_limits: cannot start: "), lines
    assert message in lines[0]


# ---------------------------------------------------------------------------------------------------------
# Services against the library.


def test_check_pose_matches_the_library(client, models, rng):
    poses = {limb: LIMBS[limb].sample_box(1, rng)[0] for limb in ("right_leg", "left_arm", "left_leg", "right_arm")}
    state = pose_state(poses, extra={"head_pan": 0.3, "gripper": math.nan})
    order = rng.permutation(len(state.name))
    state = JointState(name=[state.name[i] for i in order], position=[state.position[i] for i in order])
    answer = client.call("check_pose", CheckPose.Request(state=state, with_gradient=True))
    assert answer.success, answer.message
    assert [check.limb for check in answer.limbs] == list(LIMBS)
    for check in answer.limbs:
        model, q = models[check.limb], poses[check.limb]
        value, gradient = model.evaluate(q[None])
        assert list(check.joint_names) == list(LIMBS[check.limb].dof_names)
        np.testing.assert_array_equal(check.positions, q)
        assert check.value == pytest.approx(value[0], abs=1e-12)
        np.testing.assert_allclose(check.gradient, gradient[0], atol=1e-12)
        assert check.in_box and check.valid == (value[0] > 0)
    assert answer.valid == all(check.valid for check in answer.limbs)


def test_check_pose_outside_the_box_is_an_answer_not_an_error(client, models):
    q = np.array([0.1, 0.2, 2.0, 0.5])  # left_shoulder_y beyond its pi/3
    answer = client.call("check_pose", CheckPose.Request(state=pose_state({"left_arm": q})))
    assert answer.success and not answer.valid
    (check,) = answer.limbs
    assert not check.in_box and not check.valid and len(check.gradient) == 0
    assert check.value == pytest.approx(models["left_arm"].value(q[None])[0], abs=1e-6)  # float32 layers
    assert "outside the box" in answer.message


@pytest.mark.parametrize("with_gradient", [True, False])
def test_check_batch_matches_the_library(client, models, rng, with_gradient):
    spec = LIMBS["left_leg"]
    poses = spec.sample_box(300, rng)
    poses[::7, 2] = spec.upper[2] + 0.1  # some outside the box
    answer = client.call("check_batch", CheckBatch.Request(limb="left_leg", positions=float_array(poses),
                                                           with_gradient=with_gradient))  # fmt: skip
    assert answer.success, answer.message
    value, gradient = models["left_leg"].evaluate(poses)
    assert list(answer.joint_names) == list(spec.dof_names)
    np.testing.assert_allclose(answer.values, value, atol=1e-12)
    np.testing.assert_array_equal(answer.in_box, spec.in_box(poses))
    np.testing.assert_array_equal(answer.valid, spec.in_box(poses) & (value > 0))
    if with_gradient:
        np.testing.assert_allclose(np.reshape(answer.gradients, poses.shape), gradient, atol=1e-12)
    else:
        assert len(answer.gradients) == 0


def test_project_pose_matches_the_library_and_keeps_the_rest(client, models, rng):
    arm, leg = models["left_arm"], models["right_leg"]
    candidates = arm.spec.sample_box(500, rng)
    invalid = candidates[arm.value(candidates) < -0.1][0]
    candidates = leg.spec.sample_box(500, rng)
    valid = candidates[leg.value(candidates) > 0.1][0]
    state = pose_state({"left_arm": invalid, "right_leg": valid}, extra={"head_pan": 0.3})
    state.velocity = [0.5] * len(state.name)
    margin = np.radians(3.0)
    answer = client.call("project_pose", ProjectPose.Request(state=state, margin=[margin]))
    expected = project_to_valid(arm, invalid[None], margin)
    assert answer.success == bool(expected.success[0]), answer.message
    projected = dict(zip(answer.projected.name, answer.projected.position, strict=True))
    np.testing.assert_allclose([projected[name] for name in ARM.dof_names], expected.positions[0], atol=1e-12)
    np.testing.assert_array_equal([projected[name] for name in leg.spec.dof_names], valid)  # valid: unchanged
    assert projected["head_pan"] == 0.3 and list(answer.projected.velocity) == list(state.velocity)
    assert answer.distance == pytest.approx(expected.distance[0], abs=1e-12)
    assert all(check.value >= margin for check in answer.limbs)


def test_project_pose_defaults_to_each_limbs_safety_margin(client, models, rng):
    arm, leg = models["left_arm"], models["right_leg"]
    poses = {"left_arm": arm.spec.sample_box(500, rng), "right_leg": leg.spec.sample_box(500, rng)}
    invalid = {limb: q[models[limb].value(q) < 0][0] for limb, q in poses.items()}
    answer = client.call("project_pose", ProjectPose.Request(state=pose_state(invalid)))
    assert answer.success, answer.message
    for check in answer.limbs:
        assert check.safety_margin == pytest.approx(models[check.limb].safety_margin)
        assert check.safe and check.value >= check.safety_margin - 1e-6
        expected = project_to_valid(models[check.limb], invalid[check.limb][None], models[check.limb].safety_margin)
        np.testing.assert_allclose(check.positions, expected.positions[0], atol=1e-12)


def test_solve_ik_matches_the_library(client, models, rng):
    model = models["left_arm"]
    candidates = model.spec.sample_box(500, rng)
    reachable = candidates[model.value(candidates) > 0.1][:1]
    target = model.end_point(reachable, jacobian=False)[0][0]
    request = SolveIK.Request(limb="left_arm", target=Point(x=target[0], y=target[1], z=target[2]), enforce_limits=True)
    answer = client.call("solve_ik", request, timeout=30.0)
    expected = solve_ik(model, target[None])
    np.testing.assert_allclose(answer.positions, expected.positions[0], atol=1e-9)
    assert answer.reach_error == pytest.approx(expected.reach_error[0], abs=1e-9)
    assert answer.margin == pytest.approx(model.safety_margin)  # the default: the limb's safety margin
    assert answer.valid and answer.value >= model.safety_margin - 1e-6
    assert answer.success == (answer.reach_error <= 0.01), answer.message


def test_solve_ik_from_an_initial_pose_and_box_only(client, models):
    """Box only, the margin is not used: one beyond what the leg's network reaches is no reason to refuse."""
    model, start = models["left_leg"], np.array([0.1, 0.2, 0.0, 0.5, 0.0, 0.0])
    request = SolveIK.Request(limb="left_leg", target=Point(x=0.0, y=-0.7, z=-0.3), initial_positions=start.tolist(),
                              enforce_limits=False, margin=[0.5])  # fmt: skip
    answer = client.call("solve_ik", request, timeout=30.0)
    expected = solve_ik(model, np.array([[0.0, -0.7, -0.3]]), start[None], enforce_limits=False)
    assert answer.success, answer.message
    np.testing.assert_allclose(answer.positions, expected.positions[0], atol=1e-9)
    assert answer.valid == bool(expected.valid[0]) and answer.margin == 0.0


def test_unreachable_target_is_approached_by_a_valid_pose(client):
    request = SolveIK.Request(limb="left_arm", target=Point(x=0.0, y=-0.2, z=5.0), enforce_limits=True)
    answer = client.call("solve_ik", request, timeout=30.0)
    assert not answer.success and answer.valid and answer.reach_error > 4.0
    assert "target not reached" in answer.message


NAN = math.nan
BAD_REQUESTS = {
    "empty state": ("check_pose", CheckPose.Request(), "empty joint state"),
    "lengths": ("check_pose", CheckPose.Request(state=JointState(name=list(ARM.dof_names), position=[0.1] * 3)),
                "4 joint names but 3 positions"),
    "duplicates": ("check_pose", CheckPose.Request(state=JointState(name=[*ARM.dof_names, "left_elbow"],
                                                                    position=[0.1] * 5)),
                   "duplicate joint names: left_elbow"),
    "nan": ("check_pose", CheckPose.Request(state=JointState(name=list(ARM.dof_names), position=[0.1, NAN, 0, 1])),
            "left_arm: positions not finite: left_shoulder_x = nan"),
    "inf": ("check_pose", CheckPose.Request(state=JointState(name=list(ARM.dof_names),
                                                             position=[0.1, 0.1, 0, math.inf])),
            "left_arm: positions not finite: left_elbow = inf"),
    "partial limb": ("check_pose", CheckPose.Request(state=JointState(name=list(ARM.dof_names[:3]),
                                                                      position=[0.1] * 3)),
                     "left_arm: joints only partly present, missing left_elbow"),
    "no limb": ("check_pose", CheckPose.Request(state=JointState(name=["head_pan"], position=[0.1])),
                "no joints of a served limb"),
    "unknown limb": ("check_batch", CheckBatch.Request(limb="left_wing", positions=[0.1] * 4), "unknown limb"),
    "batch length": ("check_batch", CheckBatch.Request(limb="left_arm", positions=[0.1] * 7),
                     "positions must hold N x 4 values (N >= 1, row-major), got 7"),
    "empty batch": ("check_batch", CheckBatch.Request(limb="left_arm"), "got 0"),
    "batch nan": ("check_batch", CheckBatch.Request(limb="left_arm", positions=[0.1] * 4 + [0.1, 0.1, 0.1, NAN]),
                  "hold NaN or inf (first: pose 1, left_elbow = NaN)"),
    "margin": ("project_pose", ProjectPose.Request(state=pose_state({"left_arm": ARM.neutral}), margin=[0.6]),
               "margin must be a finite number of radians in [-0.08726646259971647, 0.5235987755982988] "
               "([-5°, 30°]), got 0.6"),
    "margin nan": ("project_pose", ProjectPose.Request(state=pose_state({"left_arm": ARM.neutral}), margin=[NAN]),
                   "margin must be a finite number of radians in [-0.08726646259971647, 0.5235987755982988] "
               "([-5°, 30°]), got nan"),
    "margin negative": ("solve_ik", SolveIK.Request(limb="left_arm", enforce_limits=True, margin=[-1.0]),
                        "margin must be a finite number of radians"),
    "margin beyond reach": ("project_pose", ProjectPose.Request(state=pose_state({"left_leg": LEG.neutral}),
                                                                margin=[0.5]),
                            "left_leg: margin 0.5000 rad (28.6°) is beyond what the network reaches"),
    "ik margin beyond reach": ("solve_ik", SolveIK.Request(limb="left_leg", enforce_limits=True, margin=[0.5]),
                               "left_leg: margin 0.5000 rad (28.6°) is beyond what the network reaches"),
    "project partial": ("project_pose", ProjectPose.Request(state=JointState(name=["left_elbow"], position=[0.1])),
                        "left_arm: joints only partly present"),
    "project velocity": ("project_pose", ProjectPose.Request(state=JointState(
                             name=list(ARM.dof_names), position=ARM.neutral.tolist(), velocity=[0.1])),
                         "state.velocity must be empty or hold one value per name (4), got 1"),
    "project effort": ("project_pose", ProjectPose.Request(state=JointState(
                           name=list(ARM.dof_names), position=ARM.neutral.tolist(), effort=[0.0] * 5)),
                       "state.effort must be empty or hold one value per name (4), got 5"),
    "ik limb": ("solve_ik", SolveIK.Request(limb=""), "unknown limb ''"),
    "ik initial": ("solve_ik", SolveIK.Request(limb="left_arm", initial_positions=[0.1] * 3),
                   "initial_positions must hold 4 values (left_shoulder_z, left_shoulder_x"),
    "ik target": ("solve_ik", SolveIK.Request(limb="left_arm", target=Point(x=NAN)), "target must be finite"),
    "ik initial nan": ("solve_ik", SolveIK.Request(limb="left_arm", initial_positions=[0.1, 0.1, NAN, 0.1]),
                       "left_arm: initial_positions not finite: left_shoulder_y = nan"),
}  # fmt: skip


def test_an_unexpected_error_in_a_service_is_answered_as_an_internal_error_and_logged(capfd):
    """The wrapper every service callback runs in, around a handler that fails as no input should make it: the
    answer says so and the traceback goes to rclpy's logger (which takes no ``exc_info``: a TypeError once took
    the node down instead)."""

    class Caller:  # what the wrapper reads of the node: its settings and its logger
        settings = None

        def get_logger(self):
            return rclpy.logging.get_logger("human_limits_test")

    @answers_bad_input
    def broken(node, settings, request, response):
        raise IndexError("index 0 is out of bounds for axis 0 with size 0")

    answer = broken(Caller(), Trigger.Request(), Trigger.Response())
    assert not answer.success
    assert answer.message == "internal error: IndexError: index 0 is out of bounds for axis 0 with size 0"
    logged = capfd.readouterr().err
    assert "broken failed on a request" in logged and 'raise IndexError("index 0' in logged


@pytest.mark.parametrize("case", list(BAD_REQUESTS))
def test_bad_input_is_refused_by_name_and_the_node_keeps_serving(client, case):
    service, request, message = BAD_REQUESTS[case]
    answer = client.call(service, request)
    assert not answer.success
    assert message in answer.message
    assert_still_answering(client)


# ---------------------------------------------------------------------------------------------------------
# Joint-name remapping.


def test_remapped_names_are_used_in_and_out(remapped_client, models, rng):
    q = ARM.sample_box(1, rng)[0]
    state = JointState(name=REMAPPED_ARM, position=q.tolist())
    answer = remapped_client.call("check_pose", CheckPose.Request(state=state, with_gradient=True))
    assert answer.success, answer.message
    (check,) = answer.limbs
    assert list(check.joint_names) == REMAPPED_ARM
    assert check.value == pytest.approx(models["left_arm"].value(q[None])[0], abs=1e-6)  # float32 layers
    default_names = remapped_client.call("check_pose", CheckPose.Request(state=pose_state({"left_arm": q})))
    assert not default_names.success and "no joints of a served limb (left_arm, right_leg)" in default_names.message
    batch = remapped_client.call("check_batch", CheckBatch.Request(limb="left_arm", positions=q.tolist()))
    assert list(batch.joint_names) == REMAPPED_ARM


def test_unserved_limb_is_refused(remapped_client):
    answer = remapped_client.call("check_batch", CheckBatch.Request(limb="left_leg", positions=[0.0] * 6))
    assert not answer.success
    assert "limb 'left_leg' is not served; served: left_arm, right_leg" in answer.message


def test_remapped_simulation_publishes_the_remapped_names(remapped_client):
    message = Recorder(remapped_client.node, JointState, "/remapped/joint_states").next()
    assert list(message.name) == REMAPPED_ARM


# ---------------------------------------------------------------------------------------------------------
# The simulator.


PERIOD_NS = round(1e9 / PARAMETERS_BY_NAME["simulate.publish_rate"].default)


def test_joint_states_are_stamped_on_the_publish_grid(client, joint_states):
    """Whole periods apart, and every tick missing one the simulator counted as skipped (a stall beyond
    MAX_CATCH_UP: never published), none lost on the way. A fixed 1 % let one stall of 0.1 s fail it."""
    diagnostics = Recorder(client.node, DiagnosticArray, "/diagnostics")
    try:
        since = stamp_ns(arm_diagnostics(diagnostics)[0].header.stamp)  # the window starts after a diagnostics
        arrived = joint_states.during(2.0)
        for _, message in arrived:
            assert list(message.name) == list(ARM.dof_names)
            assert len(message.position) == len(message.velocity) == len(message.effort) == 4
            assert np.all(np.isfinite(message.position))
        missing, ticks, skipped = grid_after(arrived, diagnostics, since, PERIOD_NS)
        assert ticks > 0 and missing <= skipped, (missing, ticks, skipped)
    finally:
        diagnostics.close()


def test_services_answer_while_the_simulation_steps(client, joint_states, rng):
    """A long batch holds up neither joint_states nor a CheckPose: callback groups, threads."""
    poses = LIMBS["left_leg"].sample_box(50_000, rng)
    batch = CheckBatch.Request(limb="left_leg", positions=float_array(poses), with_gradient=True)
    answers = []
    worker = threading.Thread(target=lambda: answers.append(client.call("check_batch", batch, timeout=60.0)))
    diagnostics = Recorder(client.node, DiagnosticArray, "/diagnostics")
    since = stamp_ns(arm_diagnostics(diagnostics)[0].header.stamp)  # the window starts after a diagnostics
    joint_states.next()  # subscribed and receiving
    published_before = len(joint_states.messages)
    # The check goes through a client of its own: on the batch's client its answer would wait in the same
    # single-threaded executor as the batch's (2.8 MB to deserialise); once, under load, both came back together.
    with connected_client("test_node_check_beside_a_batch") as checker:
        started = time.monotonic()
        worker.start()
        time.sleep(0.1)  # the batch is being evaluated in the node
        check = checker.call("check_pose", CheckPose.Request(state=pose_state({"left_arm": np.array(ARM.neutral)})))
        batch_pending = not answers  # read the moment the check returned: the order, not a margin, is the claim
        checked = time.monotonic()
        worker.join(60.0)
        finished = time.monotonic()
    assert check.success and answers and answers[0].success
    assert batch_pending, f"check_pose waited for the batch (answered {checked - started:.3f} s in, batch "\
                          f"{finished - started:.3f} s)"
    # Delivery may lag (this process deserialises the batch's answer meanwhile): wait for the stamps to span
    # the batch's time, then require them on the grid without gaps.
    first = stamp_ns(joint_states.messages[published_before][1].header.stamp)
    span = int(0.9 * (finished - started) * 1e9)
    assert joint_states.wait_for(lambda message: stamp_ns(message.header.stamp) - first >= span), "joint_states stopped"
    try:  # every tick missing is one the simulator skipped (counted): none lost
        missing, ticks, skipped = grid_after(joint_states.messages[published_before:], diagnostics, since, PERIOD_NS)
    finally:
        diagnostics.close()
    assert ticks * PERIOD_NS * 1e-9 >= 0.9 * (finished - started) and missing <= skipped, (missing, ticks, skipped)


def pose_when_published(joint_states: Recorder, message) -> np.ndarray:
    """The arm's pose in the tick that published ``message`` (markers, diagnostics): the simulation publishes
    joint_states first, stamped with the tick's due time, then the others at the same pose, stamped later."""
    stamp = stamp_ns(message.header.stamp)
    # The tick's joint_states have arrived once a later one has (one topic's messages arrive in order); a fixed
    # 0.1 s was not always enough: this process takes the topics in turn, and it lagged them by up to 80 ms
    # under a CPU quota (by seconds with a MarkerArray subscription left behind by each earlier test).
    assert joint_states.wait_for(lambda state: stamp_ns(state.header.stamp) > stamp), "no joint_states after it"
    before = [state for _, state in joint_states.messages if stamp_ns(state.header.stamp) <= stamp]
    assert before, "no joint_states before the message"
    return np.array(max(before, key=lambda state: stamp_ns(state.header.stamp)).position)


def arm_diagnostics(diagnostics: Recorder, timeout: float = 3.0,
                    node: str = "/human_limits") -> tuple[DiagnosticArray, DiagnosticStatus]:  # fmt: skip
    """The next /diagnostics message with ``node``'s left arm, and its status (the other nodes' go there too)."""
    deadline = time.monotonic() + timeout
    while True:
        message = diagnostics.next(timeout=max(0.0, deadline - time.monotonic()))
        status = next((s for s in message.status if s.name == f"{node}: left_arm"), None)
        if status is not None:
            return message, status


def label_value(label: Marker) -> float:
    """C in radians from the label ``left_arm C = -0.6°``."""
    return math.radians(float(label.text.rsplit("=", 1)[1].rstrip("°")))


@pytest.fixture
def held_arm(client, joint_states) -> Iterator[Callable[..., None]]:
    """A function that puts the arm at rest in a pose (exploration off, ~/reset to it) with the learned limits on
    or off at a margin; afterwards the defaults come back."""

    def hold(pose: Sequence[float], enforce: bool, margin: float = 0.0) -> None:
        results = set_parameters(client, {"simulate.exploration.enabled": False, "simulate.margin": margin,
                                          "simulate.enforce_learned_limits": enforce,
                                          "simulate.initial_positions.left_arm": [float(x) for x in pose]})
        assert all(result.successful for result in results), results
        assert call_service(client, Trigger, "reset", Trigger.Request()).success
        time.sleep(1.0)  # settled: gravity against the box or the learned limit

    yield hold
    defaults = ("simulate.exploration.enabled", "simulate.margin", "simulate.enforce_learned_limits",
                "simulate.initial_positions.left_arm")  # fmt: skip
    assert all(result.successful for result in set_parameters(client, {name: PARAMETERS_BY_NAME[name].default
                                                                       for name in defaults}))  # fmt: skip
    assert call_service(client, Trigger, "reset", Trigger.Request()).success


SIM_DT = PARAMETERS_BY_NAME["simulate.dt"].default
STRAIGHT_HANGING_TWISTED = (0.0, 0.0, -2.0, 0.0)  # at rest under gravity (on the elbow's box face); C = -0.55°
HELD_MARGIN = math.radians(2.0)


@pytest.mark.parametrize("enforce", [False, True], ids=["box-only-invalid", "held-at-a-margin"])
def test_markers_and_diagnostics_report_the_published_pose(client, models, joint_states, held_arm, enforce):
    """The arm at rest where the network calls it invalid (box limits only), or held by the learned limit at a
    margin (2°) from neutral: markers and diagnostics report C of the pose of their tick, as the model
    computes it; red and WARN when invalid, green and OK when valid; the counters are what they must be."""
    pose, margin = (STRAIGHT_HANGING_TWISTED, 0.0) if not enforce else (ARM.neutral, HELD_MARGIN)
    held_arm(pose, enforce, margin)
    recorder = Recorder(client.node, MarkerArray, "/human_limits/markers")
    try:
        markers = recorder.next().markers
    finally:
        recorder.close()
    strip = next(marker for marker in markers if marker.type == Marker.LINE_STRIP)
    label = next(marker for marker in markers if marker.type == Marker.TEXT_VIEW_FACING)
    value = float(models["left_arm"].evaluate(pose_when_published(joint_states, label)[None], gradient=False)[0][0])
    assert label_value(label) == pytest.approx(value, abs=math.radians(0.06))  # the label rounds to 0.1°
    assert strip.ns == "left_arm" and strip.header.frame_id == "human_limits_body"
    points = np.array([[p.x, p.y, p.z] for p in strip.points])
    np.testing.assert_allclose(points[0], ARM.root, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(np.diff(points, axis=0), axis=1), ARM.segment_lengths, atol=1e-6)
    red, green = (strip.color.r, strip.color.g) if not enforce else (strip.color.g, strip.color.r)
    assert red > 0.5 > green, strip.color  # invalid red, valid green
    assert label.color == strip.color

    diagnostics = Recorder(client.node, DiagnosticArray, "/diagnostics")
    try:
        ours = [arm_diagnostics(diagnostics) for _ in range(2)]
    finally:
        diagnostics.close()
    (first, _), (second, _) = ours
    values = [{item.key: item.value for item in status.values} | {"level": status.level} for _, status in ours]
    published = [pose_when_published(joint_states, message) for message, _ in ours]
    for fields, pose_then in zip(values, published, strict=True):
        value = float(models["left_arm"].evaluate(pose_then[None], gradient=False)[0][0])
        assert float(fields["C"]) == pytest.approx(value, abs=2e-6)
        assert float(fields["C_deg"]) == pytest.approx(np.degrees(float(fields["C"])), abs=1e-3)
        assert fields["valid"] == str(value > 0.0) == str(enforce)
        assert fields["level"] == (DiagnosticStatus.OK if enforce else DiagnosticStatus.WARN)
        assert float(fields["margin"]) == pytest.approx(margin, abs=1e-6)
        assert fields["enforce_learned_limits"] == str(enforce)
        assert int(fields["steps"]) == pytest.approx(float(fields["sim_time"]) / SIM_DT, abs=1.0)
        assert fields["divergences"] == "0"
        if enforce:
            assert value >= margin - math.radians(0.5)  # held at the margin, to the simulator's tolerance
        else:
            assert fields["violations"] == fields["activations"] == "0"  # no enforced step at all
    # Simulated time keeps up: the steps taken, and those skipped in a stall beyond MAX_CATCH_UP (counted), span the
    # time between the two ticks. Each message is stamped when published, its tick's steps reach the tick's due
    # time, up to MAX_CATCH_UP and a period before: the two differ by up to that much (a fixed 0.05 s failed 5
    # of 39 pairs under a CPU quota, 56-75 ms, nothing skipped).
    stepped, lagged = ((int(values[1][key]) - int(values[0][key])) * SIM_DT for key in ("steps", "lagged_steps"))
    elapsed = (stamp_ns(second.header.stamp) - stamp_ns(first.header.stamp)) * 1e-9
    assert stepped + lagged == pytest.approx(elapsed, abs=MAX_CATCH_UP + PERIOD_NS * 1e-9)


@pytest.fixture
def quiet_arm(client, joint_states) -> Iterator[Recorder]:
    """Exploration off and the arm reset: only effort commands and gravity move it."""
    assert set_parameters(client, {"simulate.exploration.enabled": False})[0].successful
    assert call_service(client, Trigger, "reset", Trigger.Request()).success
    yield joint_states
    assert set_parameters(client, {"simulate.exploration.enabled": True})[0].successful


def command(publisher, names, efforts) -> None:
    publisher.publish(JointState(name=list(names), effort=[float(x) for x in efforts]))


@pytest.fixture
def effort_publisher(client):
    publisher = client.node.create_publisher(JointState, "/human_limits/effort_command", 10)
    assert poll(publisher.get_subscription_count, 5.0), "the node does not subscribe to ~/effort_command"
    yield publisher
    client.node.destroy_publisher(publisher)


def fresh_elbow(topic: Recorder) -> float:
    """The elbow in a state made after this moment (``next`` may hand over one that waited in this process)."""
    return topic.stamped_after(time.time()).position[3]


def test_effort_command_moves_the_limb_and_bad_commands_do_not(client, node, quiet_arm, effort_publisher):
    time.sleep(0.3)
    resting = fresh_elbow(quiet_arm)
    command(effort_publisher, ARM.dof_names, [0.0, 0.0, 0.0, 6.0])  # flex the elbow, well above gravity
    time.sleep(0.6)
    flexed = fresh_elbow(quiet_arm)
    assert flexed > resting + 0.3
    bad = [
        (ARM.dof_names, [0.0, 0.0, 0.0], "4 joint names but 3 efforts"),
        (ARM.dof_names, [0.0, 0.0, math.nan, 0.0], "efforts not finite: left_shoulder_y = nan"),
        (ARM.dof_names[:2], [0.0, 0.0], "joints only partly present"),
        (["head_pan"], [1.0], "no joints of a simulated limb (left_arm)"),
        (LIMBS["right_arm"].dof_names, [0.0] * 4, "no joints of a simulated limb (left_arm)"),  # served, not simulated
        ((*ARM.dof_names, "left_elbow"), [0.0] * 5, "duplicate joint names"),
        (ARM.dof_names, [0.0, 0.0, 0.0, -1e6], "beyond simulate.max_effort = 200 N m"),
    ]
    for names, efforts, expected in bad:
        lines = len(node.lines)
        command(effort_publisher, names, efforts)
        assert node.wait_for_line(f"effort_command rejected: .*{re.escape(expected)}", 5.0, start=lines), expected
        time.sleep(1.05)  # the warning is throttled to one a second from the one logged
    assert fresh_elbow(quiet_arm) > resting + 0.3  # the +6 N m command still holds the elbow flexed
    sent = time.time()
    command(effort_publisher, ARM.dof_names, [0.0, 0.0, 0.0, -6.0])
    after = round((sent + STAMP_GUARD) * 1e9)
    extended = quiet_arm.wait_for(lambda state: stamp_ns(state.header.stamp) > after
                                  and state.position[3] < flexed - 0.3, timeout=5.0)  # fmt: skip
    assert extended is not None, "the -6 N m command did not extend the elbow"


def test_reset_returns_to_the_initial_pose(client, models, quiet_arm, effort_publisher):
    command(effort_publisher, ARM.dof_names, [0.0, 0.0, 0.0, 6.0])
    time.sleep(0.5)
    requested = time.time()
    answer = call_service(client, Trigger, "reset", Trigger.Request())
    answered = time.time()
    assert answer.success and "left_arm" in answer.message
    # The first state taken after the answer (one taken before the reset may still be in flight: it failed a clean
    # clone once, the elbow 2.6 rad off). Gravity moves the arm from the moment of the reset, and a busy tick loop
    # catches up to MAX_CATCH_UP s in one tick (CI once saw the elbow 0.054 rad down): the state must lie on the
    # arm's fall from its initial pose at rest, the +6 N m command gone, at some moment up to its stamp.
    state = quiet_arm.stamped_after(answered)
    since_request = stamp_ns(state.header.stamp) * 1e-9 - requested
    fall = falling_limb(client, models[ARM.name], since_request + MAX_CATCH_UP + 0.02)
    assert off_the_fall(state.position, fall) < 0.01, f"{state.position} on no pose of the fall"


def test_set_enforcement_switches_the_learned_limits(client):
    topic = Recorder(client.node, DiagnosticArray, "/diagnostics")
    try:
        answer = call_service(client, SetBool, "set_enforcement", SetBool.Request(data=False))
        assert answer.success and "box limits only" in answer.message
        assert get_parameter(client, "simulate.enforce_learned_limits") is False
        for _ in range(3):  # diagnostics come at 1 Hz; one may have left before the switch
            _, status = arm_diagnostics(topic)
            if {item.key: item.value for item in status.values}["enforce_learned_limits"] == "False":
                break
        else:
            pytest.fail("diagnostics still report the learned limits enforced")
    finally:
        assert call_service(client, SetBool, "set_enforcement", SetBool.Request(data=True)).success
    assert get_parameter(client, "simulate.enforce_learned_limits") is True
