"""The node under load loses no answer, keeps real time and bounds heavy work (docs/reliability.md).

One node in the default configuration (the left arm simulated) for the module, on a private ROS
domain, called over DDS: stalled clients beside hammering ones, a node stopped while requests
queue, heavy requests beside the simulator, requests beyond the node's limits, and faults (a stalled
subscriber, a refused parameter change, a second node killed and restarted).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from human_limits_ros.cli import FIRST_ANSWER_WAIT, SERVICE_QOS, LimitsClient, NodeUnavailable, poll
from human_limits_ros.limbs import LIMBS
from human_limits_ros.messages import float_array
from human_limits_ros.node import HEAVY_BATCH, HEAVY_WAIT
from human_limits_ros.simulation import PRIORITY
from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK
from human_limits_ros.testing import (
    NodeProcess,
    Recorder,
    call_service,
    child_environment,
    connected_client,
    console_script,
    copy_networks,
    default_params_file,
    ended_with_parent,
    get_parameter,
    grid_after,
    grid_ticks,
    process_tree,
    running,
    running_node,
    set_parameters,
    simulator_fields,
    skipped_between,
    stamp_ns,
    start_failure,
)

pytestmark = pytest.mark.timeout(120)

ARM = LIMBS["left_arm"]
HAMMERED = 40  # answers to other clients while one stalls: several times rmw's default queue of 10
DEFAULT_DEPTH = 10  # rclpy's default service QoS (rmw_qos_profile_services_default)
PERIOD_NS = 10_000_000  # joint_states at the default 100 Hz
LOADED_SECONDS = 6.0
HEAVY_FIRST_WAITS = 4  # the heavy first request's expected length, in first-answer waits


def neutral_request() -> CheckPose.Request:
    return CheckPose.Request(state=JointState(name=list(ARM.dof_names), position=ARM.neutral.tolist()))


@pytest.fixture(scope="module")
def node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks) as process:
        yield process


@pytest.fixture(scope="module")
def client(ros, node) -> Iterator[LimitsClient]:
    with connected_client("test_reliability_client") as client:
        yield client


# ---------------------------------------------------------------------------------------------------------
# No answer lost.


@pytest.mark.parametrize(("depth", "kept"), [(DEFAULT_DEPTH, False), (SERVICE_QOS.depth, True)])
def test_a_stalled_client_keeps_its_answer_only_with_a_deep_response_queue(client, depth, kept):
    """rmw_fastrtps hands every response of a service to every client of it: while one client takes nothing,
    another's answers fill its queue. With rclpy's default depth of 10 its own answer is pushed out and lost
    (the loss once seen under `make stress`, made deterministic); with the library's SERVICE_QOS it waits there."""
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


def hold_executor(stalled: LimitsClient) -> threading.Event:
    """Hold ``stalled``'s executor in a callback of its own until the returned event is set (at most 10 s)."""
    holding, release = threading.Event(), threading.Event()

    def hold() -> None:
        timer.cancel()
        holding.set()
        release.wait(10.0)

    timer = stalled.node.create_timer(0.01, hold)
    assert holding.wait(5.0)
    return release


def test_a_library_client_whose_executor_stalls_still_gets_its_answer(ros, client):
    """LimitsClient (the CLI's, the benchmark's) with a callback of its own that holds its executor while another
    client is answered HAMMERED times: its call still returns the node's answer."""
    stalled = LimitsClient(client_name="test_reliability_stalled_library_client")
    release = threading.Event()
    try:
        stalled.wait(10.0)
        release = hold_executor(stalled)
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
        poll(lambda: all(future.done() for future in futures), 10.0)
        answered = [future for future in futures if future.done()]
        assert len(answered) == count
        assert all(future.result().success for future in answered)
    finally:
        client.node.destroy_client(handle)


# ---------------------------------------------------------------------------------------------------------
# Real time under heavy requests.


def heavy_requests(rng: np.random.Generator) -> dict[str, object]:
    """An IK to a point out of reach, the largest light-enough batch with gradients, a projection of a far pose."""
    poses = ARM.sample_box(5 * HEAVY_BATCH, rng)
    far = JointState(name=list(ARM.dof_names), position=[3.0, 3.0, 3.0, 3.0])
    return {"solve_ik": SolveIK.Request(limb="left_arm", target=Point(x=0.5, y=0.5, z=0.5)),
            "check_batch": CheckBatch.Request(limb="left_arm", positions=float_array(poses), with_gradient=True),
            "project_pose": ProjectPose.Request(state=far, margin=[float(rng.uniform(0.0, 0.2))])}  # fmt: skip


