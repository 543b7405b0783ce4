"""The node's simulation process over DDS: two simulated limbs, what commands and runtime parameters do to them.

One node simulates the left arm and the left leg without exploration; each test drives the arm with
``~/effort_command`` and reads joint_states, markers and diagnostics as a user would, and compares
with the model and the library (human_limits_ros.simulation_process, docs/reliability.md).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import MarkerArray

from human_limits_ros.cli import LimitsClient, poll
from human_limits_ros.ik import solve_ik
from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import load_limb_model
from human_limits_ros.parameters import PARAMETERS_BY_NAME
from human_limits_ros.sim import RandomTorque
from human_limits_ros.simulation import MAX_CATCH_UP
from human_limits_ros.srv import SolveIK
from human_limits_ros.testing import (
    NodeProcess,
    Recorder,
    call_service,
    connected_client,
    falling_limb,
    off_the_fall,
    running_node,
    set_parameters,
    simulator_fields,
    stamp_ns,
)

pytestmark = pytest.mark.timeout(120)

ARM, LEG = LIMBS["left_arm"], LIMBS["left_leg"]
ARM_STATUS = "/two/human_limits: left_arm"  # the node's diagnostics status of the arm (namespace /two)
SIMULATED_EXPLORATION = {"simulate.exploration.enabled": False}
SIMULATED = {"simulate.limbs": ["left_arm", "left_leg"], **SIMULATED_EXPLORATION}
PUSH = 1.5  # s a torque is applied for
SHOULDER_TORQUE = [8.0, 0.0, 0.0, 0.0]  # N m: from neutral into poses the network calls deeply invalid (-61°)
DEFAULT_MAX_EFFORT = PARAMETERS_BY_NAME["simulate.max_effort"].default


@pytest.fixture(scope="module")
def node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks, parameters=SIMULATED, namespace="/two") as process:
        yield process


@pytest.fixture(scope="module")
def client(ros, node) -> Iterator[LimitsClient]:
    with connected_client("test_simulation_process_client", "/two/human_limits") as client:
        yield client


@pytest.fixture(scope="module")
def arm(networks):
    return load_limb_model("left_arm", networks)


@pytest.fixture(scope="module")
def joint_states(client) -> Recorder:
    return Recorder(client.node, JointState, "/two/joint_states", depth=1000)


@pytest.fixture(scope="module")
def effort(client):
    publisher = client.node.create_publisher(JointState, "/two/human_limits/effort_command", 10)
    assert poll(publisher.get_subscription_count, 5.0), "the simulation process does not subscribe to ~/effort_command"

    def command(torque) -> None:
        publisher.publish(JointState(name=list(ARM.dof_names), effort=[float(x) for x in torque]))

    return command


@pytest.fixture(autouse=True)
def rested(client, effort) -> Iterator[None]:
    """Each test starts and leaves the arm commanded zero, at its initial pose, with the learned limits on."""
    effort([0.0] * ARM.n_dof)
    assert call_service(client, SetBool, "set_enforcement", SetBool.Request(data=True)).success
    assert call_service(client, Trigger, "reset", Trigger.Request()).success
    yield
    effort([0.0] * ARM.n_dof)
    assert call_service(client, SetBool, "set_enforcement", SetBool.Request(data=True)).success
    assert call_service(client, Trigger, "reset", Trigger.Request()).success


def arm_poses(joint_states: Recorder, since: float) -> np.ndarray:
    """The arm's columns of every joint_states message arrived since ``since`` (time.monotonic())."""
    names = list(joint_states.messages[-1][1].name)
    columns = [names.index(name) for name in ARM.dof_names]
    return np.array([np.asarray(m.position)[columns] for arrived, m in joint_states.messages if arrived >= since])


def test_both_limbs_are_published_with_their_diagnostics_and_markers(client, joint_states):
    state = joint_states.next()
    assert list(state.name) == [*ARM.dof_names, *LEG.dof_names]
    assert len(state.position) == len(state.velocity) == len(state.effort) == ARM.n_dof + LEG.n_dof
    status = Recorder(client.node, DiagnosticArray, "/diagnostics").wait_for(
        lambda message: any(s.name.startswith("/two/human_limits: ") for s in message.status))  # fmt: skip
    assert [s.name for s in status.status] == ["/two/human_limits: left_arm", "/two/human_limits: left_leg"]
    markers = Recorder(client.node, MarkerArray, "/two/human_limits/markers").next().markers
    assert {marker.ns for marker in markers} == {"left_arm", "left_leg"}


