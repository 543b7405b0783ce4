"""The second URDF human of the tests (test/data/isb_human.urdf, ISB conventions) and its links file, poses
within a URDF limb's joint limits and URDFs with narrowed limits; shared by the URDF tests."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from human_limits_ros.urdf import UrdfLimb

DATA = Path(__file__).resolve().parent / "data"
ISB_URDF = DATA / "isb_human.urdf"
ISB_LINKS = DATA / "isb_human_links.yaml"


def narrowed_limits(urdf: str, limits: dict[str, tuple[float, float]]) -> str:
    """The URDF (its XML text) with these revolute joints' limits replaced."""
    for joint, (lower, upper) in limits.items():
        pattern = re.compile(rf'(<joint name="{joint}" type="revolute">.*?<limit[^>]*?lower=")[^"]*("[^>]*?upper=")'
                             r'[^"]*(")', re.S)  # fmt: skip
        urdf, count = pattern.subn(rf"\g<1>{lower}\g<2>{upper}\g<3>", urdf, count=1)
        assert count == 1, joint
    return urdf


def within_joint_limits(limb: UrdfLimb, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, n_joints) URDF joint values uniform within the limb's limits (a turn for a continuous joint)."""
    low = np.where(np.isfinite(limb.lower), limb.lower, -np.pi)
    high = np.where(np.isfinite(limb.upper), limb.upper, np.pi)
    return rng.uniform(low, high, size=(count, limb.n_joints))
