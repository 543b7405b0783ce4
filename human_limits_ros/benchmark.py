"""``human-limits-bench``: how fast the node answers, beside the same work done in-process by the library.

Starts ``human_limits_node`` in its default configuration (the package's
parameter file: all limbs served, the left arm simulated in exploration mode)
in a child process on a private ROS_DOMAIN_ID, then prints each figure beside
its target:
- CheckPose round trip p50/p99 from a Python client (<= 2 ms, <= 10 ms), and
  CheckBatch of 10,000 poses with gradients (<= 100 ms);
- in-process: one pose with gradient, median (<= 30 us); 100k poses with
  gradients (>= 200k poses/s); the oracle's own labels/s;
- the simulator's figures (``sim_experiments.simulator_benchmark``: >= 20x real
  time, the enforced step <= 2x the box-only step of the same run) and the
  node's joint_states as a subscriber sees them (jitter, stamp to arrival);
- projection of 10,000 invalid poses beside one batched evaluation of them, the two in turns (<= 10x);
- the node's start, launch to its first CheckPose answer (<= 5 s), beside a bare rclpy node's launch to
  the first answer of an empty service; each limb's first SolveIK beside its second (a node that simulates,
  as this one does, draws the anchors IK and projection start from as it starts, not in a first request).
Node and client share this machine's cores, so DDS figures include contention.
``--bodies`` runs the tracked bodies' benchmark instead (``bench_bodies``).
The figures measured so far and what moved them: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import Point
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from human_limits_ros.srv import CheckBatch, CheckPose, SolveIK

from . import bench_bodies
from .bench_figures import Figure, print_section, progress
from .cli import LimitsClient
from .limbs import LIMBS, LimbSpec, get_limb
from .messages import float_array
from .model import ModelError, load_limb_model
from .oracle import PosePrior, default_poseprior_dir, poseprior_available
from .parameters import PARAMETERS_BY_NAME
from .projection import project_to_valid
from .sim_experiments import simulator_benchmark
from .testing import NodeProcess, call_service, child_environment, ended_with_parent, first_answer, reserved_domain
from .timing import alternating_timings, timings

BENCH_LIMB = PARAMETERS_BY_NAME["simulate.limbs"].default[0]  # the limb the default configuration simulates
ENFORCED_RATIO_TARGET = 2.0  # the target: the enforced step at most twice the box-only step of the same run
PROJECTION_RATIO_TARGET = 10.0  # the target: projecting N poses costs at most 10 batched evaluations of them
PUBLISH_RATE = PARAMETERS_BY_NAME["simulate.publish_rate"].default
START_TARGET = 5.0  # s from launch to the first answer: numba's kernels are loaded from the install's cache
EMPTY_NODE = "human_limits_bench_empty"
EMPTY_SERVICE = f"""
import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger
rclpy.init()
node = Node("{EMPTY_NODE}")
node.create_service(Trigger, "~/empty", lambda request, response: response)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
finally:
    rclpy.try_shutdown()
