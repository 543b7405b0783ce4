"""The package as installed: the generated types import beside the repository's own modules."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]


def test_generated_types_import_beside_the_repository_modules():
    """The venv of scripts/setup.sh: msg/srv from the CMake build, the hand-written modules editable."""
    from human_limits_ros.msg import LimbCheck
    from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK

    for kind in (LimbCheck, CheckPose, CheckBatch, ProjectPose, SolveIK):
        assert kind.__module__.startswith(("human_limits_ros.msg.", "human_limits_ros.srv."))
    assert CheckPose.Request().with_gradient is False  # the type support loads (a real message)
    for module in ("human_limits_ros.node", "human_limits_ros.model", "human_limits_ros.sim"):
        source = Path(importlib.import_module(module).__file__).resolve()
        assert source.parent == REPOSITORY / "human_limits_ros", source


# Each layer imports only the ones below it (README "How the code is layered"): importing a module of a layer
# in a fresh interpreter loads none of the packages the layers above it bring in.
LAYERS = {
    "human_limits_ros.features": ("torch", "dartpy", "rclpy", "pinocchio"),
    "human_limits_ros.model": ("torch", "dartpy", "rclpy"),
    "human_limits_ros.projection": ("torch", "dartpy", "rclpy"),
    "human_limits_ros.ik": ("torch", "dartpy", "rclpy"),
    "human_limits_ros.handed_back": ("torch", "dartpy", "rclpy"),
    "human_limits_ros.directions": ("torch", "dartpy", "rclpy", "pinocchio"),
    "human_limits_ros.chain": ("torch", "dartpy", "rclpy"),
    "human_limits_ros.urdf": ("torch", "dartpy", "rclpy"),
    "human_limits_ros.training": ("dartpy", "rclpy"),
    "human_limits_ros.training_cli": ("dartpy", "rclpy"),
    "human_limits_ros.refinement": ("dartpy", "rclpy"),
    "human_limits_ros.sim_step": ("torch", "dartpy", "rclpy"),  # the step's kernels need no DART
    "human_limits_ros.sim": ("torch", "rclpy"),
    "human_limits_ros.simulated_refinement": ("rclpy",),
    # The console scripts' module spawns the simulation process before the node's imports, so that the two
    # import side by side (docs/reliability.md, "The start"); the process's interpreter imports it too. Heavy
    # imports there would run one after the other again.
    "human_limits_ros.launcher": ("numpy", "numba", "scipy", "rclpy", "dartpy", "torch", "pinocchio"),
}


@pytest.mark.parametrize("module", sorted(LAYERS))
def test_each_layer_imports_without_the_layers_above(module):
    probe = f"import sys, {module}; print(' '.join(sorted(m for m in {LAYERS[module]!r} if m in sys.modules)))"
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert loaded.split() == [], f"{module} loads {loaded.strip()}"

