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
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from human_limits_ros.limbs import LIMBS
from human_limits_ros.parameters import PARAMETERS, Settings
from human_limits_ros.simulation import SimulationLoop, SimulationNames
from human_limits_ros.testing import Recorder, poll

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


@pytest.fixture
def loop(node, models) -> Iterator[SimulationLoop]:
    """The default simulation settings (the left arm), without exploration: gravity and commands move it."""
    settings = Settings.from_parameters({spec.name: spec.default for spec in PARAMETERS}).simulation
    loop = SimulationLoop(node, dataclasses.replace(settings, exploration=False), {"left_arm": models("left_arm")},
                          NAMES)  # fmt: skip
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
