"""The second URDF human of the tests (test/data/isb_human.urdf, ISB conventions) and its links file, and URDFs
with narrowed limits; shared by the URDF tests."""

from __future__ import annotations

import re
from pathlib import Path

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
