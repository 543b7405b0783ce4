"""The node in a child process, on a private ROS domain: the harness of the tests and of ``human-limits-bench``.

``NodeProcess`` starts ``human_limits_node`` (the venv's console script, or any installed executable)
with parameters, collects its log lines as they come and stops it with Ctrl-C. The helpers give each
run a ROS_DOMAIN_ID reserved on the machine (``reserved_domain``), loopback discovery and a child
environment in which the ROS wheels' bootstrap runs again; ``Recorder`` keeps a topic's messages as they arrive.
Why the node runs in a child process on a domain of its own: docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from rcl_interfaces.msg import Parameter as ParameterMessage
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from human_limits_ros.srv import CheckPose

from .cli import SERVICE_QOS, LimitsClient
from .limbs import LIMBS, wrapped_difference
from .model import SHIPPED_NETWORKS

READY_LINE = re.compile(r"human_limits\]: serving ")  # the node's first log line once its services exist
# With NUMBA_DEBUG_CACHE=1 numba prints this line for every kernel it compiles (and caches) instead of loading.
KERNEL_COMPILED = re.compile(r"\[cache\] data saved to '([^']+)'")
# s: a message counts as made after a moment when stamped this much later (the simulator's stamps are the system
# clock's reading at its start plus monotonic time, from which the system clock may drift).
STAMP_GUARD = 0.02
# The ROS domains the tests, the benchmark and the stress run take for themselves (clear of the default 0), and
# where they hold them.
PRIVATE_DOMAINS = range(100, 201)
LOCK_DIRECTORY = Path(tempfile.gettempdir()) / "human_limits_ros_domains"
MODELS_ENV = "HUMAN_LIMITS_MODELS"  # the folder of third-party human models (ROS4HRI's) the URDF tests read


def default_params_file() -> Path:
    """The parameter file installed to the package share (config/human_limits.yaml)."""
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("human_limits_ros")) / "config" / "human_limits.yaml"


def models_dir() -> Path:
    """The human models' folder: $HUMAN_LIMITS_MODELS, else ``../shared/models`` beside the repository."""
    return Path(os.environ.get(MODELS_ENV) or Path(__file__).resolve().parents[2] / "shared" / "models")


def console_script(name: str) -> str:
    """A console script of this package beside this interpreter (the tests and the benchmark run from the venv)."""
    return str(Path(sys.executable).with_name(name))


def ended_with_parent(command: Sequence[str]) -> list[str]:
    """``command`` run so that the kernel sends it SIGINT (Ctrl-C) when the thread that started it ends (the
    parent-death signal follows the starting thread, not its process: start such children from the main
    thread), so that a killed test run or benchmark leaves no node or relay behind (util-linux's ``setpriv
    --pdeathsig``, which sets the signal and executes the command in place; as given where setpriv is
    missing)."""
    setpriv = shutil.which("setpriv")
    return [setpriv, "--pdeathsig", "INT", *command] if setpriv else list(command)


def loopback_udp_profile() -> Path:
    """The Fast DDS profile installed to the package share (config/fastdds_loopback_udp.xml): UDP on loopback,
    discovered as LOCALHOST discovers, without shared memory."""
    return default_params_file().with_name("fastdds_loopback_udp.xml")


def child_environment(domain_id: int, base: Mapping[str, str] | None = None,
                      killable: bool = False) -> dict[str, str]:  # fmt: skip
    """``base`` (default: this environment) on a private ROS domain, loopback only; the wheels' bootstrap
    runs again in the child.

    ``killable``: for a process that will be killed with SIGKILL. Fast DDS's shared-memory transport can leave
    a port's mutex locked by the killed process, and every participant that sends to that port then blocks
    for good, a client's close included (docs/reliability.md, "A participant killed with SIGKILL"); such a
    process speaks UDP on loopback only (``loopback_udp_profile``)."""
    env = dict(os.environ if base is None else base, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               RCUTILS_LOGGING_BUFFERED_STREAM="0")  # fmt: skip
    if killable:  # LOCALHOST would add the shared-memory transport to the profile's
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="SYSTEM_DEFAULT",
                   FASTRTPS_DEFAULT_PROFILES_FILE=str(loopback_udp_profile()))  # fmt: skip
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    return env


