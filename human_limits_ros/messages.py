"""ROS messages from library results: float64[] fields filled in one copy, and a limb's check as a LimbCheck.

A pose is valid by the project's one rule (``model.valid``): inside the training box and C(q) > 0; safe
when C(q) >= the limb's safety margin too. C is in radians (docs/distance.md); people also read degrees.
"""

from __future__ import annotations

import array
from collections.abc import Sequence

import numpy as np

from human_limits_ros.msg import LimbCheck

from .model import LimbModel, valid


def float_array(values: np.ndarray) -> array.array:
    """A float64[] field's own type, filled by one copy (a list would be checked element by element)."""
    converted = array.array("d")
    converted.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return converted


def limb_check(model: LimbModel, names: Sequence[str], q: np.ndarray, with_gradient: bool) -> LimbCheck:
    """The LimbCheck of one pose (n_dof,) of a limb."""
    value, gradient = model.evaluate(q[None], gradient=with_gradient)
    in_box = bool(model.spec.in_box(q))
    margin = model.default_margin
    return LimbCheck(
        limb=model.name, joint_names=list(names), positions=float_array(q), in_box=in_box,
        value=float(value[0]), valid=bool(valid(in_box, value[0])), safety_margin=margin,
        safe=bool(in_box and value[0] >= margin),
        gradient=float_array(gradient[0]) if with_gradient else array.array("d"),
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