def shared_memory_ports(pid: int) -> set[str]:
    """The Fast DDS shared-memory ports that process ``pid`` has mapped."""
    return {line.split()[-1] for line in Path(f"/proc/{pid}/maps").read_text().splitlines()
            if "/dev/shm/fastrtps_port" in line}  # fmt: skip


def simulation_processes(pid: int) -> list[int]:
    """The processes under ``pid`` that multiprocessing spawned, but its resource tracker."""
    commands = {child: Path(f"/proc/{child}/cmdline").read_bytes().decode() for child in process_tree(pid)[1:]}
    return [child for child, command in commands.items()
            if "spawn_main" in command and "resource_tracker" not in command]  # fmt: skip


def test_the_simulation_runs_in_a_process_of_its_own_and_its_thread_asks_to_run_first(node):
    """The node has one child, the simulation process (simulation_process); one of its threads is PRIORITY nice
    levels above the node where the privilege allows, else a log line says so."""
    pid = node.process.pid
    (simulation,) = simulation_processes(pid)
    base = os.getpriority(os.PRIO_PROCESS, pid)
    stats = [(task / "stat").read_text() for task in Path(f"/proc/{simulation}/task").iterdir()]
    nices = [int(stat.rsplit(")", 1)[1].split()[16]) for stat in stats]  # field 19 of proc(5)
    raised = nices.count(base - PRIORITY)
    refused = node.wait_for_line("simulation thread at the node's priority", 0.0) is not None
    assert (raised, refused) in {(1, False), (0, True)}, (nices, base)


def test_a_node_that_does_not_simulate_ends_the_simulation_process_started_for_it(domain, networks):
    """The console script starts the simulation process before the node has read its parameters (launcher):
    with simulate.enabled false the node ends it as it starts, serves, and stops cleanly."""
    process = NodeProcess(domain, {"network_directory": str(networks), "simulate.enabled": False},
                          namespace="/unsimulated").start()  # fmt: skip
    try:
        assert simulation_processes(process.process.pid) == []
        assert process.wait_for_line("simulating nothing", 0.0) is not None, process.output()
    finally:
        assert process.stop() == 0, process.output()


def test_a_simulation_process_that_ends_by_itself_is_logged_and_refuses_simulate_changes(ros, domain, networks):
    """Before, the node said nothing, set_parameters took simulate.* and ~/set_enforcement answered "box limits only"
    with nothing simulating any more."""
    process = NodeProcess(domain, {"network_directory": str(networks)}, namespace="/orphaned").start()
    try:
        (simulation,) = simulation_processes(process.process.pid)
        os.kill(simulation, signal.SIGTERM)
        assert process.wait_for_line("the simulation process ended", 10.0) is not None, process.output()
        with connected_client("test_orphaned_client", node="/orphaned/human_limits") as client:
            (result,) = set_parameters(client, {"simulate.margin": 0.05})
            assert not result.successful and "the simulation process ended" in result.reason
            assert get_parameter(client, "simulate.margin") == 0.0
            answer = call_service(client, SetBool, "set_enforcement", SetBool.Request(data=False))
            assert not answer.success and "the simulation process ended" in answer.message
            (result,) = set_parameters(client, {"ik.restarts": 4})  # the rest still changes, and the node serves
            assert result.successful and client.call("check_pose", neutral_request()).success
    finally:
        assert process.stop() == 0, process.output()