"""  # the start's baseline: a bare rclpy node answering an empty service


# ---------------------------------------------------------------------------------------------------------
# Measurements.


def random_poses(spec: LimbSpec, count: int, seed: int = 0) -> np.ndarray:
    return spec.sample_box(count, np.random.default_rng(seed))


def bench_in_process(network_directory: str | None, quick: bool) -> dict[str, list[Figure]]:
    """The library alone, measured before the node starts so that nothing else competes for the cores."""
    progress("in-process: LimbModel.evaluate")
    model = load_limb_model(BENCH_LIMB, network_directory)
    one = random_poses(model.spec, 1)
    single = timings(lambda: model.evaluate(one), 300 if quick else 3000, warmup=20)
    batch = random_poses(model.spec, 10_000)
    batch_seconds = timings(lambda: model.evaluate(batch), 3 if quick else 10)
    large = random_poses(model.spec, 100_000)
    large_seconds = timings(lambda: model.evaluate(large), 1 if quick else 5, warmup=1)
    return {
        "one": [Figure("in-process LimbModel.evaluate, median", np.median(single) * 1e6, "us", 30.0),
                Figure("in-process LimbModel.evaluate, p99", np.percentile(single, 99) * 1e6, "us")],
        "batch": [Figure("in-process LimbModel.evaluate, median", np.median(batch_seconds) * 1e3, "ms")],
        "large": [Figure("in-process LimbModel.evaluate", 1e5 / np.median(large_seconds), "poses/s", 200_000.0,
                         at_least=True)],
    }  # fmt: skip


def bench_oracle(quick: bool) -> list[Figure | str]:
    if not poseprior_available():
        return [f"skipped: the pose prior tables are not at {default_poseprior_dir()}"]
    progress("in-process: the oracle")
    oracle, spec = PosePrior(), get_limb(BENCH_LIMB)
    poses = random_poses(spec, 20_000 if quick else 100_000)
    seconds = timings(lambda: oracle.limb_validity(spec, poses), 1 if quick else 3, warmup=1)
    return [Figure(f"PosePrior.limb_validity, {len(poses):,} poses", len(poses) / np.median(seconds), "labels/s")]


REAL_TIME_TARGET = 20.0  # the simulator issue: at least 20x real time per limb with enforcement on
SIMULATOR_FIGURES = (
    "steps_per_s_on",
    "real_time_factor_on",
    "steps_per_s_off",
    "real_time_factor_off",
    "us_per_step_on",
    "evaluation_share_on",
)


def bench_simulator(network_directory: str | None, quick: bool) -> list[Figure | str]:
    """Steps per second, real-time factor on/off and the network's share of a step, for every limb."""
    progress("in-process: sim_experiments.simulator_benchmark")
    steps = 2_400 if quick else 60_000  # 2,500 steps an episode (sim_experiments.BENCHMARK_EPISODES)
    results = simulator_benchmark(list(LIMBS), steps, network_dir=network_directory)
    rows: list[Figure | str] = []
    for limb, figures in results.items():
        rows += [
            Figure(f"{limb} {name} ({steps:,} steps)", figures[name], "", REAL_TIME_TARGET, at_least=True)
            if name == "real_time_factor_on"
            else Figure(f"{limb} {name}", figures[name], "")
            for name in SIMULATOR_FIGURES
        ]
        ratio = figures["us_per_step_on"] / figures["us_per_step_off"]
        rows.append(Figure(f"{limb} enforced step / box-only step, same run", ratio, "x", ENFORCED_RATIO_TARGET))
    return rows


PROJECTION_ROUNDS = 7  # rounds of (a batched evaluation, a projection) taking turns; the ratio is their median


def bench_projection(network_directory: str | None, quick: bool) -> list[Figure]:
    """project_to_valid of uniform invalid poses, timed beside one batched evaluation (with gradient) of them,
    the two taking turns: the ratio is the median of the rounds' ratios, each measured at one speed of the host."""
    progress("in-process: project_to_valid")
    figures = []
    for limb in LIMBS:
        model = load_limb_model(limb, network_directory)
        poses = random_poses(model.spec, 40_000, seed=5)
        invalid = poses[model.value(poses) < 0.0][: 2_000 if quick else 10_000]
        evaluation, projection = alternating_timings(
            [lambda q=invalid, m=model: m.evaluate(q),
             lambda q=invalid, m=model: project_to_valid(m, q, m.default_margin)],
            3 if quick else PROJECTION_ROUNDS,
        ).T
        figures += [
            Figure(f"{limb} projection of {len(invalid):,} invalid poses", len(invalid) / np.median(projection),
                   "poses/s"),
            Figure(f"{limb} batched evaluation of the same poses", len(invalid) / np.median(evaluation), "poses/s"),
            Figure(f"{limb} projection / batched evaluation, same rounds", float(np.median(projection / evaluation)),
                   "x", PROJECTION_RATIO_TARGET),
        ]  # fmt: skip
    return figures