@contextlib.contextmanager
def reserved_domain(candidates: Sequence[int] = PRIVATE_DOMAINS, directory: Path = LOCK_DIRECTORY) -> Iterator[int]:
    """A ROS_DOMAIN_ID among ``candidates`` that no other run on this machine holds while the block runs.

    Each is held by an exclusive lock on a file in ``directory``, which the kernel drops when the block
    ends or the process dies. A random pick alone let two test suites or benchmarks running at once meet on
    one domain, and each then received the other's joint_states (docs/reliability.md, "Private domains")."""
    lock = None
    for domain in random.SystemRandom().sample(list(candidates), len(candidates)):
        lock = _locked_file(directory / f"{domain}.lock")
        if lock is not None:
            break
    if lock is None:
        raise RuntimeError(f"no free ROS domain among {min(candidates)}-{max(candidates)}: every one is held by "
                           f"another run on this machine (locks in {directory})")  # fmt: skip
    try:
        yield domain
    finally:
        lock.close()  # closing the file drops its lock


def _locked_file(path: Path) -> IO[bytes] | None:
    """``path`` opened and exclusively locked, or None where another process holds it (or may not share it)."""
    if not path.parent.is_dir():
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(PermissionError):  # other users' runs may create their locks beside ours
            path.parent.chmod(0o1777)
    try:
        file = open(path, "ab")  # noqa: SIM115 - held open while the domain is reserved
    except PermissionError:  # another user's lock file
        return None
    try:
        fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        file.close()
        return None
    return file


def ros_argument(value: Any) -> str:
    """A parameter value in the YAML that ``-p name:=value`` reads (floats always with a decimal point)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return np.format_float_positional(value, trim="0") if np.isfinite(value) else str(value)
    if isinstance(value, str):
        return value or "''"
    if isinstance(value, Sequence):
        return "[" + ", ".join(ros_argument(item) for item in value) + "]"
    return str(value)


def copy_networks(destination: Path) -> Path:
    """A private copy of the shipped networks, so that a retraining that replaces the shipped files mid-run
    cannot make a node and its test disagree."""
    destination.mkdir(parents=True)
    for path in [*SHIPPED_NETWORKS.glob("*.npz"), *SHIPPED_NETWORKS.glob("*.json")]:
        shutil.copy2(path, destination)
    return destination


class NodeProcess:
    """``human_limits_node`` in a child process on ``domain_id``, its log lines collected as they come."""

    def __init__(self, domain_id: int, parameters: Mapping[str, Any] | None = None,
                 params_file: Path | None = None, namespace: str = "", executable: str | None = None,
                 environment: Mapping[str, str] | None = None, killable: bool = False) -> None:  # fmt: skip
        """``params_file`` None = the installed default configuration; parameters override it. ``executable``
        None = the venv's console script; ``environment`` None = this process's (both made private);
        ``killable``: for a node a test will kill with SIGKILL (``child_environment``)."""
        self.domain_id = domain_id
        params_file = params_file or default_params_file()
        self.command = [executable or console_script("human_limits_node"), "--ros-args", "--params-file",
                        str(params_file)]  # fmt: skip
        if namespace:
            self.command += ["-r", f"__ns:={namespace}"]
        for name, value in (parameters or {}).items():
            self.command += ["-p", f"{name}:={ros_argument(value)}"]
        self.environment = child_environment(domain_id, environment, killable)
        self.lines: list[str] = []
        self._changed = threading.Condition()
        self._finished = False  # the child closed its output: it has exited
        self.process: subprocess.Popen | None = None
        self.launched = math.nan  # time.monotonic() at the launch

    def start(self, timeout: float = 60.0) -> NodeProcess:
        """Start and wait until the node says it serves; RuntimeError with its output if it does not."""
        self.launched = time.monotonic()
        self.process = subprocess.Popen(ended_with_parent(self.command), env=self.environment, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True, bufsize=1)  # fmt: skip
        threading.Thread(target=self._collect, name="human_limits_node_log", daemon=True).start()
        if not self.wait_for_line(READY_LINE, timeout):
            status = self.stop()
            raise RuntimeError(f"human_limits_node did not start within {timeout:g} s (exit status {status}):\n"
                               f"{self.output()}")  # fmt: skip
        return self

    def _collect(self) -> None:
        for line in self.process.stdout:
            with self._changed:
                self.lines.append(line.rstrip("\n"))
                self._changed.notify_all()
        with self._changed:
            self._finished = True
            self._changed.notify_all()

    def wait_for_line(self, pattern: re.Pattern | str, timeout: float, start: int = 0) -> str | None:
        """The first log line from index ``start`` on matching ``pattern``, waiting up to ``timeout`` s."""
        pattern = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._changed:
            while True:
                match = next((line for line in self.lines[start:] if pattern.search(line)), None)
                remaining = deadline - time.monotonic()
                if match is not None or remaining <= 0 or self._finished:
                    return match
                start = len(self.lines)
                self._changed.wait(remaining)

    def output(self) -> str:
        with self._changed:
            return "\n".join(self.lines)

    def compiled_kernels(self) -> list[str]:
        """The numba caches the node wrote, i.e. the kernels it compiled (its environment: NUMBA_DEBUG_CACHE=1)."""
        with self._changed:
            return [match[1] for line in self.lines if (match := KERNEL_COMPILED.search(line))]

    def stop(self, timeout: float = 10.0) -> int:
        """Ctrl-C, then kill if it lingers; the exit status."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode

    def __enter__(self) -> NodeProcess:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()