def test_joint_states_keep_their_grid_while_heavy_requests_run(client):
    """Three threads of another client keep the node busy with heavy requests for LOADED_SECONDS: joint_states stay
    on their grid (consecutive stamps a whole number of periods apart, at most 1 % of the ticks missing or
    skipped by the simulator), the simulated time keeps up with the stamps, and every request is answered."""
    for service, request in heavy_requests(np.random.default_rng(3)).items():  # warm-up: the first IK draws and
        client.call(service, request, timeout=30.0)  # evaluates the anchor poses, once (projection.valid_anchors)
    states = Recorder(client.node, JointState, "/joint_states", depth=1000)
    diagnostics = Recorder(client.node, DiagnosticArray, "/diagnostics")
    first = diagnostics.wait_for(lambda message: simulator_fields(message) is not None, timeout=5.0)
    assert first is not None, "no diagnostics of the arm"
    first = simulator_fields(first)
    stop, answers = threading.Event(), []

    def load(seed: int) -> None:
        rng = np.random.default_rng(seed)
        while not stop.is_set():
            for service, request in heavy_requests(rng).items():
                try:
                    answers.append((service, client.call(service, request, timeout=30.0)))
                except NodeUnavailable as error:  # lost: no answer in 30 s
                    answers.append((service, error))

    workers = [threading.Thread(target=load, args=(seed,)) for seed in range(3)]
    seen = len(states.messages)
    for worker in workers:
        worker.start()
    time.sleep(LOADED_SECONDS)
    stop.set()
    for worker in workers:
        worker.join(60.0)
    last = simulator_fields(diagnostics.next(timeout=5.0))
    assert last is not None, "no diagnostics of the arm after the load"
    missing, ticks = grid_ticks(states.messages[seen:], PERIOD_NS)
    assert missing <= 0.01 * ticks, (missing, ticks)
    assert int(last["skipped_ticks"]) - int(first["skipped_ticks"]) <= 0.01 * ticks  # stalls beyond MAX_CATCH_UP
    simulated = float(last["sim_time"]) - float(first["sim_time"])
    assert simulated >= 0.99 * (ticks * PERIOD_NS * 1e-9) - 2.0, (simulated, ticks)  # diagnostics come at 1 Hz
    assert {service for service, _ in answers} == {"solve_ik", "check_batch", "project_pose"}
    for _, answer in answers:
        assert not isinstance(answer, NodeUnavailable), answer
        assert answer.success or answer.message.startswith(("node busy: ", "target not reached")), answer.message


def test_a_new_publish_rate_starts_a_new_grid(client):
    """simulate.publish_rate 100 -> 40 Hz at run time: the stamps continue from the last tick, 25 ms apart.

    Whole periods apart rather than one: a stall beyond MAX_CATCH_UP skips ticks, which are never published and
    are counted in the diagnostics (skipped_ticks); every tick missing here must be one of those. Under a CPU
    quota that stalled the loop 0.1-0.2 s at a time, one period exactly failed every run."""
    states = Recorder(client.node, JointState, "/joint_states", depth=1000)
    diagnostics = Recorder(client.node, DiagnosticArray, "/diagnostics")
    try:
        since = stamp_ns(diagnostics.next(timeout=5.0).header.stamp)  # the window starts after a diagnostics
        states.next()
        assert set_parameters(client, {"simulate.publish_rate": 40.0})[0].successful
        try:  # 40 ticks of the new grid arrived
            assert states.wait_until(lambda messages: np.count_nonzero(
                np.diff([stamp_ns(m.header.stamp) for _, m in messages]) % PERIOD_NS) >= 40, timeout=15.0)
            stamps = np.array([stamp_ns(message.header.stamp) for _, message in states.messages])
        finally:
            assert set_parameters(client, {"simulate.publish_rate": 100.0})[0].successful
        arrived = [(at, message) for at, message in states.messages if stamp_ns(message.header.stamp) > since]
        stamps = [stamp_ns(message.header.stamp) for _, message in arrived]
        switch = int(np.argmax(np.diff(stamps) % PERIOD_NS != 0))  # the first step of the new grid
        missing_old, _ = grid_ticks(arrived[: switch + 1], PERIOD_NS)
        missing_new, new_ticks = grid_ticks(arrived[switch:], 25_000_000)
        assert new_ticks >= 40, np.unique(np.diff(stamps))
        assert missing_old + missing_new <= skipped_between(diagnostics, stamps[0], stamps[-1])
    finally:
        states.close()
        diagnostics.close()


def test_a_refused_publish_rate_leaves_the_old_one_in_force(client):
    states = Recorder(client.node, JointState, "/joint_states", depth=1000)
    diagnostics = Recorder(client.node, DiagnosticArray, "/diagnostics")
    try:
        since = stamp_ns(diagnostics.next(timeout=5.0).header.stamp)  # the window starts after a diagnostics
        states.next()
        (result,) = set_parameters(client, {"simulate.publish_rate": 5000.0})
        assert not result.successful and "simulate.publish_rate: must be in [1, 1000] Hz" in result.reason
        assert get_parameter(client, "simulate.publish_rate") == 100.0
        seen = len(states.messages)
        # 30 more, however long they take (0.5 s of sleep saw 17 under a CPU quota), on the 100 Hz grid
        assert states.wait_until(lambda messages: len(messages) >= seen + 30, timeout=10.0)
        missing, _, skipped = grid_after(states.messages[seen:], diagnostics, since, PERIOD_NS)
        assert missing <= skipped, (missing, skipped)
    finally:
        states.close()
        diagnostics.close()


