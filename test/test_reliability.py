"""The node under load loses no answer, keeps real time and bounds heavy work (docs/reliability.md).

One node in the default configuration (the left arm simulated) for the module, on a private ROS
domain, called over DDS: stalled clients beside hammering ones, a node stopped while requests
queue, heavy requests beside the simulator, and requests beyond the node's limits.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from human_limits_ros.cli import SERVICE_QOS, LimitsClient
from human_limits_ros.limbs import LIMBS
from human_limits_ros.srv import CheckPose
from human_limits_ros.testing import NodeProcess, running_node

pytestmark = pytest.mark.timeout(120)

ARM = LIMBS["left_arm"]
HAMMERED = 40  # answers to other clients while one stalls: several times rmw's default queue of 10
DEFAULT_DEPTH = 10  # rclpy's default service QoS (rmw_qos_profile_services_default)


def neutral_request() -> CheckPose.Request:
    return CheckPose.Request(state=JointState(name=list(ARM.dof_names), position=ARM.neutral.tolist()))


@pytest.fixture(scope="module")
def node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks) as process:
        yield process


@pytest.fixture(scope="module")
def client(ros, node) -> Iterator[LimitsClient]:
    client = LimitsClient(client_name="test_reliability_client")
    client.wait(30.0)
    yield client
    client.close()


# ---------------------------------------------------------------------------------------------------------
# No answer lost.


@pytest.mark.parametrize(("depth", "kept"), [(DEFAULT_DEPTH, False), (SERVICE_QOS.depth, True)])
def test_a_stalled_client_keeps_its_answer_only_with_a_deep_response_queue(client, depth, kept):
    """rmw_fastrtps hands every response of a service to every client of it: while one client takes nothing,
    another's answers fill its queue. With rclpy's default depth of 10 its own answer is pushed out and lost
    (the loss of issue 13, made deterministic); with the library's SERVICE_QOS it waits there."""
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)  # fmt: skip
    stalled = rclpy.create_node(f"test_reliability_stalled_{depth}")
    executor = SingleThreadedExecutor()
    executor.add_node(stalled)
    try:
        handle = stalled.create_client(CheckPose, f"{client.target}/check_pose", qos_profile=qos)
        assert handle.wait_for_service(timeout_sec=10.0)
        warm_up = handle.call_async(neutral_request())  # the path works: an answer taken at once arrives
        executor.spin_until_future_complete(warm_up, timeout_sec=5.0)
        assert warm_up.done() and warm_up.result().success
        own = handle.call_async(neutral_request())  # sent; nobody takes its answer while the others come
        for _ in range(HAMMERED):
            assert client.call("check_pose", neutral_request()).success
        executor.spin_until_future_complete(own, timeout_sec=3.0)
        assert own.done() == kept
        if kept:
            assert own.result().success
    finally:
        executor.shutdown()
        stalled.destroy_node()


def test_a_library_client_whose_executor_stalls_still_gets_its_answer(ros, client):
    """LimitsClient (the CLI's, the benchmark's) with a callback of its own that holds its executor while another
    client is answered HAMMERED times: its call still returns the node's answer."""
    stalled = LimitsClient(client_name="test_reliability_stalled_library_client")
    holding, release = threading.Event(), threading.Event()

    def hold() -> None:
        timer.cancel()
        holding.set()
        release.wait(10.0)

    try:
        stalled.wait(10.0)
        timer = stalled.node.create_timer(0.01, hold)
        assert holding.wait(5.0)
        answers: list = []
        caller = threading.Thread(target=lambda: answers.append(stalled.call("check_pose", neutral_request(), 10.0)))
        caller.start()
        time.sleep(0.1)  # the request is out (call_async sends at once); its answer waits in the queue
        for _ in range(HAMMERED):
            assert client.call("check_pose", neutral_request()).success
        release.set()
        caller.join(12.0)
        assert len(answers) == 1 and answers[0].success, answers
    finally:
        release.set()
        stalled.close()


def test_requests_queued_while_the_node_is_stopped_are_all_answered(client, node):
    """The node descheduled (SIGSTOP) while one client sends more requests than rclpy's default queue holds:
    after SIGCONT every one is answered (the node's request queues are as deep as the clients')."""
    count = 3 * DEFAULT_DEPTH
    handle = client.node.create_client(CheckPose, f"{client.target}/check_pose", qos_profile=SERVICE_QOS)
    try:
        assert handle.wait_for_service(timeout_sec=10.0)
        node.process.send_signal(signal.SIGSTOP)
        try:
            futures = [handle.call_async(neutral_request()) for _ in range(count)]
            time.sleep(0.3)
        finally:
            node.process.send_signal(signal.SIGCONT)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not all(future.done() for future in futures):
            time.sleep(0.05)
        answered = [future for future in futures if future.done()]
        assert len(answered) == count
        assert all(future.result().success for future in answered)
    finally:
        client.node.destroy_client(handle)
