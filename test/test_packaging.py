"""The package as installed: the generated types import beside the repository's own modules."""

from __future__ import annotations

import importlib
from pathlib import Path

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
