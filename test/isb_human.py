"""The second URDF human of the tests (test/data/isb_human.urdf, ISB conventions) and its links file, and poses
within a URDF limb's joint limits; shared by the URDF tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from human_limits_ros.urdf import UrdfLimb

DATA = Path(__file__).resolve().parent / "data"
ISB_URDF = DATA / "isb_human.urdf"
ISB_LINKS = DATA / "isb_human_links.yaml"


def within_joint_limits(limb: UrdfLimb, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, n_joints) URDF joint values uniform within the limb's limits (a turn for a continuous joint)."""
    low = np.where(np.isfinite(limb.lower), limb.lower, -np.pi)
    high = np.where(np.isfinite(limb.upper), limb.upper, np.pi)
    return rng.uniform(low, high, size=(count, limb.n_joints))