def start_failure(parameters: Mapping[str, Any], params_file: Path | None = None) -> list[str]:
    """The stderr lines of a node that must not start (``parameters`` over ``params_file``, None = the installed
    default configuration, on a domain of its own): AssertionError with its output unless it exits with status 1
    and no traceback."""
    command = [console_script("human_limits_node"), "--ros-args", "--params-file",
               str(params_file or default_params_file())]  # fmt: skip
    for name, value in parameters.items():
        command += ["-p", f"{name}:={ros_argument(value)}"]
    with reserved_domain() as domain:
        done = subprocess.run(command, env=child_environment(domain), capture_output=True, text=True, timeout=60)
    if done.returncode != 1 or "Traceback" in done.stdout + done.stderr:
        raise AssertionError(f"exit status {done.returncode}, expected 1 without a traceback:\n{done.stdout}"
                             f"{done.stderr}")  # fmt: skip
    return done.stderr.strip().splitlines()


def first_answer(process: NodeProcess, client: LimitsClient, timeout: float = 60.0) -> tuple[Any, float]:
    """Start ``process`` and ask its ~/check_pose (``client`` names the same node) about the neutral left arm:
    the answer and the seconds from launch to it. The caller stops the process."""
    arm = LIMBS["left_arm"]
    request = CheckPose.Request(state=JointState(name=list(arm.dof_names), position=arm.neutral.tolist()))
    process.start(timeout)
    answer = client.call("check_pose", request, timeout)
    return answer, time.monotonic() - process.launched


