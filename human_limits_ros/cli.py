"""``human-limits``: call a running human_limits node from a shell, for users without the ros2 tool.

    human-limits check left_shoulder_z=0.1 left_shoulder_x=0.2 left_shoulder_y=0 left_elbow=1.2
    human-limits ik left_arm 0.1 -0.3 -0.2
    human-limits project left_shoulder_z=0.1 left_shoulder_x=3 left_shoulder_y=0 left_elbow=1.2
    human-limits watch
    human-limits audit recording/ --urdf human_b1.urdf --id b1

Joint names are the node's (its joints.<limb> mapping, or its URDF's joints). ``--json``
prints the answer as JSON instead. ``audit`` needs no node: it judges a rosbag2 recording
offline (human_limits_ros.audit; exit status 2 if it cannot). ``watch`` echoes the simulated joint_states with C per
limb, asked of the node's ~/check_pose: the node's own numbers, and a CLI that
starts without numba or the models.

Exit status: 0 success, 1 the node answered success: false (a refused
request, its reason on stderr; or an IK or projection that fell short, its
pose printed), 2 bad command line, 3 no node answered in time.
"""

from __future__ import annotations

import argparse
import array
import contextlib
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import rclpy
from geometry_msgs.msg import Point
from rclpy.exceptions import InvalidHandle, NameValidationException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.expand_topic_name import expand_topic_name
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_full_topic_name import validate_full_topic_name
from sensor_msgs.msg import JointState

from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK

from .messages import check_verdict, radians_and_degrees

DEFAULT_NODE = "/human_limits"
DEFAULT_TIMEOUT = 5.0  # s a command waits for the node (--timeout), and LimitsClient.call
SERVICES = {"check_pose": CheckPose, "check_batch": CheckBatch, "project_pose": ProjectPose, "solve_ik": SolveIK}
EXIT_REFUSED, EXIT_UNAVAILABLE = 1, 3  # 2: a bad command line (argparse)
# rmw_fastrtps (Jazzy) sends every response of a service to all of its clients, and a client keeps only its
# newest 10 unread ones by default: under load it would lose its own answer among the others'. The node's
# services queue their requests as deep (docs/reliability.md).
SERVICE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)  # fmt: skip


SPIN_PERIOD = 0.1  # s: the slices executors spin in (spin_until): a close or Ctrl-C acts between them
# s of slices that all raise InvalidHandle before spin_until raises it; the longest such run measured under the
# test's churn lasted 0.37 s alone, 0.47 s with three churns side by side on two cores (docs/reliability.md)
RACE_WINDOW = 5.0
FIRST_ANSWER_WAIT = 1.0  # s: a first request unanswered this long is sent again; also how often call checks
BUSY = "node busy: "  # how the node's refusal of a heavy request without a turn begins
DISCOVERY_POLL = 0.05  # s: how often ``wait`` looks whether a service is discovered
# s (32 years): the longest wait a --timeout or watch's 1/--rate may ask for. threading's waits overflow beyond
# threading.TIMEOUT_MAX (9.2e9 s), time.sleep sooner: its deadline (the monotonic clock + the wait) must fit too
LONGEST_WAIT = 1e9


def checked_timeout(timeout: float) -> float:
    """``timeout`` if it is a finite number of seconds > 0 (at most LONGEST_WAIT), else ValueError: a NaN
    deadline never passes (``call`` would send requests forever) and an infinite one overflows a wait."""
    if not 0.0 < timeout <= LONGEST_WAIT:  # NaN fails both
        raise ValueError(f"a timeout must be a finite number of seconds > 0 (at most {LONGEST_WAIT:.3g}), "
                         f"got {timeout!r}")  # fmt: skip
    return timeout


