"""The human-limits CLI, run as its console script against a running node, answers checked against the library."""

from __future__ import annotations

import json
import math
import subprocess
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.executors import MultiThreadedExecutor
from rclpy.task import Future
from sensor_msgs.msg import JointState

from human_limits_ros import cli
from human_limits_ros.cli import BUSY, LimitsClient, NodeUnavailable, poll, settled, spin_until
from human_limits_ros.ik import solve_ik
from human_limits_ros.model import load_limb_model
from human_limits_ros.parameters import PARAMETERS_BY_NAME
from human_limits_ros.projection import project_to_valid
from human_limits_ros.simulation import MAX_CATCH_UP
from human_limits_ros.srv import CheckPose, SolveIK
from human_limits_ros.testing import NodeProcess, child_environment, console_script, running_node

pytestmark = pytest.mark.timeout(90)

POSE = {"left_shoulder_z": 0.1, "left_shoulder_x": 0.2, "left_shoulder_y": 0.0, "left_elbow": 1.2}


@pytest.fixture(scope="module")
def node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks) as process:
        yield process


@pytest.fixture(scope="module")
def arm(networks):
    return load_limb_model("left_arm", networks)


def human_limits(node: NodeProcess, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([console_script("human-limits"), *args], env=child_environment(node.domain_id),
                          capture_output=True, text=True, timeout=60)  # fmt: skip


def pairs(pose: dict[str, float]) -> list[str]:
    return [f"{name}={float(value)!r}" for name, value in pose.items()]


def test_check_prints_each_limb_and_its_c(node, arm):
    done = human_limits(node, "check", *pairs(POSE), "head_pan=0.3")
    assert done.returncode == 0, done.stderr
    value = arm.value(np.array([list(POSE.values())]))[0]
    margin = arm.safety_margin
    verdict = ("safe" if value >= margin else "valid, within the safety margin") if value > 0 else "invalid"
    assert done.stdout.splitlines()[0] == (
        f"left_arm: {verdict} (C = {value:+.4f} rad ({np.degrees(value):+.2f}°), "
        f"safety margin {margin:+.4f} rad ({np.degrees(margin):+.2f}°))"
    )
    assert "left_elbow" in done.stdout and "+1.2000 rad (  +68.75°)" in done.stdout


def test_check_json_with_gradient(node, arm):
    done = human_limits(node, "check", "--json", "--gradient", *pairs(POSE))
    answer = json.loads(done.stdout)
    value, gradient = arm.evaluate(np.array([list(POSE.values())]))
    (check,) = answer["limbs"]
    assert answer["success"] and check["limb"] == "left_arm"
    assert check["value"] == pytest.approx(value[0], abs=1e-12)
    np.testing.assert_allclose(check["gradient"], gradient[0], atol=1e-12)


def test_ik_answers_with_the_librarys_valid_pose(node, arm, rng):
    """A target reached by a pose beyond the safety margin: the CLI succeeds with solve_ik's answer."""
    candidates = arm.spec.sample_box(500, rng)
    reachable = candidates[arm.value(candidates) > arm.safety_margin + 0.05][:1]
    target = arm.end_point(reachable, jacobian=False)[0][0]
    done = human_limits(node, "ik", "--json", "left_arm", *map(str, target))
    assert done.returncode == 0, done.stdout + done.stderr
    answer = json.loads(done.stdout)
    expected = solve_ik(arm, target[None])
    assert answer["success"] and answer["reach_error"] <= 0.01
    np.testing.assert_allclose(answer["positions"], expected.positions[0], atol=1e-9)
    assert answer["valid"] and arm.value(np.array([answer["positions"]]))[0] >= arm.safety_margin - 1e-6
    text = human_limits(node, "ik", "left_arm", *map(str, target))
    assert text.returncode == 0 and text.stdout.startswith("left_arm: wrist within ")
    printed = [float(line.split()[1]) for line in text.stdout.splitlines()[1:]]
    np.testing.assert_allclose(printed, expected.positions[0], atol=1e-4)  # printed to 4 decimals


def test_ik_from_an_initial_pose_with_box_limits_only(node, arm):
    """--initial and --box-only reach the node: the answer is solve_ik's from that pose without the limits."""
    start, target = np.array([0.3, 0.2, -0.5, 1.0]), np.array([0.25, -0.35, 0.1])
    initial = ["--initial", *map(str, start)]
    done = human_limits(node, "ik", "--json", "--box-only", "left_arm", *map(str, target), *initial)
    answer = json.loads(done.stdout)
    expected = solve_ik(arm, target[None], start[None], enforce_limits=False)
    np.testing.assert_allclose(answer["positions"], expected.positions[0], atol=1e-9)
    assert answer["reach_error"] == pytest.approx(expected.reach_error[0], abs=1e-9)
    assert answer["valid"] == bool(expected.valid[0])
    assert done.returncode == (0 if expected.reach_error[0] <= 0.01 else 1)
    enforced = json.loads(human_limits(node, "ik", "--json", "left_arm", *map(str, target), *initial).stdout)
    np.testing.assert_allclose(enforced["positions"], solve_ik(arm, target[None], start[None]).positions[0], atol=1e-9)


def test_project_moves_an_invalid_pose_to_the_librarys_projection(node, arm, rng):
    candidates = arm.spec.sample_box(500, rng)
    invalid = candidates[arm.value(candidates) < -0.1][0]
    done = human_limits(node, "project", "--json", "--margin", "0.05", *pairs(dict(zip(POSE, invalid, strict=True))))
    assert done.returncode == 0, done.stdout + done.stderr
    answer = json.loads(done.stdout)
    expected = project_to_valid(arm, invalid[None], 0.05)
    assert answer["success"] and expected.success[0]
    np.testing.assert_allclose(answer["projected"]["position"], expected.positions[0], atol=1e-12)
    assert arm.value(np.array([answer["projected"]["position"]]))[0] >= 0.05 - 1e-6


def test_watch_echoes_joint_states_with_the_models_c(node, arm):
    done = human_limits(node, "watch", "--count", "2")
    assert done.returncode == 0, done.stderr
    blocks = done.stdout.split("--- /joint_states stamp ")[1:]
    assert len(blocks) == 2, done.stdout
    assert all("left_arm: " in block and "(C = " in block and "rad/s" in block for block in blocks), done.stdout
    as_json = human_limits(node, "watch", "--json", "--topic", "/joint_states", "--rate", "4", "--count", "4")
    assert as_json.returncode == 0, as_json.stderr
    records = [json.loads(line) for line in as_json.stdout.splitlines()]
    assert len(records) == 4
    for record in records:
        assert record["state"]["name"] == list(POSE) and record["check"]["success"]
        (check,) = record["check"]["limbs"]
        assert check["value"] == pytest.approx(arm.value(np.array([record["state"]["position"]]))[0], abs=1e-12)
    # At most 4 a second: watch prints 0.25 s apart or more. A state's stamp is its tick's due time, which the
    # simulator may publish up to MAX_CATCH_UP and a period late, so consecutive stamps may be closer by that much
    # (0.200 s apart once under a CPU quota, against a fixed 0.239 s); every message would be 0.01 s apart.
    late = MAX_CATCH_UP + 1 / PARAMETERS_BY_NAME["simulate.publish_rate"].default
    assert np.all(np.diff([record["stamp"] for record in records]) >= 0.25 - late)
    assert records[-1]["stamp"] - records[0]["stamp"] >= 3 * 0.25 - late


def test_watch_of_a_topic_without_messages_says_so(node):
    done = human_limits(node, "watch", "--topic", "/nothing_here", "--timeout", "1", "--count", "1")
    assert done.returncode == 3 and "no message on /nothing_here within 1 s" in done.stderr


def test_watch_into_a_pipe_that_closes_exits_quietly(node):
    """``human-limits watch | head -3``: no traceback when head has read its lines and left."""
    pipeline = f"{console_script('human-limits')} watch | head -3; exit ${{PIPESTATUS[0]}}"
    done = subprocess.run(["bash", "-c", pipeline], env=child_environment(node.domain_id), capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert len(done.stdout.splitlines()) == 3 and done.stdout.startswith("--- /joint_states stamp ")


def test_refused_request_prints_the_reason(node):
    done = human_limits(node, "check", "head_pan=0.1")
    assert done.returncode == 1 and "refused: no joints of a served limb" in done.stderr


def test_malformed_pairs_are_a_usage_error(node):
    done = human_limits(node, "check", "left_elbow")
    assert done.returncode == 2 and "expected name=radians, got 'left_elbow'" in done.stderr


def test_absent_node_times_out_with_a_clear_message(node):
    done = human_limits(node, "check", "--node", "/nobody/home", "--timeout", "1", "left_elbow=1")
    assert done.returncode == 3
    assert "/nobody/home/check_pose is not offered within 1 s: is human_limits_node running" in done.stderr


def usage_error(capsys, *args: str) -> str:
    """The CLI's answer to a bad command line, refused by argparse before any ROS: exit status 2, its stderr.
    Its tests take the private ``domain``: a command line that got through would find no one else's node."""
    with pytest.raises(SystemExit) as exited:
        cli.main(list(args))
    assert exited.value.code == 2
    captured = capsys.readouterr()
    assert not captured.out and "Traceback" not in captured.err
    return captured.err


COMMANDS = [("check", "left_elbow=1"), ("project", "left_elbow=1"), ("ik", "left_arm", "0.1", "-0.3", "-0.2"),
            ("watch", "--count", "1")]  # fmt: skip


@pytest.mark.parametrize("command", COMMANDS, ids=[command[0] for command in COMMANDS])
@pytest.mark.parametrize("timeout", ["nan", "inf", "-inf", "0", "-1", "1e300", "five"])
def test_a_timeout_that_is_not_a_finite_number_above_0_is_a_usage_error(domain, capsys, command, timeout):
    """NaN made call send requests forever (its deadline never passed), inf made watch's wait overflow, 0 and
    less asked for no wait at all: each is refused at the command line, naming --timeout."""
    error = usage_error(capsys, *command, f"--timeout={timeout}").strip().splitlines()[-1]  # after the usage
    expected = "a number" if timeout == "five" else "seconds, a finite number > 0"
    assert error == f"human-limits {command[0]}: error: argument --timeout: expected {expected}" + (
        f", got {timeout!r}" if timeout == "five" else f" (at most 1e+09), got {timeout!r}")  # fmt: skip


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("watch", "--rate", "nan"), "argument --rate: expected prints per second"),
        (("watch", "--rate", "-1"), "argument --rate: expected prints per second"),
        (("watch", "--rate", "1e-300"), "argument --rate: expected prints per second"),  # a period no sleep takes
        (("watch", "--count", "-1"), "argument --count: expected a number of prints >= 0"),
        (("watch", "--topic", "bad topic"), "argument --topic: 'bad topic' is not a topic name"),
        (("watch", "--topic", ""), "argument --topic: '' is not a topic name"),
        (("check", "--node", "a b", "left_elbow=1"), "argument --node: 'a b' is not a node name"),
        (("check", "--node", "", "left_elbow=1"), "argument --node: '' is not a node name (topic name must not "
                                                  "contain repeated '/')"),
        (("ik", "--node", "ns/1st", "left_arm", "0", "0", "0"), "argument --node: 'ns/1st' is not a node name"),
        (("ik", "--box-only", "--margin", "0.3", "left_arm", "0", "0", "0"),
         "argument --margin: not allowed with argument --box-only"),  # the margin would be ignored
    ],
)  # fmt: skip
def test_bad_watch_and_node_arguments_are_usage_errors(domain, capsys, args, message):
    """A negative --rate or --count was taken silently as 0 (every message; never stop), a NaN rate as 0 too, a
    tiny rate overflowed the sleep between prints, and a name rclpy refuses raised from the client's creation."""
    err = usage_error(capsys, *args)
    assert message in err, err