def bench_services(client: LimitsClient, quick: bool) -> dict[str, list[Figure]]:
    """Round trips over DDS to the running node, the work of bench_in_process."""
    progress("DDS: CheckPose, CheckBatch")
    spec = get_limb(BENCH_LIMB)
    state = JointState(name=list(spec.dof_names), position=random_poses(spec, 1)[0].tolist())
    check = CheckPose.Request(state=state, with_gradient=True)
    batch = CheckBatch.Request(limb=BENCH_LIMB, positions=float_array(random_poses(spec, 10_000)), with_gradient=True)
    for service, request in (("check_pose", check), ("check_batch", batch)):
        answer = client.call(service, request, timeout=30.0)
        if not answer.success:
            raise RuntimeError(f"{service} refused the benchmark request: {answer.message}")
    single = timings(lambda: client.call("check_pose", check), 300 if quick else 2000, warmup=20)
    batch_seconds = timings(lambda: client.call("check_batch", batch, timeout=30.0), 5 if quick else 20)
    return {
        "one": [Figure("DDS CheckPose round trip, p50", np.percentile(single, 50) * 1e3, "ms", 2.0),
                Figure("DDS CheckPose round trip, p99", np.percentile(single, 99) * 1e3, "ms", 10.0)],
        "batch": [Figure("DDS CheckBatch round trip, median", np.median(batch_seconds) * 1e3, "ms", 100.0)],
    }  # fmt: skip


def bench_start(domain_id: int, parameters: dict[str, str]) -> tuple[list[Figure], NodeProcess, LimitsClient]:
    """Launch to the first answer: a bare rclpy node's empty service, then the node (left running for the
    DDS figures, with its client)."""
    progress("the start: a bare rclpy node, then human_limits_node")
    launched = time.monotonic()
    empty = subprocess.Popen(ended_with_parent([sys.executable, "-c", EMPTY_SERVICE]), env=child_environment(domain_id))
    bare_client = LimitsClient(f"/{EMPTY_NODE}", client_name="human_limits_bench_empty_client")
    try:
        call_service(bare_client, Trigger, "empty", Trigger.Request(), timeout=60.0)
        bare = time.monotonic() - launched
    finally:
        bare_client.close()
        empty.send_signal(signal.SIGINT)
        empty.wait(10.0)
    process = NodeProcess(domain_id, parameters)
    client = LimitsClient(client_name="human_limits_bench")
    answer, seconds = first_answer(process, client)
    if not answer.success:
        raise RuntimeError(f"check_pose refused the benchmark's first request: {answer.message}")
    return [Figure("bare rclpy node: launch to an empty service's answer", bare, "s"),
            Figure("human_limits_node: launch to the first CheckPose answer", seconds, "s", START_TARGET),
            Figure("  the node's start / the bare node's", seconds / bare, "x")], process, client  # fmt: skip


def bench_first_ik(client: LimitsClient, network_directory: str) -> list[Figure]:
    """Each limb's first SolveIK round trip beside its second, to the same target (the neutral pose's end point)."""
    progress("DDS: each limb's first SolveIK, then its second")
    figures = []
    for limb in LIMBS:
        model = load_limb_model(limb, network_directory or None)
        point = model.end_point(model.spec.neutral[None], jacobian=False)[0][0]
        request = SolveIK.Request(limb=limb, target=Point(x=point[0], y=point[1], z=point[2]), enforce_limits=True)
        seconds = []
        for _ in range(2):
            started = time.monotonic()
            answer = client.call("solve_ik", request, timeout=30.0)
            seconds.append(time.monotonic() - started)
            if not answer.success:
                raise RuntimeError(f"solve_ik refused the benchmark's {limb} request: {answer.message}")
        figures += [Figure(f"{limb} first SolveIK round trip", seconds[0] * 1e3, "ms"),
                    Figure(f"{limb}   / its second", seconds[0] / seconds[1], "x")]  # fmt: skip
    return figures