def test_the_learned_limit_holds_the_pushed_arm_and_box_limits_let_it_through(client, arm, joint_states, effort):
    """The same torque for PUSH s from the same pose: with the learned limits the arm stops at C = 0 (to the
    simulator's 0.5° tolerance); after ~/set_enforcement false it goes deep into what the network calls invalid."""
    lowest = {}
    for enforce in (True, False):
        assert call_service(client, SetBool, "set_enforcement", SetBool.Request(data=enforce)).success
        assert call_service(client, Trigger, "reset", Trigger.Request()).success
        since = time.monotonic()
        effort(SHOULDER_TORQUE)
        time.sleep(PUSH)
        effort([0.0] * ARM.n_dof)
        lowest[enforce] = float(arm.value(arm_poses(joint_states, since)).min())
    assert lowest[True] >= -math.radians(0.5), np.degrees(lowest[True])
    assert lowest[False] < -math.radians(20.0), np.degrees(lowest[False])


def test_joint_states_report_the_commanded_effort(joint_states, effort):
    effort([0.0, 0.0, 0.0, 3.0])
    state = joint_states.wait_for(lambda message: message.effort[ARM.n_dof - 1] == 3.0, timeout=5.0)
    assert state is not None, "the command's effort never appeared"
    assert list(state.effort) == [0.0, 0.0, 0.0, 3.0] + [0.0] * LEG.n_dof  # no exploration: the command alone


def test_efforts_for_a_served_limb_that_is_not_simulated_are_said_to_be_ignored(client, node, joint_states):
    """The right arm is served, not simulated: its part of a command was dropped without a word, even at 1e6 N m,
    while the simulated arm's was applied (as it still is: whole-body commands name every joint)."""
    publisher = client.node.create_publisher(JointState, "/two/human_limits/effort_command", 10)
    assert poll(publisher.get_subscription_count, 5.0)
    right = LIMBS["right_arm"]
    lines = len(node.lines)
    for _ in range(3):
        publisher.publish(JointState(name=[*ARM.dof_names, *right.dof_names],
                                     effort=[0.0, 0.0, 0.0, 2.0] + [1e6] * right.n_dof))  # fmt: skip
        time.sleep(0.1)
    said = "effort_command: right_arm is served but not simulated (simulate.limbs: left_arm, left_leg)"
    assert node.wait_for_line(re.escape(said), 5.0, start=lines) is not None, node.output()
    assert sum(said in line for line in node.lines[lines:]) == 1  # once, not for every command
    state = joint_states.wait_for(lambda message: message.effort[ARM.n_dof - 1] == 2.0, timeout=5.0)
    assert state is not None, "the simulated arm's efforts were not applied"
    client.node.destroy_publisher(publisher)


def test_max_effort_and_frame_id_take_effect_at_run_time(client, node, joint_states, effort):
    assert all(result.successful for result in set_parameters(client, {"simulate.max_effort": 5.0,
                                                                       "simulate.frame_id": "elsewhere"}))  # fmt: skip
    try:
        lines = len(node.lines)
        effort([0.0, 0.0, 0.0, 6.0])  # beyond 5 N m: rejected
        assert node.wait_for_line("beyond simulate.max_effort = 5 N m", 5.0, start=lines), node.output()
        effort([0.0, 0.0, 0.0, 4.0])
        state = joint_states.wait_for(lambda message: message.effort[ARM.n_dof - 1] == 4.0, timeout=5.0)
        assert state is not None and 6.0 not in state.effort
        markers = Recorder(client.node, MarkerArray, "/two/human_limits/markers").next().markers
        assert {marker.header.frame_id for marker in markers} == {"elsewhere"}
    finally:
        defaults = {name: PARAMETERS_BY_NAME[name].default for name in ("simulate.max_effort", "simulate.frame_id")}
        assert all(result.successful for result in set_parameters(client, defaults))


