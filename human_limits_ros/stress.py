"""``human-limits-stress`` (``make stress``): N clients and a fuzzer against a node of its own, for a bounded time.

Starts ``human_limits_node`` in its default configuration on a private ROS domain, loopback only, then
runs ``--clients`` client processes (each waits for its answer, 5 s at most, before its next request:
mostly CheckPose, some CheckBatch of 500 poses, projections and IK) and one fuzzing process (malformed
requests to all four services, malformed ``~/effort_command``) for ``--seconds`` after ``--warmup``.
Prints answered / refused / lost per service, latency p50 / p99, the joint_states rate (from stamps and
at the subscriber) and the node's RSS (with its simulation process) after warm-up, every 30 s and at the
end. Exit status 1 if a request was lost, joint_states fell below 99 % of nominal, the RSS grew by more
than 5 % or the node died. Why and what it found: docs/reliability.md.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import Point
from sensor_msgs.msg import JointState

from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK

from .cli import LimitsClient, NodeUnavailable, refused_as_busy
from .limbs import LIMBS
from .messages import float_array
from .parameters import PARAMETERS_BY_NAME
from .testing import Recorder, copy_networks, process_tree, reserved_domain, running_node

TIMEOUT = 5.0  # s a client waits for an answer; none by then = lost
NOMINAL_RATE = PARAMETERS_BY_NAME["simulate.publish_rate"].default  # Hz, of the default configuration
BATCH = 500  # poses of the clients' CheckBatch requests
MAX_BATCH = PARAMETERS_BY_NAME["max_batch_size"].default  # of the default configuration
RSS_PERIOD = 30.0  # s between the node's RSS samples
MAX_GROWTH = 5.0  # % the node's RSS may grow from the end of the warm-up to the end
OUTCOMES = ("answered", "refused", "busy", "lost")  # busy: refused because the node had no turn for it in time


def load_request(rng: np.random.Generator) -> tuple[str, object]:
    """A well-formed request, drawn as a client mix: 85 % CheckPose, 10 % CheckBatch, 3 % projection, 2 % IK."""
    limb = LIMBS[str(rng.choice(list(LIMBS)))]
    draw = rng.random()
    if draw < 0.85:
        state = JointState(name=list(limb.dof_names), position=limb.sample_box(1, rng)[0].tolist())
        return "check_pose", CheckPose.Request(state=state, with_gradient=bool(rng.random() < 0.5))
    if draw < 0.95:
        poses = float_array(limb.sample_box(BATCH, rng))
        return "check_batch", CheckBatch.Request(limb=limb.name, positions=poses, with_gradient=True)
    if draw < 0.98:
        state = JointState(name=list(limb.dof_names), position=limb.sample_box(1, rng)[0].tolist())
        return "project_pose", ProjectPose.Request(state=state)
    target = Point(x=float(rng.uniform(-0.5, 0.5)), y=float(rng.uniform(-0.6, 0.1)), z=float(rng.uniform(-0.5, 0.5)))
    return "solve_ik", SolveIK.Request(limb=limb.name, target=target)


ODD_NUMBERS = (np.nan, np.inf, -np.inf, 1e300, -1e300, 5e-324, 0.0, -0.0, 1e-310, 3.0, -7.0)
ODD_NAMES = ("", "left_elbow", "x" * 10_000, "ellbogen_ü_☃", "left_elbow\0", "/", "right_knee", "nobody")


def odd_values(rng: np.random.Generator, count: int) -> list[float]:
    """``count`` values, each either ordinary or one of ODD_NUMBERS."""
    return [float(rng.choice(ODD_NUMBERS)) if rng.random() < 0.5 else float(rng.normal()) for _ in range(count)]


def odd_names(rng: np.random.Generator) -> list[str]:
    """A limb's names, with one of: a name dropped, duplicated, replaced by an odd one, or odd names only."""
    names = list(LIMBS[str(rng.choice(list(LIMBS)))].dof_names)
    kind = rng.integers(4)
    if kind == 0:
        names.pop(int(rng.integers(len(names))))
    elif kind == 1:
        names.append(names[0])
    elif kind == 2:
        names[int(rng.integers(len(names)))] = str(rng.choice(ODD_NAMES))
    else:
        names = [str(rng.choice(ODD_NAMES)) for _ in range(int(rng.integers(0, 5)))]
    return names