def test_good_watch_and_node_arguments_still_parse():
    parsed = cli.build_parser().parse_args(["watch", "--rate", "0", "--count", "0", "--topic", "~/joint_states",
                                            "--node", "ns/human_limits", "--timeout", "0.5"])  # fmt: skip
    assert (parsed.rate, parsed.count, parsed.topic, parsed.node, parsed.timeout) == (
        0.0, 0, "~/joint_states", "ns/human_limits", 0.5)  # fmt: skip
    assert cli.build_parser().parse_args(["watch", "--rate", "inf"]).rate == math.inf  # as 0: every message


@pytest.mark.parametrize("timeout", [math.nan, math.inf, 0.0, -1.0])
def test_call_refuses_a_timeout_that_is_not_a_finite_number_above_0(ros, timeout):
    """The library's callers too: NaN would send requests forever to a node that is there, inf wait forever."""
    client = LimitsClient("/nobody_at_all", client_name="bad_timeout_client")
    try:
        with pytest.raises(ValueError, match="a timeout must be a finite number of seconds > 0"):
            client.call("check_pose", CheckPose.Request(), timeout)
        with pytest.raises(ValueError, match="a timeout must be a finite number of seconds > 0"):
            client.wait(timeout)
    finally:
        client.close()


def test_call_honours_one_deadline_for_discovery_and_answer(ros):
    """A service discovered late that never answers: the call gives up ``timeout`` s after it began, not after
    the discovery's wait and then a fresh ``timeout`` (up to twice as long). The server's node is never spun, so
    it is offered but answers nothing."""
    timeout, server = 3.0, rclpy.create_node("silent_server")
    client = LimitsClient("/silent", client_name="one_deadline_client")
    offer = threading.Timer(1.5, lambda: server.create_service(CheckPose, "/silent/check_pose", lambda _, r: r))
    try:
        began = time.monotonic()
        offer.start()
        with pytest.raises(NodeUnavailable, match="/silent/check_pose did not answer within 3 s"):
            client.call("check_pose", CheckPose.Request(), timeout)
        elapsed = time.monotonic() - began
        assert timeout - 0.01 <= elapsed < timeout + 1.0, elapsed  # twice the timeout before
    finally:
        offer.join()
        client.close()
        server.destroy_node()


