"""The human-limits CLI, run as its console script against a running node, answers checked against the library."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator

import numpy as np
import pytest

from human_limits_ros.ik import end_point
from human_limits_ros.model import load_limb_model
from human_limits_ros.testing import NodeProcess, child_environment, console_script, running_node

pytestmark = pytest.mark.timeout(90)

POSE = {"left_shoulder_z": 0.1, "left_shoulder_x": 0.2, "left_shoulder_y": 0.0, "left_elbow": 1.2}


@pytest.fixture(scope="module")
def node(domain, networks) -> Iterator[NodeProcess]:
    with running_node(domain, networks) as process:
        yield process


@pytest.fixture(scope="module")
def arm(networks):
    return load_limb_model("left_arm", networks)


def human_limits(node: NodeProcess, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([console_script("human-limits"), *args], env=child_environment(node.domain_id),
                          capture_output=True, text=True, timeout=60)  # fmt: skip


def pairs(pose: dict[str, float]) -> list[str]:
    return [f"{name}={float(value)!r}" for name, value in pose.items()]


def test_check_prints_each_limb_and_its_c(node, arm):
    done = human_limits(node, "check", *pairs(POSE), "head_pan=0.3")
    assert done.returncode == 0, done.stderr
    value = arm.value(np.array([list(POSE.values())]))[0]
    margin = arm.safety_margin
    verdict = ("safe" if value >= margin else "valid, within the safety margin") if value > 0 else "INVALID"
    assert done.stdout.splitlines()[0] == (
        f"left_arm: {verdict} (C = {value:+.4f} rad ({np.degrees(value):+.2f}°), "
        f"safety margin {margin:+.4f} rad ({np.degrees(margin):+.2f}°))"
    )
    assert "left_elbow" in done.stdout and "+1.2000 rad (  +68.75°)" in done.stdout


def test_check_json_with_gradient(node, arm):
    done = human_limits(node, "check", "--json", "--gradient", *pairs(POSE))
    answer = json.loads(done.stdout)
    value, gradient = arm.evaluate(np.array([list(POSE.values())]))
    (check,) = answer["limbs"]
    assert answer["success"] and check["limb"] == "left_arm"
    assert check["value"] == pytest.approx(value[0], abs=1e-12)
    np.testing.assert_allclose(check["gradient"], gradient[0], atol=1e-12)


def test_ik_answers_with_a_valid_pose(node, arm, rng):
    candidates = arm.spec.sample_box(500, rng)
    reachable = candidates[arm.value(candidates) > 0.1][:1]
    target = end_point(arm, reachable, None, jacobian=False)[0][0]
    done = human_limits(node, "ik", "--json", "left_arm", *map(str, target))
    answer = json.loads(done.stdout)
    assert done.returncode == (0 if answer["success"] else 1)
    assert answer["valid"] and arm.is_valid(np.array([answer["positions"]]))[0]
    text = human_limits(node, "ik", "left_arm", *map(str, target))
    assert text.stdout.startswith("left_arm: ") and "left_elbow" in text.stdout


def test_project_moves_an_invalid_pose_to_a_valid_one(node, arm, rng):
    candidates = arm.spec.sample_box(500, rng)
    invalid = candidates[arm.value(candidates) < -0.1][0]
    done = human_limits(node, "project", "--json", "--margin", "0.05", *pairs(dict(zip(POSE, invalid, strict=True))))
    answer = json.loads(done.stdout)
    assert done.returncode == (0 if answer["success"] else 1)
    if answer["success"]:
        assert arm.value(np.array([answer["projected"]["position"]]))[0] >= 0.05 - 1e-6


def test_watch_echoes_joint_states_with_c(node):
    done = human_limits(node, "watch", "--count", "2")
    assert done.returncode == 0, done.stderr
    blocks = done.stdout.split("--- /joint_states stamp ")[1:]
    assert len(blocks) == 2, done.stdout
    assert all("left_arm: " in block and "(C = " in block and "rad/s" in block for block in blocks), done.stdout
    as_json = human_limits(node, "watch", "--json", "--count", "1")
    assert as_json.returncode == 0, as_json.stderr
    record = json.loads(as_json.stdout)
    assert record["state"]["name"] == list(POSE) and record["check"]["success"]


def test_watch_into_a_pipe_that_closes_exits_quietly(node):
    """``human-limits watch | head -3``: no traceback when head has read its lines and left."""
    pipeline = f"{console_script('human-limits')} watch | head -3; exit ${{PIPESTATUS[0]}}"
    done = subprocess.run(["bash", "-c", pipeline], env=child_environment(node.domain_id), capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert len(done.stdout.splitlines()) == 3 and done.stdout.startswith("--- /joint_states stamp ")


def test_refused_request_prints_the_reason(node):
    done = human_limits(node, "check", "head_pan=0.1")
    assert done.returncode == 1 and "refused: no joints of a served limb" in done.stderr


def test_malformed_pairs_are_a_usage_error(node):
    done = human_limits(node, "check", "left_elbow")
    assert done.returncode == 2 and "expected name=radians, got 'left_elbow'" in done.stderr


def test_absent_node_times_out_with_a_clear_message(node):
    done = human_limits(node, "check", "--node", "/nobody/home", "--timeout", "1", "left_elbow=1")
    assert done.returncode == 3
    assert "/nobody/home/check_pose is not offered within 1 s: is human_limits_node running" in done.stderr
