"""Property-based fuzzing of the node's inputs over DDS (docs/reliability.md): every answer right or refused.

One node for the module (the default configuration, max_batch_size small so that batches beyond it are
cheap), a few hundred hypothesis examples per service: names empty, duplicated, very long, unicode,
unknown; values NaN, ±inf, 1e300, denormals, of wrong lengths; batch sizes 0, ragged, over the limit;
margins; IK targets and seeds; malformed ``~/effort_command``. Each answer is either a result that
agrees with the library or success=false with a message; the node never crashes, joint_states stay
finite, and afterwards a plain request gets the library's answer.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from geometry_msgs.msg import Point
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState

from human_limits_ros.cli import LimitsClient, poll
from human_limits_ros.limbs import LIMBS
from human_limits_ros.messages import float_array
from human_limits_ros.model import load_limb_model
from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK
from human_limits_ros.testing import NodeProcess, Recorder, connected_client, running_node

pytestmark = pytest.mark.timeout(300)

MAX_BATCH = 64
FLOAT32 = 1e-5  # radians: one pose with gradient runs the compiled float32 loops, batches the matrix products
EXAMPLES = 200
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])  # fmt: skip
NAMES = [name for limb in LIMBS.values() for name in limb.dof_names]
ARM = LIMBS["left_arm"]

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e300, -1e300, 5e-324, -0.0]),
                    st.floats(-4.0, 4.0))  # fmt: skip
names = st.one_of(st.sampled_from(NAMES), st.text(max_size=20), st.just(""), st.text(min_size=500, max_size=600),
                  st.sampled_from(["nobody", "ellbogen_ü_☃", "left_elbow ", "LEFT_ELBOW"]))  # fmt: skip
limb_names = st.one_of(st.sampled_from(list(LIMBS)), st.text(max_size=30))
margins = st.lists(st.one_of(numbers, st.floats(-0.2, 0.6)), max_size=1)  # float64[<=1]


@st.composite
def joint_states(draw) -> JointState:
    """Whole limbs in any order with odd values, perhaps one name dropped, doubled or foreign, or names at random;
    the positions as many as the names, or one more or fewer."""
    if draw(st.booleans()):
        chosen = draw(st.lists(st.sampled_from(list(LIMBS)), min_size=1, max_size=4, unique=True))
        joints = draw(st.permutations([name for limb in chosen for name in LIMBS[limb].dof_names]))
        joints += draw(st.lists(names, max_size=2))
        if draw(st.booleans()):
            del joints[draw(st.integers(0, len(joints) - 1))]
    else:
        joints = draw(st.lists(names, max_size=10))
    count = max(0, len(joints) + draw(st.sampled_from([0, 0, 0, -1, 1])))
    return JointState(name=joints, position=draw(st.lists(numbers, min_size=count, max_size=count)))


@pytest.fixture(scope="module")
def node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks, parameters={"max_batch_size": MAX_BATCH}) as process:
        yield process


@pytest.fixture(scope="module")
def client(ros, node) -> Iterator[LimitsClient]:
    with connected_client("test_fuzz_client") as client:
        yield client
    assert node.process.poll() is None, node.output()


@pytest.fixture(scope="module")
def library(networks):
    return {limb: load_limb_model(limb, networks) for limb in LIMBS}


def refused_or(answer, check) -> None:
    """success=false with a message, or ``check(answer)`` holds (--hypothesis-show-statistics counts both)."""
    event("answered" if answer.success else "refused")
    if answer.success:
        check(answer)
    else:
        assert answer.message.strip(), answer


def matches_the_library(library, limbs) -> None:
    for limb in limbs:
        value = library[limb.limb].value(np.asarray(limb.positions)[None])[0]
        assert limb.value == pytest.approx(value, abs=FLOAT32), limb


@FUZZ
@given(state=joint_states(), with_gradient=st.booleans())
def test_check_pose(client, library, state, with_gradient):
    answer = client.call("check_pose", CheckPose.Request(state=state, with_gradient=with_gradient))
    refused_or(answer, lambda answer: matches_the_library(library, answer.limbs))


@st.composite
def batches(draw) -> tuple[str, list[float]]:
    limb = draw(limb_names)
    width = LIMBS[limb].n_dof if limb in LIMBS else 4
    count = draw(st.sampled_from([0, 1, 2, 7, MAX_BATCH, MAX_BATCH + 1, 2 * MAX_BATCH]))
    ragged = draw(st.sampled_from([0, 0, 0, 1, -1]))
    size = max(0, count * width + ragged)
    fill = draw(st.lists(numbers, min_size=1, max_size=5))
    return limb, [fill[i % len(fill)] if i % 3 else float(draw(st.floats(-1.0, 1.0))) for i in range(size)]


@FUZZ
@given(batch=batches(), with_gradient=st.booleans())
def test_check_batch(client, library, batch, with_gradient):
    limb, positions = batch
    request = CheckBatch.Request(limb=limb, positions=float_array(np.array(positions)), with_gradient=with_gradient)

    def check(answer) -> None:
        poses = np.asarray(positions).reshape(-1, LIMBS[limb].n_dof)
        assert len(poses) <= MAX_BATCH
        value, _ = library[limb].evaluate(poses, gradient=False)
        np.testing.assert_allclose(answer.values, value, atol=FLOAT32)
        assert len(answer.gradients) == (poses.size if with_gradient else 0)

    refused_or(client.call("check_batch", request), check)


@FUZZ
@given(state=joint_states(), margin=margins)
def test_project_pose(client, library, state, margin):
    def check(answer) -> None:
        for limb in answer.limbs:
            wanted = margin[0] if margin else limb.safety_margin
            assert limb.in_box and limb.value >= wanted - 1e-9, (limb, margin)
        matches_the_library(library, answer.limbs)

    refused_or(client.call("project_pose", ProjectPose.Request(state=state, margin=margin)), check)


@settings(FUZZ, max_examples=EXAMPLES // 2)
@given(limb=st.one_of(st.sampled_from(list(LIMBS)), limb_names),
       target=st.one_of(st.tuples(*[st.floats(-0.6, 0.6)] * 3), st.tuples(numbers, numbers, numbers)),
       initial=st.one_of(st.just([]), st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
                         st.lists(numbers, max_size=6)),
       enforce=st.booleans(), margin=margins)  # fmt: skip
def test_solve_ik(client, library, limb, target, initial, enforce, margin):
    x, y, z = target
    request = SolveIK.Request(limb=limb, target=Point(x=x, y=y, z=z), initial_positions=initial,
                              enforce_limits=enforce, margin=margin)  # fmt: skip

    def check(answer) -> None:
        assert answer.reach_error <= 0.01  # ik.tolerance
        value, _ = library[limb].evaluate(np.asarray(answer.positions)[None], gradient=False)
        assert answer.value == pytest.approx(value[0], abs=FLOAT32)
        assert not enforce or answer.value >= answer.margin - 1e-9

    refused_or(client.call("solve_ik", request, timeout=30.0), check)


@pytest.fixture(scope="module")
def efforts(client):
    publisher = client.node.create_publisher(JointState, f"{client.target}/effort_command", 10)
    poll(publisher.get_subscription_count, 5.0)
    yield publisher
    client.node.destroy_publisher(publisher)


@FUZZ
@given(state=joint_states())
def test_effort_command(efforts, state):
    efforts.publish(JointState(name=state.name, effort=state.position))
    time.sleep(0.002)


def test_afterwards_the_simulator_is_finite_and_a_plain_request_is_right(client, library, node):
    states = Recorder(client.node, JointState, "/joint_states")
    states.next()
    time.sleep(0.5)
    for _, message in states.messages:
        assert np.all(np.isfinite(message.position)) and np.all(np.isfinite(message.velocity))
        assert np.all(np.isfinite(message.effort))
    state = JointState(name=list(ARM.dof_names), position=ARM.neutral.tolist())
    answer = client.call("check_pose", CheckPose.Request(state=state))
    assert answer.success
    matches_the_library(library, answer.limbs)
    assert node.process.poll() is None
    assert "Traceback" not in node.output()