def test_a_margin_the_simulated_leg_cannot_reach_is_refused_and_one_it_can_is_taken(client):
    """The leg's C reaches about 0.47 rad (the arm's 0.68): held at 0.45 rad it would chase a level set that
    does not exist, so set_parameters refuses it with the reason, as ProjectPose would; 0.2 rad is taken."""
    (refused,) = set_parameters(client, {"simulate.margin": 0.45})
    assert not refused.successful
    assert "parameter simulate.margin: left_leg: margin 0.4500 rad (25.8°) is beyond what the network reaches" in (
        refused.reason
    )
    try:
        assert set_parameters(client, {"simulate.margin": 0.2})[0].successful
    finally:
        assert set_parameters(client, {"simulate.margin": 0.0})[0].successful


def test_a_simulate_parameter_is_in_effect_when_set_parameters_answers(client, joint_states, effort):
    """Each new simulate.max_effort judges the effort_command sent the moment set_parameters answers: the node
    waits for the simulation process to confirm (a race once rejected the diverging test's 10^5 N m under load)."""
    try:
        for step in range(10):
            limit = 1.0 + 0.1 * step
            assert set_parameters(client, {"simulate.max_effort": limit})[0].successful
            torque = limit - 0.05  # beyond the limit before: rejected if that one were still in force
            effort([0.0, 0.0, 0.0, torque])
            state = joint_states.wait_for(lambda message, torque=torque: message.effort[ARM.n_dof - 1] == torque,
                                          timeout=5.0)  # fmt: skip
            assert state is not None, f"{torque} N m under simulate.max_effort = {limit} never applied"
    finally:
        assert set_parameters(client, {"simulate.max_effort": DEFAULT_MAX_EFFORT})[0].successful


def test_a_diverging_limb_is_reset_to_its_initial_pose_and_counted(client, node, arm, joint_states, effort):
    """10^5 N m on every joint makes the arm diverge (|v| >= 1000 rad/s) within steps: the simulation resets it to
    its initial pose, counts and logs the divergence, joint_states stay finite, and ~/reset brings the arm back.

    On the shoulder alone 10^5 N m diverges only from some of the states the arm passes through as it falls after
    the fixture's reset (from none 55-70 ms and most beyond 115 ms into the fall: the learned limit holds it), so
    whether it diverged depended on how long set_parameters and the command took (5 of 20 runs under load did
    not); on every joint it diverges within two steps from each state of the fall (library simulator, every 3 ms
    of the first 1.2 s)."""
    assert set_parameters(client, {"simulate.max_effort": 1e6})[0].successful
    try:
        lines = len(node.lines)
        effort([1e5] * ARM.n_dof)
        assert node.wait_for_line("the last sane state is kept", 5.0, start=lines), node.output()
        effort([0.0] * ARM.n_dof)
        since = time.monotonic()
        time.sleep(0.3)
        assert np.all(np.isfinite(arm_poses(joint_states, since)))
        status = Recorder(client.node, DiagnosticArray, "/diagnostics")
        try:
            message = status.wait_for(lambda message: simulator_fields(message, ARM_STATUS) is not None)
        finally:
            status.close()
        assert message is not None, "no diagnostics of the arm"
        fields = simulator_fields(message, ARM_STATUS)
        assert int(fields["divergences"]) >= 1
        # Back at the initial pose, and falling from it under gravity from the moment of the reset: the first
        # state stamped after the answer lies on that fall up to its stamp (a busy tick loop steps up to
        # MAX_CATCH_UP s at once; under load the elbow was 0.087 rad down, against a fixed 0.05 rad).
        requested = time.time()
        assert call_service(client, Trigger, "reset", Trigger.Request()).success
        back = joint_states.stamped_after(time.time())
        since_request = stamp_ns(back.header.stamp) * 1e-9 - requested
        fall = falling_limb(client, arm, since_request + MAX_CATCH_UP + 0.02)
        assert off_the_fall(np.asarray(back.position)[: ARM.n_dof], fall) < 0.01, back.position
    finally:
        assert set_parameters(client, {"simulate.max_effort": DEFAULT_MAX_EFFORT})[0].successful