def test_heavy_requests_beyond_the_nodes_turns_are_refused_as_busy(client, rng):
    """Four of the largest batches at once: heavy requests run one at a time, and one that waits longer than
    HEAVY_WAIT for its turn is answered at once with success=false and says the node is busy."""
    size = 100_000
    request = CheckBatch.Request(limb="left_arm", positions=float_array(ARM.sample_box(size, rng)),
                                 with_gradient=True)  # fmt: skip
    answers: list = []
    workers = [threading.Thread(target=lambda: answers.append(client.call("check_batch", request, 30.0)))
               for _ in range(4)]  # fmt: skip
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(60.0)
    assert len(answers) == 4
    busy = [answer for answer in answers if not answer.success]
    assert 0 < len(busy) < 4
    for answer in busy:
        assert answer.message.startswith(f"node busy: a batch of {size} poses waited {HEAVY_WAIT:g} s for its turn")
        assert "try again" in answer.message
    assert client.call("check_pose", neutral_request()).success


def test_a_heavy_first_request_slower_than_the_first_answer_wait_is_answered_not_refused(client, rng):
    """A new client's first check_batch is sent again after FIRST_ANSWER_WAIT (1 s); a batch that runs for
    several seconds holds the heavy turn, so the repeat is refused as busy: the call returns the first copy's
    answer (it returned the refusal before). The batch is sized from the rate a batch of 100,000 poses is
    answered at now, to take about HEAVY_FIRST_WAITS first-answer waits: a fixed 1,000,000 poses took 7-10 s
    here, and more than the call's 60 s under a CPU quota (docs/reliability.md)."""
    probe = CheckBatch.Request(limb="left_arm", positions=float_array(ARM.sample_box(100_000, rng)),
                               with_gradient=True)  # fmt: skip
    started = time.monotonic()
    assert client.call("check_batch", probe, 30.0).success
    rate = 100_000 / (time.monotonic() - started)
    size = int(np.clip(HEAVY_FIRST_WAITS * FIRST_ANSWER_WAIT * rate, 100_000, 1_000_000))
    request = CheckBatch.Request(limb="left_arm", positions=float_array(ARM.sample_box(size, rng)),
                                 with_gradient=True)  # fmt: skip
    assert set_parameters(client, {"max_batch_size": size})[0].successful
    try:
        with connected_client("test_reliability_first_heavy") as fresh:
            started = time.monotonic()
            answer = fresh.call("check_batch", request, 60.0)
            took = time.monotonic() - started
        assert answer.success, answer.message
        assert len(answer.values) == size
        assert took > FIRST_ANSWER_WAIT, f"{size} poses answered in {took:.2f} s: no copy was sent again"
    finally:
        assert set_parameters(client, {"max_batch_size": 100_000})[0].successful


def test_a_batch_beyond_max_batch_size_is_refused_as_too_large(client):
    positions = float_array(np.tile(ARM.neutral, 100_001))  # max_batch_size is 100,000 by default
    answer = client.call("check_batch", CheckBatch.Request(limb="left_arm", positions=positions))
    assert not answer.success
    assert answer.message == "batch of 100001 poses exceeds max_batch_size = 100000"


# ---------------------------------------------------------------------------------------------------------
# Faults.


def test_a_stalled_joint_states_subscriber_does_not_slow_the_simulator(client):
    """A subscriber whose executor is held for 2 s (its reliable queue full) beside one that takes: the taking
    one sees every tick meanwhile, at least half as many as in the 2 s before. The count is compared with that
    baseline, not with 100 Hz: on a loaded machine both fall short of 100 Hz alike (149 ticks in 2 s once in a
    clean clone, none missed), while a publisher held up by the stalled reader would fall far behind."""
    stalled = LimitsClient(client_name="test_reliability_stalled_subscriber")
    release = threading.Event()
    states = Recorder(client.node, JointState, "/joint_states", depth=1000)
    diagnostics = Recorder(client.node, DiagnosticArray, "/diagnostics")
    try:
        since = stamp_ns(diagnostics.next(timeout=5.0).header.stamp)  # the window starts after a diagnostics
        Recorder(stalled.node, JointState, "/joint_states", depth=10).next()
        states.next()
        before = len(states.messages)
        time.sleep(2.0)
        release = hold_executor(stalled)
        seen = len(states.messages)
        time.sleep(2.0)
        release.set()
        stamps = np.array([stamp_ns(message.header.stamp) for _, message in states.messages[seen:]])
        # Every tick published meanwhile reached the taking subscriber: whole periods apart, and the ticks missing
        # are ones the simulator skipped (a stall beyond MAX_CATCH_UP, counted), not ones lost on the way.
        missing, _, skipped = grid_after(states.messages[seen:], diagnostics, since, PERIOD_NS)
        assert missing <= skipped, (missing, skipped, np.unique(np.diff(stamps)))
    finally:
        release.set()
        stalled.close()
        states.close()
        diagnostics.close()
    baseline = seen - before
    assert len(stamps) >= 0.5 * baseline, (len(stamps), baseline)


