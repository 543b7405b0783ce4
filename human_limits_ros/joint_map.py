"""Joint names <-> per-limb pose arrays, without ROS.

A robot names its joints as its URDF does; the networks read q in the limb
table's order. A ``JointMap`` holds, for every served limb, the user's joint
names in q order (the limb table's ``dof_names`` unless remapped) and turns a
name/value list, the content of a sensor_msgs/JointState, into one array per
limb and back. Malformed input is a ``ValueError`` naming the problem; the only
thing passed over is joints of no served limb, which a robot's full joint
state legitimately carries.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .limbs import get_limb


@dataclass(frozen=True)
class JointMap:
    """Served limbs (in order) and each one's joint names in q order."""

    joints: Mapping[str, tuple[str, ...]]

    @classmethod
    def build(cls, limbs: Sequence[str], names: Mapping[str, Sequence[str]] | None = None) -> JointMap:
        """The map for ``limbs``; ``names`` remaps some of them (default: the limb table's dof_names)."""
        names = dict(names or {})
        if not limbs:
            raise ValueError("no limbs to serve")
        repeated = _repeated(limbs)
        if repeated:
            raise ValueError(f"limb listed twice: {', '.join(repeated)}")
        specs = [get_limb(limb) for limb in limbs]
        unserved = sorted(set(names) - set(limbs))
        if unserved:
            raise ValueError(f"joint names given for limbs not served: {', '.join(unserved)}")
        joints = {}
        for spec in specs:
            limb_names = tuple(names.get(spec.name, spec.dof_names))
            if len(limb_names) != spec.n_dof:
                raise ValueError(
                    f"{spec.name}: needs {spec.n_dof} joint names (for {', '.join(spec.dof_names)}), "
                    f"got {len(limb_names)}"
                )
            if not all(isinstance(name, str) and name.strip() == name and name for name in limb_names):
                raise ValueError(f"{spec.name}: joint names must be non-empty, without surrounding blanks: "
                                 f"{list(limb_names)}")  # fmt: skip
            joints[spec.name] = limb_names
        repeated = _repeated([name for limb_names in joints.values() for name in limb_names])
        if repeated:
            raise ValueError(f"joint names used twice: {', '.join(repeated)}")
        return cls(joints)

    @property
    def limbs(self) -> tuple[str, ...]:
        return tuple(self.joints)

    def names(self, limb: str) -> tuple[str, ...]:
        """The joint names of a served limb, in q order."""
        try:
            return self.joints[limb]
        except KeyError:
            raise ValueError(f"limb {limb!r} is not served; served: {', '.join(self.joints)}") from None

    def split(self, names: Sequence[str], values: Sequence[float], what: str = "positions") -> dict[str, np.ndarray]:
        """One (n_dof,) array per served limb present in ``names``, in the map's limb order.

        ``what`` names the values in messages ("positions", "efforts").
        """
        names = list(names)
        values = np.asarray(values, dtype=float)
        if not names:
            raise ValueError("empty joint state: no joint names")
        if values.shape != (len(names),):
            raise ValueError(f"{len(names)} joint names but {values.size} {what}")
        repeated = _repeated(names)
        if repeated:
            raise ValueError(f"duplicate joint names: {', '.join(repeated)}")
        index = {name: i for i, name in enumerate(names)}
        arrays = {}
        for limb, limb_names in self.joints.items():
            missing = [name for name in limb_names if name not in index]
            if len(missing) == len(limb_names):
                continue
            if missing:
                raise ValueError(f"{limb}: joints only partly present, missing {', '.join(missing)}")
            q = values[[index[name] for name in limb_names]]
            bad = ~np.isfinite(q)
            if bad.any():
                listed = ", ".join(f"{name} = {value}" for name, value in zip(limb_names, q, strict=True)
                                   if not np.isfinite(value))  # fmt: skip
                raise ValueError(f"{limb}: {what} not finite: {listed}")
            arrays[limb] = q
        if not arrays:
            raise ValueError(
                f"no joints of a served limb ({', '.join(self.joints)}) among {len(names)} joint names; "
                f"expected names like {', '.join(next(iter(self.joints.values())))}"
            )
        return arrays

    def join(self, arrays: Mapping[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
        """Names and concatenated values of the given limbs, in the order given: the reverse of ``split``."""
        names = [name for limb in arrays for name in self.names(limb)]
        return names, np.concatenate([np.asarray(array, dtype=float) for array in arrays.values()])

    def replace(self, names: Sequence[str], values: Sequence[float], arrays: Mapping[str, np.ndarray]) -> np.ndarray:
        """A copy of ``values`` (ordered as ``names``) with the given limbs' joints set from ``arrays``."""
        index = {name: i for i, name in enumerate(names)}
        updated = np.array(values, dtype=float)
        for limb, array in arrays.items():
            updated[[index[name] for name in self.names(limb)]] = array
        return updated


def _repeated(items: Sequence[str]) -> list[str]:
    return [item for item, count in Counter(items).items() if count > 1]