def test_ik_parameters_take_effect_at_run_time(client, arm, rng):
    """ik.restarts, ik.bone_lengths and ik.tolerance changed over DDS: the answers are the library's with them."""
    candidates = arm.spec.sample_box(500, rng)
    reachable = candidates[arm.value(candidates) > arm.safety_margin + 0.05][:1]
    lengths = [0.33, 0.29]
    target = arm.end_point(reachable, lengths, jacobian=False)[0][0]
    request = SolveIK.Request(limb="left_arm", target=Point(x=target[0], y=target[1], z=target[2]), enforce_limits=True)
    changed = {"ik.restarts": 2, "ik.bone_lengths.left_arm": lengths, "ik.tolerance": 1e-12}
    assert all(result.successful for result in set_parameters(client, changed))
    try:
        answer = client.call("solve_ik", request, timeout=30.0)
        assert len(answer.positions) == ARM.n_dof, answer.message  # an error answer says why
        expected = solve_ik(arm, target[None], lengths=lengths, restarts=2)
        np.testing.assert_allclose(answer.positions, expected.positions[0], atol=1e-9)
        assert answer.reach_error == pytest.approx(expected.reach_error[0], abs=1e-9)
        assert not answer.success and "target not reached" in answer.message  # nothing is within 1e-12 m
    finally:
        defaults = {name: PARAMETERS_BY_NAME[name].default for name in changed}
        assert all(result.successful for result in set_parameters(client, defaults))
    assert client.call("solve_ik", request, timeout=30.0).reach_error > 0.0


def _explored_since(messages: list, since: float) -> list:
    """The joint states of ``messages`` (Recorder's pairs) that arrived since ``since`` (time.monotonic()) with an
    elbow torque."""
    return [message for arrived, message in messages if arrived >= since and message.effort[ARM.n_dof - 1] != 0.0]


def test_exploration_settings_take_effect_as_the_seeded_torques(client, joint_states):
    """Exploration on with an elbow-only amplitude at run time: the efforts published are the torques of a
    RandomTorque with that amplitude, the correlation time and seed (simulate.exploration.seed + the limb's
    index), sampled every dt: every tenth step's at 100 Hz, zero on the other joints."""
    amplitude = [0.0, 0.0, 0.0, 2.0]
    changed = {"simulate.exploration.amplitude.left_arm": amplitude, "simulate.exploration.enabled": True}
    for name, value in changed.items():  # one at a time, amplitude first: a request's changes apply one by one
        assert set_parameters(client, {name: value})[0].successful
    since = time.monotonic()
    try:
        # 21 explored messages; 0.5 s at 100 Hz gave 50, but only 20 once with two test suites on the 2 cores
        joint_states.wait_until(lambda messages: len(_explored_since(messages, since)) > 20)
        explored = _explored_since(joint_states.messages, since)
    finally:
        defaults = {name: PARAMETERS_BY_NAME[name].default for name in changed}
        assert all(result.successful for result in set_parameters(client, defaults | SIMULATED_EXPLORATION))
    assert len(explored) > 20
    efforts = np.array([message.effort[: ARM.n_dof] for message in explored])
    assert np.all(efforts[:, :-1] == 0.0)
    source = RandomTorque(ARM, amplitude, PARAMETERS_BY_NAME["simulate.exploration.correlation_time"].default,
                          seed=PARAMETERS_BY_NAME["simulate.exploration.seed"].default)  # fmt: skip
    dt = PARAMETERS_BY_NAME["simulate.dt"].default
    torques = np.array([source.sample(dt)[-1] for _ in range(20_000)])
    # Where each published torque was drawn: a step draws one, so between two messages as many as the steps their
    # stamps are apart, but for the ticks a stall beyond MAX_CATCH_UP skipped (their steps are not taken, nothing
    # is drawn, and the tick after the skip takes none): fewer then, possibly none, and only across a gap of more
    # than MAX_CATCH_UP. Counting steps from the stamps alone failed on every such skip.
    drawn = [int(np.flatnonzero(torques == effort)[0]) for effort in efforts[:, -1]]  # (random: each drawn once)
    stamps = np.array([stamp_ns(message.header.stamp) for message in explored])
    apart = np.round(np.diff(stamps) * 1e-9 / dt).astype(int)
    taken = np.diff(drawn)
    stalled = np.diff(stamps) * 1e-9 > MAX_CATCH_UP
    np.testing.assert_array_equal(taken[~stalled], apart[~stalled])
    assert np.all((taken[stalled] >= 0) & (taken[stalled] <= apart[stalled])), (taken[stalled], apart[stalled])
