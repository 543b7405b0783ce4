"""``human-limits-bench --bodies``: the latency the node adds to tracked bodies, beside a relay's in the same run.

Starts ``human_limits_node`` in its default configuration (the left arm simulated at 100 Hz) with ROS4HRI's
model of one body (``--urdf``, else human-tpl.xacro from ../shared/models expanded by the ``xacro`` script
beside this interpreter) and bodies.enabled. This process then publishes /humans/bodies/<id>/joint_states
for 10 bodies at 30 Hz each, staggered, every joint of the model with poses drawn within its limits, and
records each joint_limits' arrival: latency = arrival - the input's stamp (both the system clock). The
baseline, in the same run with the same node running: the same messages through a plain rclpy relay in a
child process (subscribe, publish the message unchanged; a multi-threaded executor as the node's), i.e. the
two DDS hops and the Python callbacks without any check. Figures: p50/p99 beside the target (p99 <= 10 ms),
the ratio to the baseline, and the share of messages answered.
The tracked bodies and their maps: docs/urdf.md; the figures: docs/benchmarks.md.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from sensor_msgs.msg import JointState

from human_limits_ros.msg import BodyLimits

from .bench_figures import Figure, print_section, progress
from .cli import LimitsClient, poll
from .limbs import LIMBS
from .testing import NodeProcess, child_environment, ended_with_parent, models_dir
from .urdf_joints import UrdfJointMap, body_topic, urdf_joint_map

BODIES, RATE = 10, 30.0
LATENCY_TARGET = 10.0  # ms, p99
URDF_ID = "b1"
RELAY_IN, RELAY_OUT = "/human_limits_bench/relay/stream{}/in", "/human_limits_bench/relay/stream{}/out"


def expanded_ros4hri(directory: Path) -> Path:
    """ROS4HRI's human-tpl.xacro expanded for body URDF_ID by the xacro script (a test dependency)."""
    source = models_dir() / "ros4hri_human_description" / "human-tpl.xacro"
    xacro = Path(sys.executable).with_name("xacro")
    if not source.is_file() or not xacro.is_file():
        raise SystemExit(f"human-limits-bench --bodies: needs --urdf FILE, or {source} and {xacro} to expand it")
    output = directory / f"human_{URDF_ID}.urdf"
    output.write_text(subprocess.run([str(xacro), str(source), f"id:={URDF_ID}", "height:=1.75"], check=True,
                                     capture_output=True, text=True).stdout)  # fmt: skip
    return output


class Streams:
    """BODIES joint-state streams at RATE each, staggered, published from a thread; arrivals recorded by stamp."""

    def __init__(self, client: LimitsClient, joint_map: UrdfJointMap, names: list[str], inputs: list[str],
                 outputs: list[str], kind: type) -> None:  # fmt: skip
        rng = np.random.default_rng(0)
        self.pool = np.zeros((256, len(names)))
        for limb in LIMBS:
            limb_map = joint_map.maps[limb]
            columns = [names.index(name) for name in joint_map.names(limb)]
            self.pool[:, columns] = rng.uniform(limb_map.lower, limb_map.upper, (256, limb_map.n_joints))
        self.client, self.names = client, names
        self.publishers = [client.node.create_publisher(JointState, topic, 10) for topic in inputs]
        self.latencies: list[float] = []
        self.sent = self.received = 0
        self._lock = threading.Lock()
        self.subscriptions = [client.node.create_subscription(kind, topic, self._arrived, 100) for topic in outputs]

    def _arrived(self, message) -> None:
        arrival = time.time_ns()
        stamp = message.header.stamp.sec * 10**9 + message.header.stamp.nanosec
        with self._lock:
            self.latencies.append((arrival - stamp) * 1e-6)
            self.received += 1

    def run(self, seconds: float, body_names: Sequence[Sequence[str]]) -> None:
        period = 1.0 / (RATE * len(self.publishers))
        start, tick = time.monotonic(), 0
        while time.monotonic() - start < seconds:
            body = tick % len(self.publishers)
            message = JointState(name=list(body_names[body]), position=self.pool[tick % len(self.pool)].tolist())
            message.header.stamp = self.client.node.get_clock().now().to_msg()
            self.publishers[body].publish(message)
            self.sent += 1
            tick += 1
            time.sleep(max(0.0, start + tick * period - time.monotonic()))

    def measure(self, seconds: float, body_names: Sequence[Sequence[str]], warmup: float = 2.0) -> np.ndarray:
        self.run(warmup, body_names)
        time.sleep(0.2)
        with self._lock:
            self.latencies.clear()
            self.sent = self.received = 0
        self.run(seconds, body_names)
        time.sleep(0.3)  # the last answers
        with self._lock:
            return np.array(self.latencies)

    def close(self) -> None:
        for publisher in self.publishers:
            self.client.node.destroy_publisher(publisher)
        for subscription in self.subscriptions:
            self.client.node.destroy_subscription(subscription)


def wait_until(condition: Callable[[], Any], timeout: float, what: str) -> None:
    """Raise RuntimeError "``what`` within ``timeout`` s" unless ``condition()`` becomes true by then."""
    if not poll(condition, timeout, period=0.1):
        raise RuntimeError(f"{what} within {timeout:g} s")