def test_a_client_recovers_when_the_node_is_killed_and_restarted(ros, domain, networks):
    """SIGKILL mid-load, then a new node under the same name: the same LimitsClient, still calling, is answered by
    the new one without being restarted itself, and so is a ``human-limits watch`` left running; the killed
    node's simulation process ends by itself (its pipe closed) instead of publishing on. The killed processes
    speak UDP only: killed on shared memory, one left this test process's DDS blocked for good."""
    parameters = {"network_directory": str(networks)}
    first = NodeProcess(domain, parameters, namespace="/killed", killable=True).start()
    second = NodeProcess(domain, parameters, namespace="/killed")
    client = LimitsClient("/killed/human_limits", client_name="test_reliability_killed_client")
    watch = subprocess.Popen([console_script("human-limits"), "watch", "--json", "--node", "/killed/human_limits",
                              "--timeout", "30"], env=child_environment(domain, killable=True), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)  # fmt: skip
    (orphan,) = simulation_processes(first.process.pid)
    outcomes: list[str] = []
    stop = threading.Event()

    def load() -> None:
        while not stop.is_set():
            try:
                outcomes.append("answered" if client.call("check_pose", neutral_request(), 1.0).success else "refused")
            except NodeUnavailable:
                outcomes.append("unanswered")

    worker = threading.Thread(target=load)
    try:
        client.wait(30.0)
        worker.start()
        time.sleep(1.0)
        assert "stamp" in json.loads(watch.stdout.readline()), "watch printed nothing before the kill"
        assert not shared_memory_ports(first.process.pid) | shared_memory_ports(watch.pid)
        first.process.kill()
        first.process.wait(10.0)
        killed_at, killed_ns = len(outcomes), time.time_ns()
        assert poll(lambda: not running(orphan), 5.0), "the killed node's simulation process lives on"
        second.start()
        poll(lambda: outcomes[-3:] == ["answered"] * 3, 20.0, period=0.1)
        stop.set()
        worker.join(5.0)
        assert outcomes[:killed_at].count("answered") > 10
        assert outcomes[-3:] == ["answered"] * 3, outcomes[killed_at:]
        assert "refused" not in outcomes
        # 10 lines a second, the killed node's first: as many as it printed before the kill, which grows with
        # the time the client took to discover the node's services.
        watched: list[dict] = []
        while len(after := [record for record in watched if record["stamp"] * 1e9 > killed_ns]) < 10:
            line = watch.stdout.readline()  # "" once watch has given up (its --timeout)
            assert line.startswith("{"), (line, watched[-1:])
            watched.append(json.loads(line))
        assert all(record["check"]["success"] for record in after), after
    finally:
        stop.set()
        client.close()
        watch.kill()
        watch.wait(10.0)
        assert second.stop() == 0, second.output()


def test_sigterm_stops_the_node_and_its_simulation_process_cleanly(domain, networks):
    """SIGTERM (what a launcher sends after Ctrl-C) is a clean stop too: exit status 0, no simulator left."""
    process = NodeProcess(domain, {"network_directory": str(networks)}, namespace="/terminated").start()
    (simulation,) = simulation_processes(process.process.pid)
    process.process.terminate()
    assert process.process.wait(10.0) == 0, process.output()
    assert not running(simulation)


def test_ctrl_c_pressed_again_during_the_stop_does_not_cut_it_short(domain, networks):
    """Ctrl-C every 0.1 s until the node has stopped: each one after the first lands in some phase of the
    stop, and none may break it (it did: a KeyboardInterrupt in the simulation process's join, exit -2)."""
    process = NodeProcess(domain, {"network_directory": str(networks)}, namespace="/impatient").start()
    (simulation,) = simulation_processes(process.process.pid)
    deadline = time.monotonic() + 10.0
    while process.process.poll() is None and time.monotonic() < deadline:
        process.process.send_signal(signal.SIGINT)
        time.sleep(0.1)
    assert process.process.wait(10.0) == 0, process.output()
    assert "Traceback" not in process.output()
    assert not running(simulation)