def fuzz_request(rng: np.random.Generator) -> tuple[str, object]:
    """A malformed request to one of the four services: odd names, values, lengths, batch sizes, margins, targets."""
    service = str(rng.choice(["check_pose", "check_batch", "project_pose", "solve_ik"]))
    names = odd_names(rng)
    length = len(names) + int(rng.choice([0, 0, -1, 1]))
    state = JointState(name=names, position=odd_values(rng, max(0, length)))
    margin = [] if rng.random() < 0.3 else odd_values(rng, 1)  # float64[<=1]: a longer one cannot be sent
    limb = str(rng.choice([*LIMBS, "", "tail", "left_arm" * 50]))
    if service == "check_pose":
        return service, CheckPose.Request(state=state, with_gradient=bool(rng.random() < 0.5))
    if service == "project_pose":
        return service, ProjectPose.Request(state=state, margin=margin)
    if service == "check_batch":
        size = int(rng.choice([0, 1, 3, 4, 4 * 1000 + 1, 4 * 250, 4 * (MAX_BATCH + 1)]))
        positions = np.full(size, float(rng.choice(ODD_NUMBERS)))
        positions[rng.random(size) < 0.5] = 0.1
        return service, CheckBatch.Request(limb=limb, positions=float_array(positions),
                                           with_gradient=bool(rng.random() < 0.5))  # fmt: skip
    x, y, z = odd_values(rng, 3)
    initial = [] if rng.random() < 0.4 else odd_values(rng, int(rng.choice([3, 4, 5])))
    return service, SolveIK.Request(limb=limb, target=Point(x=x, y=y, z=z), initial_positions=initial,
                                    enforce_limits=bool(rng.random() < 0.7), margin=margin)  # fmt: skip


def odd_effort(rng: np.random.Generator) -> JointState:
    names = odd_names(rng)
    return JointState(name=names, effort=odd_values(rng, max(0, len(names) + int(rng.choice([0, -1, 1])))))


def client_process(index: int, fuzz: bool, warmup: float, seconds: float, results: multiprocessing.Queue) -> None:
    """One client (or the fuzzer) calling until warm-up plus ``seconds`` are over; puts its tally on ``results``:
    {service: {outcome: count}} and {service: [latency s]} of the requests sent after the warm-up."""
    rclpy.init()
    client = LimitsClient(client_name=f"human_limits_stress_{'fuzz' if fuzz else index}")
    tally: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys(OUTCOMES, 0))
    latencies: dict[str, list[float]] = defaultdict(list)
    try:
        client.wait(30.0)
        efforts = client.node.create_publisher(JointState, f"{client.target}/effort_command", 10)
        rng = np.random.default_rng(index)
        begin = time.monotonic() + warmup
        end = begin + seconds
        while time.monotonic() < end:
            service, request = fuzz_request(rng) if fuzz else load_request(rng)
            if fuzz and rng.random() < 0.1:
                efforts.publish(odd_effort(rng))
            sent = time.monotonic()
            try:
                answer = client.call(service, request, TIMEOUT)
                outcomes = ["answered"] if answer.success else ["refused"]
                outcomes += ["busy"] if refused_as_busy(answer) else []
            except NodeUnavailable:
                outcomes = ["lost"]
            if sent >= begin:
                key = f"fuzz {service}" if fuzz else service
                for outcome in outcomes:
                    tally[key][outcome] += 1
                latencies[key].append(time.monotonic() - sent)
    finally:
        results.put((dict(tally), dict(latencies)))
        client.close()
        rclpy.try_shutdown()


def rss_mb(pid: int) -> float:
    """The resident set of a process and its descendants, MB (/proc)."""
    total = 0
    for process in process_tree(pid):
        lines = Path(f"/proc/{process}/status").read_text().splitlines()
        total += sum(int(line.split()[1]) for line in lines if line.startswith("VmRSS:"))
    return total / 1024


def stress(clients: int, seconds: float, warmup: float, fuzz: bool = True) -> dict:
    """Run the load against a node of its own; the figures ``report`` prints."""
    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    with (reserved_domain() as domain, tempfile.TemporaryDirectory() as scratch,
          running_node(domain, copy_networks(Path(scratch) / "n")) as node):  # fmt: skip
        os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")  # the workers'
        rclpy.init(domain_id=domain)
        watcher = LimitsClient(client_name="human_limits_stress_watcher")
        try:
            watcher.wait(30.0)
            for limb in LIMBS:  # the first IK of a network draws its anchor poses (docs/reliability.md): once
                watcher.call("solve_ik", SolveIK.Request(limb=limb, target=Point(x=0.1, y=-0.3, z=0.1)), 30.0)
            states = Recorder(watcher.node, JointState, "/joint_states", depth=1000)
            workers = [context.Process(target=client_process, args=(index, False, warmup, seconds, results))
                       for index in range(clients)]  # fmt: skip
            if fuzz:
                workers.append(context.Process(target=client_process, args=(clients, True, warmup, seconds, results)))
            for worker in workers:
                worker.start()
            time.sleep(warmup + 1.0)  # the workers' own start, then their warm-up
            rss, first, began = [rss_mb(node.process.pid)], len(states.messages), time.monotonic()
            while (left := began + seconds - 1.0 - time.monotonic()) > 0:
                time.sleep(min(RSS_PERIOD, left))
                rss.append(rss_mb(node.process.pid))
            window = states.messages[first:]
            tallies = [results.get(timeout=60.0) for _ in workers]
            for worker in workers:
                worker.join(30.0)
            alive = node.process.poll() is None and watcher.call("check_pose", plain_request()).success
        finally:
            watcher.close()
            rclpy.try_shutdown()
    return {"tallies": tallies, "window": window, "rss": rss, "alive": alive, "seconds": seconds}