def latency_figures(what: str, latencies: np.ndarray, target: float | None) -> list[Figure]:
    return [Figure(f"{what}, p50", float(np.percentile(latencies, 50)), "ms"),
            Figure(f"{what}, p99", float(np.percentile(latencies, 99)), "ms", target)]  # fmt: skip


def bench_bodies(urdf: Path, network_directory: str, quick: bool, domain_id: int) -> list[Figure | str]:
    seconds = 3.0 if quick else 15.0
    joint_map = urdf_joint_map(urdf, None, list(LIMBS), URDF_ID)
    ids = [f"bench{index}" for index in range(BODIES)]
    base_names = [name for limb in LIMBS for name in joint_map.names(limb)] + [f"waist_{URDF_ID}"]
    cut = len(URDF_ID)
    body_names = [[name[:-cut] + body_id for name in base_names] for body_id in ids]
    parameters = {"urdf.file": str(urdf), "urdf.id": URDF_ID, "bodies.enabled": True, "bodies.discovery_period": 0.5}
    if network_directory:
        parameters["network_directory"] = network_directory
    progress(f"starting human_limits_node with {urdf.name}, bodies.enabled, on ROS_DOMAIN_ID={domain_id}")
    with NodeProcess(domain_id, parameters):
        rclpy.init(domain_id=domain_id)
        client = LimitsClient(client_name="human_limits_bench_bodies")
        try:
            client.wait(30.0)
            streams = Streams(client, joint_map, base_names, [body_topic(i) for i in ids],
                              [body_topic(i, "joint_limits") for i in ids], BodyLimits)  # fmt: skip
            wait_until(lambda: all(client.node.count_publishers(body_topic(i, "joint_limits")) for i in ids), 30.0,
                       "the node did not take up the bodies")  # fmt: skip
            progress(f"{BODIES} bodies at {RATE:g} Hz for {seconds:g} s")
            bodies = streams.measure(seconds, body_names)
            answered = streams.received / max(1, streams.sent)
            streams.close()
            progress("baseline: the same messages through a plain rclpy relay")
            relay_command = [sys.executable, "-m", "human_limits_ros.bench_bodies", "--relay", str(BODIES)]
            relay = subprocess.Popen(ended_with_parent(relay_command), env=child_environment(domain_id),
                                     stdout=subprocess.DEVNULL)  # fmt: skip
            try:
                streams = Streams(client, joint_map, base_names, [RELAY_IN.format(i) for i in range(BODIES)],
                                  [RELAY_OUT.format(i) for i in range(BODIES)], JointState)  # fmt: skip
                wait_until(lambda: all(client.node.count_publishers(RELAY_OUT.format(i)) for i in range(BODIES)), 30.0,
                           "the relay did not start")  # fmt: skip
                baseline = streams.measure(seconds, body_names)
                relayed = streams.received / max(1, streams.sent)
                streams.close()
            finally:
                relay.send_signal(signal.SIGINT)
                relay.wait(10)
        finally:
            client.close()
            rclpy.try_shutdown()
    if not len(bodies) or not len(baseline):
        return [f"no answers: {len(bodies)} from the node, {len(baseline)} from the relay"]
    return [
        *latency_figures("joint_limits latency from the input's stamp", bodies, LATENCY_TARGET),
        Figure("share of joint_states answered", 100.0 * answered, "%"),
        *latency_figures("baseline: relay latency from the stamp", baseline, None),
        Figure("baseline: share relayed", 100.0 * relayed, "%"),
        Figure("ratio to the baseline, p50", float(np.percentile(bodies, 50) / np.percentile(baseline, 50)), "x"),
        Figure("ratio to the baseline, p99", float(np.percentile(bodies, 99) / np.percentile(baseline, 99)), "x"),
    ]


def relay(count: int) -> int:
    """The baseline's relay: RELAY_IN.format(i) -> RELAY_OUT.format(i), each message published unchanged."""
    rclpy.init()
    node = rclpy.create_node("human_limits_bench_relay")
    for index in range(count):  # a callback group per stream, as the node has one per body
        publisher = node.create_publisher(JointState, RELAY_OUT.format(index), 10)
        node.create_subscription(JointState, RELAY_IN.format(index), publisher.publish, 10,
                                 callback_group=MutuallyExclusiveCallbackGroup())  # fmt: skip
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(urdf: str, network_directory: str, quick: bool, domain_id: int, scratch: Path) -> int:
    os.environ.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")  # before init
    figures = bench_bodies(Path(urdf) if urdf else expanded_ros4hri(scratch), network_directory, quick, domain_id)
    print(f"human_limits benchmark, tracked bodies{' (--quick)' if quick else ''}: {BODIES} bodies at {RATE:g} Hz, "
          f"the node in its default configuration (simulator running); node, relay and client share "
          f"{os.cpu_count()} cores")  # fmt: skip
    missed = print_section("ROS4HRI joint_states -> joint_limits, every limb judged", figures)
    print("all targets met" if not missed else f"targets missed: {len(missed)}")
    return 0


if __name__ == "__main__" and sys.argv[1:2] == ["--relay"]:
    sys.exit(relay(int(sys.argv[2])))