@pytest.mark.parametrize("delay", [0.3, 1.0, 2.0])
def test_ctrl_c_during_the_start_ends_it_quietly(domain, networks, delay):
    """Ctrl-C (to the process group, as a terminal sends it) while the node imports or loads, its simulation
    process started beside it (launcher): exit status 0, nothing but the node's log printed, no process left.
    Raised inside the imports it printed a traceback (exit status -2), or an ImportError of dartpy
    interrupted in its initialisation."""
    node = NodeProcess(domain, {"network_directory": str(networks)}, namespace="/hasty")
    process = subprocess.Popen(ended_with_parent(node.command), env=node.environment, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True)  # fmt: skip
    time.sleep(delay)
    started = process_tree(process.pid)[1:]
    os.killpg(process.pid, signal.SIGINT)
    output, _ = process.communicate(timeout=30.0)
    assert process.returncode == 0, output
    assert "Traceback" not in output and "Error" not in output, output
    poll(lambda: not any(running(pid) for pid in started), 5.0, period=0.1)
    assert not [pid for pid in started if running(pid)], (started, output)


def test_a_ctrl_c_held_by_the_launcher_stops_the_node_as_it_starts(domain, networks):
    """A Ctrl-C after the launcher's imports and before node.main's own handlers (during rclpy.init, tens of
    milliseconds) lands in the launcher's list of held signals, which it hands to node.main. Here the list
    holds one already: the node must stop by itself, quietly; before, it was held, never acted on, and the
    node served on until a second Ctrl-C (here: until the timeout)."""
    node = NodeProcess(domain, {"network_directory": str(networks)}, namespace="/held")
    run = ("import signal, sys; from human_limits_ros.node import main; "
           "sys.exit(main(sys.argv[1:], held_signals=[signal.SIGINT]))")  # fmt: skip
    finished = subprocess.run([sys.executable, "-c", run, *node.command[1:]], env=node.environment, timeout=60.0,
                              capture_output=True, text=True)  # fmt: skip
    assert finished.returncode == 0, finished.stderr
    assert "Traceback" not in finished.stderr and "Error" not in finished.stderr, finished.stderr


def test_ctrl_c_stops_a_node_started_with_sigint_ignored(domain, networks):
    """A shell's background job (and nohup) starts its children with SIGINT ignored, which a Python program
    keeps: the node must take Ctrl-C all the same (seen: a node that ignored it, killed after 30 s)."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # the child inherits the disposition
    try:
        process = NodeProcess(domain, {"network_directory": str(networks)}, namespace="/ignoring").start()
    finally:
        signal.signal(signal.SIGINT, previous)
    ignored = int(next(line for line in Path(f"/proc/{process.process.pid}/status").read_text().splitlines()
                       if line.startswith("SigIgn:")).split()[1], 16)  # fmt: skip
    assert process.stop(timeout=30.0) == 0, process.output()
    assert not ignored & (1 << (signal.SIGINT - 1))


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ("truncated weights", "does not match its model card"),
        ("truncated card", "left_arm.json: not a valid model card"),
        ("tampered card", "card is for limb 'right_arm', not 'left_arm'"),
        ("unparsable parameter file", "cannot start: "),
        ("bad value in the parameter file", "parameter simulate.margin: must be in"),
    ],
)
def test_a_faulty_network_or_parameter_file_stops_the_start_with_one_line(networks, tmp_path, fault, message):
    broken = copy_networks(tmp_path / "networks")
    params_file = None
    if fault == "truncated weights":
        weights = broken / "left_arm.npz"
        weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    elif fault == "truncated card":
        card = broken / "left_arm.json"
        card.write_text(card.read_text()[:100])
    elif fault == "tampered card":
        card = broken / "left_arm.json"
        card.write_text(card.read_text().replace('"limb": "left_arm"', '"limb": "right_arm"', 1))
    else:
        tree = yaml.safe_load(default_params_file().read_text())
        tree["/**/human_limits"]["ros__parameters"]["simulate"]["margin"] = 2.0
        text = yaml.safe_dump(tree) if fault.startswith("bad value") else "/**/human_limits: {ros__parameters: [1,"
        params_file = tmp_path / "params.yaml"
        params_file.write_text(text)
    lines = start_failure({"network_directory": str(broken)}, params_file)
    assert len(lines) == 1 and lines[0].startswith("human_limits: cannot start: "), lines
    assert message in lines[0]
