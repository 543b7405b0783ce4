"""The simulation loop in this process, on a node of its own: the limb's state and diagnostics published under
the names it is given, effort commands and reset. Real rclpy, DART and shipped networks; the loop in the
node's simulation process, over DDS, is test_simulation_process's."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Iterator

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from isb_human import ISB_LINKS, ISB_URDF
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from human_limits_ros.cli import poll
from human_limits_ros.limbs import LIMBS
from human_limits_ros.parameters import PARAMETERS, Settings
from human_limits_ros.simulation import SimulationLoop, SimulationNames
from human_limits_ros.testing import Recorder
from human_limits_ros.urdf_joints import urdf_joint_map

pytestmark = pytest.mark.timeout(120)

ARM = LIMBS["left_arm"]
NAMES = SimulationNames(node="/loop/human_limits", joint_states="/loop/joint_states",
                        markers="/loop/human_limits/markers", effort_command="/loop/human_limits/effort_command",
                        diagnostics="/loop/diagnostics")  # fmt: skip


@pytest.fixture
def node(ros) -> Iterator[Node]:
    """A node of this process whose executor spins in a thread of its own."""
    node = rclpy.create_node("test_simulation_loop")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    yield node
    executor.shutdown()
    spinner.join(5.0)
    node.destroy_node()


def started_loop(node: Node, models, **parameters) -> SimulationLoop:
    """The loop of the simulation settings with these parameters (name -> value) over the defaults."""
    values = {spec.name: spec.default for spec in PARAMETERS} | parameters
    settings = Settings.from_parameters(values).simulation
    return SimulationLoop(node, dataclasses.replace(settings, exploration=False), {"left_arm": models("left_arm")},
                          NAMES)  # fmt: skip


@pytest.fixture
def loop(node, models) -> Iterator[SimulationLoop]:
    """The default simulation settings (the left arm), without exploration: gravity and commands move it."""
    loop = started_loop(node, models)
    yield loop
    loop.stop()


def test_the_loop_publishes_the_limbs_state_and_diagnostics_under_the_names_given(node, loop):
    states = Recorder(node, JointState, NAMES.joint_states, depth=1000)
    diagnostics = Recorder(node, DiagnosticArray, NAMES.diagnostics)
    state = states.next()
    assert list(state.name) == list(ARM.dof_names)
    assert len(state.position) == len(state.velocity) == len(state.effort) == ARM.n_dof
    assert np.all(np.isfinite(state.position)) and np.all(np.asarray(state.effort) == 0.0)  # no command, no noise
    (status,) = diagnostics.next(timeout=5.0).status
    assert (status.name, status.hardware_id) == ("/loop/human_limits: left_arm", "left_arm")
    fields = {item.key: item.value for item in status.values}
    assert fields["enforce_learned_limits"] == "True" and float(fields["margin"]) == loop.settings.margin
    assert int(fields["steps"]) == pytest.approx(float(fields["sim_time"]) / loop.settings.dt, abs=1.0)
    assert fields["divergences"] == "0"


def test_an_effort_command_moves_the_limb_until_reset_puts_it_back(node, loop):
    simulator, initial = loop.limbs["left_arm"].simulator, loop.settings.initial_positions["left_arm"]
    publisher = node.create_publisher(JointState, NAMES.effort_command, 10)
    assert poll(publisher.get_subscription_count, 5.0), "the loop does not subscribe to its effort command"
    publisher.publish(JointState(name=list(ARM.dof_names), effort=[0.0, 0.0, 0.0, 6.0]))  # flex the elbow
    assert poll(lambda: simulator.positions[3] >= initial[3] + 0.3, 5.0), simulator.positions
    loop.stop()  # no tick moves the arm between the reset and the reading below
    assert loop.reset() == f"reset left_arm to {np.round(initial, 3).tolist()}"
    np.testing.assert_allclose(simulator.positions, initial, rtol=0, atol=1e-12)
    assert simulator.steps == 0 and np.all(simulator.velocities == 0.0)
    np.testing.assert_array_equal(loop.limbs["left_arm"].command, 0.0)  # the command ended with the reset


def test_urdf_efforts_that_are_torques_beyond_the_limit_in_the_limbs_dofs_are_rejected(node, models, capfd):
    """The ISB arm's efforts reach the limb's DOFs through (J^T)^+, which grows as 1/(the elbow's flexion) near a
    straight elbow: with it bent 0.3° 1 N m a joint is 237 N m in q, beyond simulate.max_effort (200 N m), and is
    rejected with a warning as efforts beyond it are; 0.5 N m a joint there (119 N m in q) is applied."""
    values = [0.2985, 0.5268, 0.6465, 0.005, -1.3656, -0.8967]  # URDF joint values, C = 15° there
    initial = urdf_joint_map(ISB_URDF, ISB_LINKS, ["left_arm"]).to_limb("left_arm", np.array(values),
                                                                        jacobian=False)[0][0]  # fmt: skip
    loop = started_loop(node, models, **{"urdf.file": str(ISB_URDF), "urdf.links_file": str(ISB_LINKS),
                                         "simulate.gravity": [0.0, 0.0, 0.0],
                                         "simulate.initial_positions.left_arm": initial.tolist()})  # fmt: skip
    publisher = node.create_publisher(JointState, NAMES.effort_command, 10)
    try:
        names, command = list(loop.settings.joint_map.names("left_arm")), loop.limbs["left_arm"]
        assert poll(publisher.get_subscription_count, 5.0)
        publisher.publish(JointState(name=names, effort=[1.0] * len(names)))
        logged = []
        assert poll(lambda: logged.append(capfd.readouterr().err) or "torques beyond simulate.max_effort = 200 N m "
                    "in its DOFs: left_arm 237" in "".join(logged), 5.0), "".join(logged)  # fmt: skip
        np.testing.assert_array_equal(command.command, 0.0)
        publisher.publish(JointState(name=names, effort=[0.5] * len(names)))
        assert poll(lambda: np.any(command.command != 0.0), 5.0)
        assert np.abs(command.command).max() == pytest.approx(118.6, abs=0.1)
    finally:
        loop.stop()
        node.destroy_publisher(publisher)