def answered_with(response: SolveIK.Response | None) -> Future:
    future = Future()
    if response is not None:
        future.set_result(response)
    return future


def test_a_repeats_busy_refusal_is_not_the_answer_while_the_first_copy_runs():
    """A slow first solve_ik holds the node's heavy turn, so its repeat is refused as busy: the call waits for
    the first copy's answer, and returns a refusal only once every copy is refused."""
    busy = SolveIK.Response(success=False, message=f"{BUSY}solve_ik waited 0.25 s for its turn; try again")
    solved = SolveIK.Response(success=False, message="target not reached", positions=[0.1, 0.2, 0.3, 0.4])
    assert settled([answered_with(None), answered_with(busy)]) is None
    assert settled([answered_with(solved), answered_with(busy)]) is solved
    assert settled([answered_with(busy), answered_with(solved)]) is solved
    assert settled([answered_with(busy), answered_with(busy)]).message.startswith(BUSY)
    assert settled([answered_with(None)]) is None


CHURN_SECONDS = 8.0  # the unfixed spin_until died in 7 of 7 runs here, after 0.4-13 s of this churn


def test_spin_until_outlives_entities_destroyed_by_another_thread(ros):
    """The node's executor spins in one thread while another (a tracked body's drop, a client's close) destroys
    publishers and subscriptions: rclpy can raise InvalidHandle from the wait set's construction, which ended
    the node's spin in CI. Many live publishers make the construction long enough to hit it."""
    node = rclpy.create_node("churn")
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    for i in range(60):
        node.create_publisher(JointState, f"churn/kept_{i}", 10)
    closing, failures = threading.Event(), []

    def spin() -> None:
        try:
            spin_until(executor, closing.is_set)
        except Exception as error:  # the failure this test is about, reported below
            failures.append(error)

    spinner = threading.Thread(target=spin)
    spinner.start()
    try:
        deadline = time.monotonic() + CHURN_SECONDS
        while time.monotonic() < deadline and spinner.is_alive():
            topics = [f"churn/topic_{i}" for i in range(5)]
            publishers = [node.create_publisher(JointState, topic, 10) for topic in topics]
            subscriptions = [node.create_subscription(JointState, topic, lambda _: None, 10,
                                                      callback_group=MutuallyExclusiveCallbackGroup())
                             for topic in topics]  # fmt: skip
            for entity in publishers:
                node.destroy_publisher(entity)
            for entity in subscriptions:
                node.destroy_subscription(entity)
        assert spinner.is_alive(), f"the spin ended: {failures!r}"
        ticked = threading.Event()
        node.create_timer(0.01, ticked.set)
        assert ticked.wait(5.0), "the executor no longer runs callbacks"
    finally:
        closing.set()
        spinner.join()
        executor.shutdown()
        node.destroy_node()


def test_spin_until_raises_for_an_entity_left_destroyed_in_its_node(ros, monkeypatch):
    """A publisher destroyed behind its node's back leaves its event handlers among the node's waitables: every
    slice raises, which is a bug to report, not a race to skip (within a shorter window, to spare the time)."""
    monkeypatch.setattr(cli, "RACE_WINDOW", 0.5)
    node = rclpy.create_node("left_destroyed")
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    node.create_publisher(JointState, "left_destroyed/topic", 10).destroy()
    try:
        with pytest.raises(InvalidHandle):
            spin_until(executor, lambda: False)
    finally:
        executor.shutdown()
        node.destroy_node()


def test_poll_says_whether_the_condition_came_true_in_time():
    asked = []

    def third_time() -> bool:
        asked.append(None)
        return len(asked) >= 3

    assert poll(third_time, timeout=5.0, period=0.01) and len(asked) == 3  # asked until true, not after
    assert not poll(lambda: False, timeout=0.05, period=0.01)
    assert poll(lambda: True, timeout=0.0)  # true at once: no wait needed