def stamp_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time in nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def grid_ticks(messages: Sequence[tuple[float, Any]], period_ns: int) -> tuple[int, int]:
    """(ticks missing, ticks) of the publish grid between the first and the last of ``messages`` (a Recorder's,
    stamped); AssertionError unless every stamp is a whole number of periods after the one before."""
    steps = np.diff([stamp_ns(message.header.stamp) for _, message in messages])
    assert np.all(steps > 0) and np.all(steps % period_ns == 0), np.unique(steps)
    ticks = int(steps.sum() // period_ns)
    return ticks - len(steps), ticks


def running(pid: int) -> bool:
    """The process exists and is no zombie (/proc)."""
    try:
        return " Z " not in Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False


def process_tree(pid: int) -> list[int]:
    """``pid`` and its descendants (/proc): the node, its simulation process and multiprocessing's tracker."""
    children = [int(child) for task in Path(f"/proc/{pid}/task").iterdir()
                for child in (task / "children").read_text().split()]  # fmt: skip
    return [pid] + [descendant for child in children for descendant in process_tree(child)]


@contextlib.contextmanager
def connected_client(client_name: str, node: str = "/human_limits", timeout: float = 30.0) -> Iterator[LimitsClient]:
    """A LimitsClient of ``node`` (rclpy initialised) once its services are discovered; closed on the way out."""
    client = LimitsClient(node, client_name=client_name)
    try:
        client.wait(timeout)
        yield client
    finally:
        client.close()


@contextlib.contextmanager
def running_node(domain_id: int, networks: Path, **options: Any) -> Iterator[NodeProcess]:
    """The node on ``domain_id`` with the networks in ``networks``; asserts on the way out that Ctrl-C stops
    it cleanly (exit status 0). ``options``: NodeProcess's, ``parameters`` added to network_directory."""
    parameters = {"network_directory": str(networks), **options.pop("parameters", {})}
    process = NodeProcess(domain_id, parameters, **options).start()
    try:
        yield process
    finally:
        status = process.stop(timeout=30.0)
        assert status == 0, f"exit status {status} after Ctrl-C:\n{process.output()}"


class Recorder:
    """The messages of one topic as they arrive, with their arrival time (time.monotonic()), on a node whose
    executor spins elsewhere (LimitsClient's)."""

    def __init__(self, node: Any, kind: Any, topic: str, depth: int = 100) -> None:
        self.messages: list[tuple[float, Any]] = []
        self._arrived = threading.Condition()
        self._node = node
        self.subscription = node.create_subscription(kind, topic, self._record, depth)

    def close(self) -> None:
        """Unsubscribe: every Recorder left open is one more topic the client's single executor takes in Python
        (a MarkerArray at 25 Hz, joint_states at 100 Hz), and one left behind by each test made the executor
        lag the joint_states by seconds, so that "the next message" was one published seconds ago."""
        self._node.destroy_subscription(self.subscription)

    def _record(self, message: Any) -> None:
        with self._arrived:
            self.messages.append((time.monotonic(), message))
            self._arrived.notify_all()

    def wait_for(self, predicate: Any, timeout: float = 10.0) -> Any:
        """The first message recorded (earlier ones too) for which ``predicate`` holds, or None after ``timeout`` s."""
        with self._arrived:
            return self._arrived.wait_for(
                lambda: next((message for _, message in self.messages if predicate(message)), None), timeout
            )

    def wait_until(self, holds: Any, timeout: float = 10.0) -> bool:
        """Whether ``holds(messages)`` (the (arrival time, message) pairs so far) became true within ``timeout`` s,
        checked again as each message arrives."""
        with self._arrived:
            return self._arrived.wait_for(lambda: holds(self.messages), timeout)

    def during(self, seconds: float) -> list[tuple[float, Any]]:
        """The messages (with their arrival times) that arrive in the next ``seconds``."""
        with self._arrived:
            seen = len(self.messages)
        time.sleep(seconds)
        with self._arrived:
            return self.messages[seen:]

    def stamped_after(self, wall_time: float, timeout: float = 10.0) -> Any:
        """The first message (header.stamp on the system clock) stamped more than STAMP_GUARD s after ``wall_time``
        (time.time()): one the publisher made after that moment, not one already in flight (AssertionError if
        none comes in time)."""
        after = round((wall_time + STAMP_GUARD) * 1e9)
        message = self.wait_for(lambda message: stamp_ns(message.header.stamp) > after, timeout)
        assert message is not None, f"no message stamped after {wall_time:.3f} in time"
        return message

    def next(self, timeout: float = 10.0) -> Any:
        """The first message that arrives from now on (AssertionError if none does in time)."""
        with self._arrived:
            seen = len(self.messages)
            assert self._arrived.wait_for(lambda: len(self.messages) > seen, timeout), "no message in time"
            return self.messages[seen][1]


def simulator_fields(message: Any, status: str = "/human_limits: left_arm") -> dict[str, str] | None:
    """The key/value fields of the diagnostics status named ``status`` in a DiagnosticArray, or None without it."""
    found = next((item for item in message.status if item.name == status), None)
    return None if found is None else {value.key: value.value for value in found.values}


def skipped_between(diagnostics: Recorder, first_ns: int, last_ns: int, status: str = "/human_limits: left_arm",
                    timeout: float = 10.0) -> int:  # fmt: skip
    """The ticks the simulator counted as skipped (stalls beyond simulation.MAX_CATCH_UP: their ticks are never
    published) while it published the joint_states stamped ``first_ns`` to ``last_ns``, or more: the difference
    of ``skipped_ticks`` between the last diagnostics of ``status`` stamped before ``first_ns`` (``diagnostics``
    must hold one) and the first stamped a DIAGNOSTICS_PERIOD after ``last_ns`` (waited for), whose tick is
    certainly later. No ~/reset may come between (it clears the counter)."""
    from .simulation import DIAGNOSTICS_PERIOD  # DART: imported by the tests that simulate only

    def stamped(message: Any) -> int:
        return stamp_ns(message.header.stamp)

    before = [fields for _, message in list(diagnostics.messages)
              if stamped(message) <= first_ns and (fields := simulator_fields(message, status)) is not None]
    assert before, f"no diagnostics of {status} before the window"
    after_ns = last_ns + round(DIAGNOSTICS_PERIOD * 1e9)
    later = diagnostics.wait_for(lambda message: stamped(message) >= after_ns
                                 and simulator_fields(message, status) is not None, timeout)  # fmt: skip
    assert later is not None, f"no diagnostics of {status} after the window in time"
    return int(simulator_fields(later, status)["skipped_ticks"]) - int(before[-1]["skipped_ticks"])


def grid_after(messages: Sequence[tuple[float, Any]], diagnostics: Recorder, since_ns: int, period_ns: int,
               status: str = "/human_limits: left_arm") -> tuple[int, int, int]:  # fmt: skip
    """Of ``messages`` (a Recorder's, stamped) those stamped after ``since_ns``, a diagnostics' stamp (so that
    skipped_between has one before them): (ticks missing from the grid of ``period_ns``, ticks, ticks the
    simulator counted as skipped meanwhile). None was lost on the way where missing <= skipped."""
    window = [(at, message) for at, message in messages if stamp_ns(message.header.stamp) > since_ns]
    missing, ticks = grid_ticks(window, period_ns)
    first, last = (stamp_ns(window[end][1].header.stamp) for end in (0, -1))
    return missing, ticks, skipped_between(diagnostics, first, last, status)


def falling_limb(client: LimitsClient, model: Any, seconds: float) -> np.ndarray:
    """The simulated limb's poses (q, one per step) as it falls from its initial pose at rest under gravity alone
    for ``seconds``: the library's simulator with the node's simulate.* settings (what a pose published a moment
    after a ~/reset must lie on, whatever the delay)."""
    from .sim import LimbSimulator  # DART: imported by the tests that simulate only

    settings = {name: get_parameter(client, f"simulate.{name}") for name in ("dt", "gravity", "margin",
                                                                           "enforce_learned_limits")}  # fmt: skip
    falling = LimbSimulator(model.name, dt=settings["dt"], model=model, gravity=settings["gravity"],
                            margin=settings["margin"], enforce_learned_limits=settings["enforce_learned_limits"])
    falling.reset(get_parameter(client, f"simulate.initial_positions.{model.name}"))
    poses = [falling.state.positions]
    for _ in range(math.ceil(seconds / settings["dt"])):
        falling.step(np.zeros(model.spec.n_dof))
        poses.append(falling.state.positions)
    return np.array(poses)


def off_the_fall(positions: Sequence[float], fall: np.ndarray) -> float:
    """How far (rad, the largest joint's offset, periodic DOFs wrapped) ``positions`` lie from the nearest pose of
    ``fall`` (falling_limb's)."""
    return float(np.abs(wrapped_difference(positions, fall)).max(axis=1).min())


def call_service(client: LimitsClient, kind: Any, service: str, request: Any, timeout: float = 10.0) -> Any:
    """A service of the node beyond the four LimitsClient knows (std_srvs, parameters): its response."""
    handle = client.node.create_client(kind, f"{client.target}/{service}", qos_profile=SERVICE_QOS)
    try:
        assert handle.wait_for_service(timeout_sec=timeout), f"{service} not offered"
        response = handle.call(request, timeout_sec=timeout)
        assert response is not None, f"{service} did not answer"
        return response
    finally:
        client.node.destroy_client(handle)


def set_parameters(client: LimitsClient, values: Mapping[str, Any]) -> list[Any]:
    """SetParameters results, one per value."""
    parameters = [Parameter(name, value=value).to_parameter_msg() for name, value in values.items()]
    return call_service(client, SetParameters, "set_parameters", SetParameters.Request(parameters=parameters)).results


def get_parameter(client: LimitsClient, name: str) -> Any:
    (value,) = call_service(client, GetParameters, "get_parameters", GetParameters.Request(names=[name])).values
    return Parameter.from_parameter_msg(ParameterMessage(name=name, value=value)).value
