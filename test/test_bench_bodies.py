"""The tracked bodies' benchmark's pieces: its latency figures, and the baseline's relay in a process of its own
(real rclpy on the module's private domain). The whole ``human-limits-bench`` run is test_benchmark's."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from human_limits_ros.bench_bodies import RELAY_IN, RELAY_OUT, latency_figures
from human_limits_ros.cli import LimitsClient, poll
from human_limits_ros.testing import Recorder, child_environment, ended_with_parent

pytestmark = pytest.mark.timeout(120)


def test_latency_figures_are_the_median_and_the_99th_percentile_the_target_on_the_latter():
    latencies = np.arange(1.0, 101.0)  # ms
    median, tail = latency_figures("joint_limits latency", latencies, 10.0)
    assert (median.what, median.value, median.unit, median.target) == ("joint_limits latency, p50", 50.5, "ms", None)
    assert (tail.what, tail.unit, tail.target) == ("joint_limits latency, p99", "ms", 10.0)
    assert tail.value == pytest.approx(99.01) and not tail.met
    assert latency_figures("relay", latencies, None)[1].target is None


@pytest.fixture
def client(ros) -> Iterator[LimitsClient]:
    """A node of this process with its executor spinning (LimitsClient's; no human_limits node is needed)."""
    client = LimitsClient(client_name="test_bench_bodies")
    yield client
    client.close()


def test_the_relay_publishes_each_streams_messages_unchanged(domain, client):
    relay = subprocess.Popen(ended_with_parent([sys.executable, "-m", "human_limits_ros.bench_bodies", "--relay", "2"]),
                             env=child_environment(domain), stdout=subprocess.DEVNULL)  # fmt: skip
    try:
        outputs = [Recorder(client.node, JointState, RELAY_OUT.format(index)) for index in range(2)]
        inputs = [client.node.create_publisher(JointState, RELAY_IN.format(index), 10) for index in range(2)]
        subscribed = poll(lambda: all(publisher.get_subscription_count() for publisher in inputs), 30.0, period=0.1)
        assert subscribed, "the relay does not subscribe"
        for index, publisher in enumerate(inputs):
            message = JointState(name=[f"joint_{index}"], position=[0.25 * (index + 1)])
            message.header.stamp = client.node.get_clock().now().to_msg()
            publisher.publish(message)
            relayed = outputs[index].wait_for(lambda _: True, timeout=10.0)
            assert relayed == message, index
        assert [len(output.messages) for output in outputs] == [1, 1]  # each stream to its own topic only
    finally:
        relay.send_signal(signal.SIGINT)
        assert relay.wait(10) == 0