def plain_request() -> CheckPose.Request:
    arm = LIMBS["left_arm"]
    return CheckPose.Request(state=JointState(name=list(arm.dof_names), position=arm.neutral.tolist()))


def report(figures: dict, min_rate: float = 0.99 * NOMINAL_RATE, max_growth: float = MAX_GROWTH
           ) -> tuple[list[str], bool]:  # fmt: skip
    """The table's lines and whether the run passed (nothing lost, joint_states by their stamps at least
    ``min_rate``, the node's RSS grown by at most ``max_growth`` %, node alive)."""
    counts: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys(OUTCOMES, 0))
    latencies: dict[str, list[float]] = defaultdict(list)
    for tally, latency in figures["tallies"]:
        for service, outcome in tally.items():
            for key, count in outcome.items():
                counts[service][key] += count
        for service, values in latency.items():
            latencies[service] += values
    lines = ["| service | answered | refused (of them busy) | lost | latency p50 / p99 |",
             "| --- | --- | --- | --- | --- |"]
    for service in sorted(counts):
        p50, p99 = np.percentile(latencies[service], [50, 99]) * 1e3
        row = counts[service]
        lines.append(f"| {service} | {row['answered']:,} | {row['refused']:,} ({row['busy']:,}) | {row['lost']} | "
                     f"{p50:.1f} / {p99:.1f} ms |")  # fmt: skip
    window = figures["window"]
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in window])
    arrivals = np.array([arrived for arrived, _ in window])
    by_stamps = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0
    at_subscriber = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if len(arrivals) > 2 else 0.0
    rss = figures["rss"]
    growth = 100 * (rss[-1] / rss[0] - 1)
    samples = f"; every {RSS_PERIOD:g} s: {', '.join(f'{value:.0f}' for value in rss)} MB" if len(rss) > 2 else ""
    lost = sum(row["lost"] for row in counts.values())
    lines += ["", f"joint_states: {by_stamps:.2f} Hz by their stamps, {at_subscriber:.2f} Hz at the subscriber "
                  f"(nominal {NOMINAL_RATE:g}); {len(stamps):,} messages in {figures['seconds']:g} s",
              f"node RSS (with its simulation process): {rss[0]:.1f} MB after warm-up, {rss[-1]:.1f} MB at the end "
              f"({growth:+.1f} %){samples}",
              f"lost: {lost}; the node {'alive and answering' if figures['alive'] else 'DEAD or silent'}"]  # fmt: skip
    passed = lost == 0 and by_stamps >= min_rate and growth <= max_growth and figures["alive"]
    return lines, passed


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="human-limits-stress", description=__doc__.replace("``", ""),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--clients", type=int, default=8, help="client processes (default 8)")
    parser.add_argument("--seconds", type=float, default=60.0, help="measured seconds after the warm-up (default 60)")
    parser.add_argument("--warmup", type=float, default=10.0, help="seconds of load before measuring (default 10)")
    parser.add_argument("--no-fuzz", action="store_true", help="no fuzzing process")
    parser.add_argument("--min-rate", type=float, default=0.99 * NOMINAL_RATE,
                        help="joint_states rate by their stamps (Hz) the run must keep to pass (default 99 %% of "
                             "nominal; 0: report it only)")  # fmt: skip
    parser.add_argument("--max-growth", type=float, default=MAX_GROWTH,
                        help="%% the node's RSS may grow after the warm-up for the run to pass "
                             "(default %(default)g)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.clients < 0 or not 2.0 <= args.seconds <= 3600.0 or args.warmup < 0:
        parser.error("--clients >= 0, --seconds in [2, 3600], --warmup >= 0")
    print(f"human-limits-stress: {args.clients} clients{'' if args.no_fuzz else ' + a fuzzer'}, "
          f"{args.warmup:g} s warm-up, {args.seconds:g} s measured", flush=True)  # fmt: skip
    figures = stress(args.clients, args.seconds, args.warmup, fuzz=not args.no_fuzz)
    lines, passed = report(figures, args.min_rate, args.max_growth)
    print("\n".join(lines))
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