def bench_joint_states(client: LimitsClient, seconds: float, publish_rate: float) -> list[Figure | str]:
    """Intervals of joint_states at the subscriber, and the time from each stamp (its tick's time on the
    simulator's grid) to the message's arrival: the loop's lateness and DDS together."""
    progress(f"DDS: joint_states for {seconds:g} s")
    arrivals, lateness = [], []

    def record(message: JointState) -> None:
        arrivals.append(time.monotonic())
        lateness.append(time.time() - (message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec))

    subscription = client.node.create_subscription(JointState, "/joint_states", record, 10)
    time.sleep(seconds)
    client.node.destroy_subscription(subscription)
    if len(arrivals) < 3:
        return [f"only {len(arrivals)} messages in {seconds:g} s"]
    period = 1.0 / publish_rate
    deviation = np.abs(np.diff(arrivals) - period) * 1e3
    late = np.array(lateness) * 1e3
    return [Figure("rate at the subscriber", (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]), "Hz"),
            Figure(f"arrival jitter |interval - {period * 1e3:g} ms|, p50", np.median(deviation), "ms"),
            Figure(f"arrival jitter |interval - {period * 1e3:g} ms|, p99", np.percentile(deviation, 99), "ms"),
            Figure(f"arrival jitter |interval - {period * 1e3:g} ms|, max", deviation.max(), "ms"),
            Figure("stamp to arrival, p50", np.median(late), "ms"),
            Figure("stamp to arrival, p99", np.percentile(late, 99), "ms"),
            Figure("stamp to arrival, max", late.max(), "ms")]  # fmt: skip


def bench_over_dds(domain_id: int, network_directory: str, quick: bool) -> tuple[list, dict, list]:
    """The node's start, its services and its joint_states, the node on ``domain_id`` and this process its client."""
    os.environ.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")  # before init
    parameters = {"network_directory": network_directory} if network_directory else {}
    rclpy.init(domain_id=domain_id)
    try:
        start, process, client = bench_start(domain_id, parameters)
        try:
            client.wait(30.0)
            start += bench_first_ik(client, network_directory)
            services = bench_services(client, quick)
            joint_states = bench_joint_states(client, 3.0 if quick else 10.0, publish_rate=PUBLISH_RATE)
        finally:
            client.close()
            process.stop()
    finally:
        rclpy.try_shutdown()
    return start, services, joint_states


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    parser.add_argument("--network-directory", default="", help="networks to use (default: the shipped ones)")
    parser.add_argument("--bodies", action="store_true",
                        help="instead: the latency of 10 tracked ROS4HRI bodies at 30 Hz, beside a relay's")
    parser.add_argument("--urdf", default="", help="with --bodies: ROS4HRI's model expanded for body b1 (default: "
                        "expand human-tpl.xacro from ../shared/models with xacro)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.urdf and not args.bodies:
        parser.error("--urdf is read only with --bodies")
    try:  # what the runs need, before they start: one line, not a traceback minutes in
        for limb in LIMBS:
            load_limb_model(limb, args.network_directory or None)
        if args.urdf and not Path(args.urdf).is_file():
            raise ValueError(f"--urdf {args.urdf}: no such file")
    except (ModelError, ValueError) as error:
        print(f"human-limits-bench: {error}", file=sys.stderr)
        return 2
    if args.bodies:
        with reserved_domain() as domain_id, tempfile.TemporaryDirectory() as scratch:
            return bench_bodies.main(args.urdf, args.network_directory, args.quick, domain_id, Path(scratch))
    in_process = bench_in_process(args.network_directory or None, args.quick)
    oracle = bench_oracle(args.quick)
    simulator = bench_simulator(args.network_directory or None, args.quick)
    projection = bench_projection(args.network_directory or None, args.quick)
    with reserved_domain() as domain_id:
        start, services, joint_states = bench_over_dds(domain_id, args.network_directory, args.quick)
    print(f"human_limits benchmark{' (--quick)' if args.quick else ''}: the node in its default configuration "
          f"(simulating at {PUBLISH_RATE:g} Hz); node and client share {os.cpu_count()} cores")  # fmt: skip
    missed = print_section(f"one {BENCH_LIMB} pose with gradient", services["one"] + in_process["one"])
    missed += print_section(f"10,000 {BENCH_LIMB} poses with gradients", services["batch"] + in_process["batch"])
    missed += print_section(f"100,000 {BENCH_LIMB} poses with gradients", in_process["large"])
    missed += print_section("the oracle's own labels", oracle)
    missed += print_section("simulator", simulator)
    missed += print_section("projection to the safety margin", projection)
    missed += print_section("joint_states published by the node's simulator", joint_states)
    missed += print_section("the node's start", start)
    print("all targets met" if not missed else f"targets missed: {len(missed)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