def poll(condition: Callable[[], Any], timeout: float, period: float = 0.05) -> bool:
    """Whether ``condition()`` became true within ``timeout`` s, asked every ``period`` s: for states no event
    signals, such as the ROS graph's (a service discovered, a subscriber matched) and other processes'."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(period)
    return True


def spin_until(executor: Executor, done: Callable[[], bool]) -> None:
    """Spin ``executor`` in SPIN_PERIOD slices until ``done()``. A close or a signal then takes effect between
    slices: shutting an executor down under a running spin races rclpy's teardown of its guard conditions,
    and rclpy's own signal thread does the same (docs/reliability.md, "Stopping").

    A slice that raises InvalidHandle is skipped: another thread destroyed an entity while the executor built
    its wait set (rclpy 7.1 re-enters a QoS event handler it has taken in; rclpy#1206, #1284). The entity has
    left its node by then, and the next slice builds its wait set without it (docs/reliability.md). Slices
    that all raise for RACE_WINDOW are no race but an entity left destroyed in its node: raised."""
    raising_since = None
    while not done():
        try:
            executor.spin_once(timeout_sec=SPIN_PERIOD)
            raising_since = None
        except InvalidHandle:
            now = time.monotonic()
            raising_since = now if raising_since is None else raising_since
            if now - raising_since > RACE_WINDOW:
                raise


def refused_as_busy(response: Any) -> bool:
    """The node's answer to a heavy request that found no turn (node.py, ``_heavy``)."""
    return not response.success and response.message.startswith(BUSY)


def settled(copies: Sequence[Any]) -> Any | None:
    """The answer to a request sent as ``copies`` (futures): the first one that is not a busy refusal, else,
    once every copy is answered, the last refusal; None while a copy may still bring a result. A repeat
    is refused as busy while the first copy holds the node's turn: that refusal is not the answer."""
    answers = [copy.result() for copy in copies if copy.done()]
    result = next((answer for answer in answers if not refused_as_busy(answer)), None)
    return result if result is not None or len(answers) < len(copies) else answers[-1]


class NodeUnavailable(RuntimeError):
    """No human_limits node answered in time."""


def qualified_name(node: str) -> str:
    """'human_limits' or 'ns/human_limits' -> '/human_limits', '/ns/human_limits'."""
    return "/" + node.strip("/")


class LimitsClient:
    """Clients of one human_limits node's services, for this CLI, the benchmark and the tests.

    Owns a private rclpy node whose executor spins in a background thread: a blocking ``call``
    then costs one round trip (a call that spun the executor itself measured ~3x slower here),
    and subscriptions made on ``self.node`` are served meanwhile.
    """

    def __init__(self, node: str = DEFAULT_NODE, client_name: str | None = None) -> None:
        self.target = qualified_name(node)
        self.node: Node = rclpy.create_node(client_name or f"human_limits_cli_{os.getpid()}")
        self._clients = {name: self.node.create_client(kind, f"{self.target}/{name}", qos_profile=SERVICE_QOS)
                         for name, kind in SERVICES.items()}  # fmt: skip
        self._answered: set[str] = set()  # services that have answered this client
        self._executor = SingleThreadedExecutor()
        self._executor.add_node(self.node)
        self._closing = threading.Event()
        self._spinner = threading.Thread(target=self._spin, name="human_limits_client", daemon=True)
        self._spinner.start()

    def _spin(self) -> None:
        with contextlib.suppress(ExternalShutdownException):  # the context may shut down under the spin
            spin_until(self._executor, self._closing.is_set)

    def wait(self, timeout: float, services: Sequence[str] = tuple(SERVICES)) -> None:
        """Block until the services are discovered, or raise NodeUnavailable after ``timeout`` s."""
        self._wait_until(time.monotonic() + checked_timeout(timeout), timeout, services)

    def _wait_until(self, deadline: float, timeout: float, services: Sequence[str]) -> None:
        """``wait`` up to ``deadline`` (monotonic), every DISCOVERY_POLL s: rclpy's wait_for_service sleeps in
        quarters of a second and so overruns a deadline by up to one."""
        context = self.node.context
        for name in services:
            client = self._clients[name]
            poll(lambda client=client: client.service_is_ready() or not context.ok(), deadline - time.monotonic(),
                 DISCOVERY_POLL)  # fmt: skip
            if not client.service_is_ready():
                raise NodeUnavailable(self._unavailable(f"{self.target}/{name} is not offered", timeout))

    def call(self, service: str, request: Any, timeout: float = DEFAULT_TIMEOUT) -> Any:
        """The node's response, or NodeUnavailable if the service is absent or silent for ``timeout`` s: one
        deadline for the service's discovery and its answer together. ValueError for a timeout that is not a
        finite number > 0 (``checked_timeout``).

        The request is sent again (within ``timeout``) when it cannot be answered any more: until a service
        has answered this client once, after FIRST_ANSWER_WAIT s (discovery reports a service once its
        request reader matches ours, and a response sent before its writer matches our reader is lost),
        and whenever the number of the service's servers changes while we wait (the node died, or a new
        one came under its name: a request the dead one took is never answered). Checked every
        FIRST_ANSWER_WAIT s; docs/reliability.md. Every request of the node is a query, so a repeat changes
        nothing but the load; the copies still with a live server stay pending, and the first answer that
        is not a busy refusal is the result (``settled``)."""
        deadline = time.monotonic() + checked_timeout(timeout)
        client, name = self._clients[service], f"{self.target}/{service}"
        if not client.service_is_ready():
            self._wait_until(deadline, timeout, (service,))
        answered = threading.Event()

        def send() -> Any:
            sent = client.call_async(request)
            sent.add_done_callback(lambda _: answered.set())
            return sent

        copies, servers = [send()], self.node.count_services(name)
        while True:
            answered.clear()  # before looking, so that an answer arriving meanwhile ends the wait below
            if (answer := settled(copies)) is not None or (remaining := deadline - time.monotonic()) <= 0:
                break
            if any(copy.done() for copy in copies):  # a busy refusal came back: the answers reach us, repeat no more
                self._answered.add(service)
            if answered.wait(min(remaining, FIRST_ANSWER_WAIT)):
                continue
            now_serving = self.node.count_services(name)
            if now_serving != servers:  # the copies the old servers took are never answered
                for copy in copies:
                    client.remove_pending_request(copy)
                copies, servers = [send()], now_serving
            elif service not in self._answered:  # the first copy may be lost, or still running: wait for either
                copies.append(send())
        for copy in copies:
            if not copy.done():
                client.remove_pending_request(copy)
        if answer is None:
            raise NodeUnavailable(self._unavailable(f"{name} did not answer", timeout))
        self._answered.add(service)
        return answer

    def _unavailable(self, what: str, timeout: float) -> str:
        domain = os.environ.get("ROS_DOMAIN_ID", "0")
        return f"{what} within {timeout:g} s: is human_limits_node running (ROS_DOMAIN_ID={domain})?"

    def close(self) -> None:
        self._closing.set()
        self._spinner.join(timeout=2.0)
        self._executor.shutdown()
        self.node.destroy_node()


# ---------------------------------------------------------------------------------------------------------
# Output.


def message_to_dict(message: Any) -> Any:
    """A ROS message as plain JSON-able data (there is no rosidl_runtime_py among the wheels)."""
    if hasattr(message, "get_fields_and_field_types"):
        return {name: message_to_dict(getattr(message, name)) for name in message.get_fields_and_field_types()}
    if isinstance(message, array.array | list | tuple):
        return [message_to_dict(item) for item in message]
    return message


def format_check(check: Any, velocities: dict[str, float] | None = None) -> str:
    """A LimbCheck for people: the verdict line, then one line per joint."""
    lines = [f"{check.limb}: {check_verdict(check)} (C = {radians_and_degrees(check.value)}, "
             f"safety margin {radians_and_degrees(check.safety_margin)})"]  # fmt: skip
    gradient = list(check.gradient) or [None] * len(check.joint_names)
    for name, position, slope in zip(check.joint_names, check.positions, gradient, strict=True):
        line = f"  {name:<24} {position:+9.4f} rad ({math.degrees(position):+8.2f}°)"
        if velocities is not None:
            line += f"  {velocities.get(name, math.nan):+9.4f} rad/s"
        if slope is not None:
            line += f"  dC/dq {slope:+.4f}"
        lines.append(line)
    return "\n".join(lines)


def print_answer(response: Any, as_json: bool, body: str) -> int:
    """Print a service answer as JSON, or as ``body`` (empty: the node refused, and its message goes to stderr).

    The exit status says whether the node reported success; an IK that fell short still prints its pose."""
    if as_json:
        print(json.dumps(message_to_dict(response)))
    elif body:
        print(body)
    else:
        print(f"refused: {response.message}", file=sys.stderr)
    return 0 if response.success else EXIT_REFUSED


# ---------------------------------------------------------------------------------------------------------
# Commands.


def joint_values(pairs: Sequence[str]) -> JointState:
    """name=value arguments (radians) as a JointState."""
    state = JointState()
    for pair in pairs:
        name, sep, text = pair.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = None
        if not sep or not name or value is None:
            raise argparse.ArgumentTypeError(f"expected name=radians, got {pair!r}")
        state.name.append(name)
        state.position.append(value)
    return state


def run_check(client: LimitsClient, args: argparse.Namespace) -> int:
    request = CheckPose.Request(state=joint_values(args.joints), with_gradient=args.gradient)
    response = client.call("check_pose", request, args.timeout)
    body = "\n".join(format_check(check) for check in response.limbs)
    return print_answer(response, args.json, body and f"{body}\n{'all valid' if response.valid else 'NOT all valid'}")


def run_project(client: LimitsClient, args: argparse.Namespace) -> int:
    margin = [] if args.margin is None else [args.margin]
    request = ProjectPose.Request(state=joint_values(args.joints), margin=margin)
    response = client.call("project_pose", request, args.timeout)
    body = "\n".join(format_check(check) for check in response.limbs)
    return print_answer(response, args.json, body and f"{response.message}\n{body}")


def run_ik(client: LimitsClient, args: argparse.Namespace) -> int:
    request = SolveIK.Request(
        limb=args.limb, target=Point(x=args.x, y=args.y, z=args.z), initial_positions=args.initial or [],
        enforce_limits=not args.box_only, margin=[] if args.margin is None else [args.margin],
    )  # fmt: skip
    response = client.call("solve_ik", request, args.timeout)
    joints = "\n".join(f"  {name:<24} {q:+9.4f} rad ({math.degrees(q):+8.2f}°)"
                       for name, q in zip(response.joint_names, response.positions, strict=True))  # fmt: skip
    return print_answer(response, args.json, joints and f"{args.limb}: {response.message}\n{joints}")


def run_watch(client: LimitsClient, args: argparse.Namespace) -> int:
    """Echo joint_states with each limb's C (from ~/check_pose), at most ``--rate`` times a second."""
    topic = args.topic or f"{client.target.rsplit('/', 1)[0]}/joint_states"
    newest: list[JointState] = []  # the newest message not printed yet, if any
    arrived = threading.Condition()

    def keep_newest(message: JointState) -> None:
        with arrived:
            newest[:] = [message]
            arrived.notify()

    client.node.create_subscription(JointState, topic, keep_newest, 10)
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    printed, next_print = 0, 0.0
    while args.count <= 0 or printed < args.count:
        time.sleep(max(0.0, next_print - time.monotonic()))
        with arrived:
            if not arrived.wait_for(lambda: newest, args.timeout):
                raise NodeUnavailable(f"no message on {topic} within {args.timeout:g} s: is the node simulating?")
            state = newest.pop()
        response = client.call("check_pose", CheckPose.Request(state=state), args.timeout)
        stamp = state.header.stamp.sec + 1e-9 * state.header.stamp.nanosec
        if args.json:
            print(json.dumps({"stamp": stamp, "state": message_to_dict(state), "check": message_to_dict(response)}))
        elif response.success:
            velocities = dict(zip(state.name, state.velocity, strict=False))
            print(f"--- {topic} stamp {stamp:.3f}")
            print("\n".join(format_check(check, velocities) for check in response.limbs))
        else:
            print(f"--- {topic} stamp {stamp:.3f}: check refused: {response.message}")
        sys.stdout.flush()
        printed, next_print = printed + 1, time.monotonic() + period
    return 0


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def timeout_value(text: str) -> float:
    """--timeout: seconds, a finite number > 0 (checked_timeout)."""
    try:
        return checked_timeout(_number(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, a finite number > 0 (at most {LONGEST_WAIT:.3g}), "
                                         f"got {text!r}") from None  # fmt: skip


def rate_value(text: str) -> float:
    """watch's --rate: prints per second whose period a sleep can take, or 0 (as inf: every message)."""
    value = _number(text)
    if not (value == 0.0 or value >= 1.0 / LONGEST_WAIT):  # NaN and negative rates fail
        raise argparse.ArgumentTypeError(f"expected prints per second, a number > 0 (at least {1.0 / LONGEST_WAIT:.3g})"
                                         f", or 0 for every message, got {text!r}")  # fmt: skip
    return value


def count_value(text: str) -> int:
    """watch's --count: 0 (never stop) or a number of prints."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number of prints >= 0 (0: never stop), got {text!r}")
    return value


def _name_problem(error: Exception) -> str:
    """rclpy's complaint about a name, on one line: the reason, without its caret drawing or C source."""
    reason = str(error).splitlines()[0].split(", at /")[0].rstrip(":")
    return reason.split(": ", 1)[1] if reason.startswith("Invalid ") and ": " in reason else reason


def node_value(text: str) -> str:
    """--node: a name whose services' names rclpy accepts (an invalid one raises when the client is made)."""
    try:
        validate_full_topic_name(expand_topic_name(f"{qualified_name(text)}/check_pose", "human_limits_cli", "/"),
                                 is_service=True)  # fmt: skip
    except (NameValidationException, ValueError) as error:
        raise argparse.ArgumentTypeError(f"{text!r} is not a node name ({_name_problem(error)})") from None
    return text


def topic_value(text: str) -> str:
    """watch's --topic: a topic name rclpy accepts (relative names are the node's namespace's, the root)."""
    try:
        validate_full_topic_name(expand_topic_name(text, "human_limits_cli", "/"))
    except (NameValidationException, ValueError) as error:
        raise argparse.ArgumentTypeError(f"{text!r} is not a topic name ({_name_problem(error)})") from None
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="human-limits", description=__doc__.replace("``", ""),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--node", type=node_value, default=DEFAULT_NODE,
                        help=f"the node's name with namespace (default {DEFAULT_NODE})")  # fmt: skip
    common.add_argument("--timeout", type=timeout_value, default=DEFAULT_TIMEOUT,
                        help=f"seconds to wait for the node, a number > 0 (default {DEFAULT_TIMEOUT:g})")  # fmt: skip
    common.add_argument("--json", action="store_true", help="print JSON instead of text")
    commands = parser.add_subparsers(dest="command", required=True)

    check = commands.add_parser("check", parents=[common], help="check a pose given as name=radians pairs")
    check.add_argument("joints", nargs="+", metavar="name=radians")
    check.add_argument("--gradient", action="store_true", help="also print dC/dq")
    check.set_defaults(run=run_check)

    project = commands.add_parser("project", parents=[common], help="move a pose to the nearest valid one")
    project.add_argument("joints", nargs="+", metavar="name=radians")
    project.add_argument("--margin", type=float, metavar="RAD",
                         help="reach C >= margin, radians of distance to the limit (default: each limb's safety "
                              "margin)")
    project.set_defaults(run=run_project)

    ik = commands.add_parser("ik", parents=[common], help="inverse kinematics of a limb to a point (limb frame, m)")
    ik.add_argument("limb", help="left_arm, right_arm, left_leg or right_leg")
    for axis in "xyz":
        ik.add_argument(axis, type=float, help=f"target {axis}, m, limb frame: the wrist of an arm, the heel of a leg")
    ik.add_argument("--initial", type=float, nargs="+", metavar="RAD", help="start pose (default: neutral)")
    limits = ik.add_mutually_exclusive_group()  # a margin means nothing without the learned limits
    limits.add_argument("--box-only", action="store_true", help="ignore the learned limits (box limits only)")
    limits.add_argument("--margin", type=float, metavar="RAD",
                        help="keep C >= margin, radians (default: the limb's safety margin)")
    ik.set_defaults(run=run_ik)

    watch = commands.add_parser("watch", parents=[common], help="echo the simulated joint_states with C per limb")
    watch.add_argument("--topic", type=topic_value,
                       help="JointState topic (default: joint_states in the node's namespace)")  # fmt: skip
    watch.add_argument("--rate", type=rate_value, default=10.0, help="prints per second at most; 0 = every message")
    watch.add_argument("--count", type=count_value, default=0, help="stop after this many prints (default: never)")
    watch.set_defaults(run=run_watch)

    audit = commands.add_parser("audit", help="judge the JointState topics of a rosbag2 recording, offline (no node)")
    audit.add_argument("recording", type=Path, help="a rosbag2 recording: its folder (or its .mcap or .db3 file)")
    audit.add_argument("--topic", action="append", default=[],
                       help="a JointState topic to audit (repeatable; default: every JointState topic)")
    audit.add_argument("--urdf", help="the human model's URDF (expanded); ROS4HRI body topics need it")
    audit.add_argument("--links", help="its links file (default: ROS4HRI's, config/ros4hri_links.yaml)")
    audit.add_argument("--id", default="", help="the body id the URDF was expanded with ({id} of the links file)")
    audit.add_argument("--network-directory", help="networks to use (default: the shipped ones)")
    audit.add_argument("--json", action="store_true", help="print the numbers as JSON")
    audit.add_argument("--plot", type=Path, metavar="FILE.png", help="also draw C over time per limb into FILE.png")
    return parser


def _silence_stdout() -> None:
    """Point stdout at /dev/null once its reader has left, so that no exit-time flush complains."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "audit":  # offline: no rclpy, and numba and the models only now
        from .audit import run_audit

        try:
            return run_audit(args)
        except BrokenPipeError:  # the reader left (``human-limits audit REC | head``): stop quietly
            _silence_stdout()
            return 0
    if args.command in ("check", "project"):
        try:
            joint_values(args.joints)
        except argparse.ArgumentTypeError as error:
            parser.error(str(error))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # Ctrl-C: a KeyboardInterrupt, then a clean close
    client = None
    try:
        client = LimitsClient(args.node)
        return args.run(client, args)
    except NodeUnavailable as error:
        print(f"human-limits: {error}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:  # the reader left (``human-limits watch | head``): stop quietly
        _silence_stdout()
        return 0
    finally:
        if client is not None:
            client.close()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
