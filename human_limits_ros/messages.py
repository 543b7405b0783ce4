"""ROS messages from library results: float64[] fields filled in one copy, and a limb's check as a LimbCheck.

A pose is valid by the project's one rule (``model.valid``, applied by ``joint_map.Judgement``): inside the
training box and C(q) > 0; safe when C(q) >= the limb's safety margin too. C is in radians (docs/distance.md);
people also read degrees.
"""

from __future__ import annotations

import array
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from human_limits_ros.msg import LimbCheck

from .joint_map import JointMap, Judgement


def float_array(values: np.ndarray) -> array.array:
    """A float64[] field's own type, filled by one copy (a list would be checked element by element)."""
    converted = array.array("d")
    converted.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return converted


def limb_check(judgement: Judgement, names: Sequence[str], positions: np.ndarray, index: int = 0) -> LimbCheck:
    """The LimbCheck of pose ``index`` of a judgement (``JointMap.judge``), whose joint values (n_joints,) are
    ``positions`` under ``names``: the limb's own q, or a URDF's joints."""
    gradient = judgement.gradient
    return LimbCheck(
        limb=judgement.limb, joint_names=list(names), positions=float_array(positions),
        in_box=bool(judgement.in_box[index]), value=float(judgement.value[index]),
        valid=bool(judgement.valid[index]), safety_margin=judgement.margin, safe=bool(judgement.safe[index]),
        gradient=float_array(gradient[index]) if gradient is not None else array.array("d"),
    )  # fmt: skip


def radians_and_degrees(value: float) -> str:
    """A C value or margin for people: radians, with degrees beside them."""
    return f"{value:+.4f} rad ({np.degrees(value):+.2f}°)"


def check_verdict(check: LimbCheck) -> str:
    if not check.in_box:
        return "outside the box"
    if not check.valid:
        return "invalid"
    return "safe" if check.safe else "valid, within the safety margin"


def describe_checks(checks: Sequence[LimbCheck]) -> str:
    """One line for people: each limb's verdict and C."""
    return "; ".join(f"{check.limb} {check_verdict(check)} (C = {radians_and_degrees(check.value)})"
                     for check in checks)  # fmt: skip


def held_note(joint_map: JointMap, limbs: Iterable[str]) -> str:
    """For people: the DOFs of these limbs that the joints cannot move (a URDF's legs without ankles), if any."""
    held = [name for limb in limbs for name in joint_map.held(limb)]
    return f"; held at the neutral pose (no URDF joint moves them): {', '.join(held)}" if held else ""


def beyond_limits_note(joint_map: JointMap, values: Mapping[str, np.ndarray]) -> str:
    """For people: the joints of the given limbs' values beyond the URDF's limits, which a projection brings within
    them (though CheckPose may call the pose safe), if any."""
    beyond = [(limb, joint_map.beyond_limits(limb, v)) for limb, v in values.items()]
    return "".join(f"; {limb}: {', '.join(names)} beyond the URDF's limits, brought within them"
                   for limb, names in beyond if names)  # fmt: skip


def urdf_joints_line(joint_map: JointMap) -> str:
    """For the log: each limb's URDF joints, and what it holds."""
    return "; ".join(f"{limb}: {', '.join(joint_map.names(limb))}"
                     + (f" (holds {', '.join(joint_map.held(limb))})" if joint_map.held(limb) else "")
                     for limb in joint_map.limbs)  # fmt: skip
