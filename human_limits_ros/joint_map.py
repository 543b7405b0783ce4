"""Joint names <-> per-limb pose arrays, without ROS.

A robot names its joints as its URDF does; the networks read q in the limb
table's order. A ``JointMap`` holds, for every served limb, the user's joint
names in q order (the limb table's ``dof_names`` unless remapped) and turns a
name/value list, the content of a sensor_msgs/JointState, into one array per
limb and back. Malformed input is a ``ValueError`` naming the problem; the only
thing passed over is joints of no served limb, which a robot's full joint
state legitimately carries. Here a limb's joints are its q; ``urdf_joints.UrdfJointMap``
overrides the conversions for a URDF's joints and searches in them, so that callers go
through ``to_limb``, ``from_limb``, ``judge``, ``project`` and ``solve_ik`` alike for both.
Joint names and URDF maps: docs/urdf.md.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .ik import solve_ik
from .kinematics import check_poses
from .limbs import get_limb
from .model import LimbModel, at_margin, valid
from .projection import joint_distance, project_to_valid


@dataclass(frozen=True)
class Judgement:
    """A limb's poses judged: q (N, n_dof), in_box, C (N,) and dC/d(the map's joints) (N, n_joints) or None."""

    limb: str
    q: np.ndarray
    in_box: np.ndarray
    value: np.ndarray
    gradient: np.ndarray | None
    margin: float  # the limb's safety margin (radians)

    @property
    def valid(self) -> np.ndarray:
        return valid(self.in_box, self.value)

    @property
    def safe(self) -> np.ndarray:
        return at_margin(self.in_box, self.value, self.margin)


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
        repeated = repeated_names(limbs)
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
        repeated = repeated_names([name for limb_names in joints.values() for name in limb_names])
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

    def split(self, names: Sequence[str], values: Sequence[float], what: str = "positions",
              limbs: str = "a served limb") -> dict[str, np.ndarray]:  # fmt: skip
        """One (n_dof,) array per limb of the map present in ``names``, in the map's limb order.

        ``what`` names the values in messages ("positions", "efforts"), ``limbs`` the map's limbs in them ("a
        simulated limb" for the simulation's).
        """
        names = list(names)
        values = np.asarray(values, dtype=float)
        if not names:
            raise ValueError("empty joint state: no joint names")
        if values.shape != (len(names),):
            raise ValueError(f"{len(names)} joint names but {values.size} {what}")
        repeated = repeated_names(names)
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
                f"no joints of {limbs} ({', '.join(self.joints)}) among {len(names)} joint names; "
                f"expected names like {', '.join(next(iter(self.joints.values())))}"
            )
        return arrays

    def subset(self, limbs: Sequence[str]) -> JointMap:
        """The map of some of its limbs."""
        return JointMap.build(limbs, {limb: self.names(limb) for limb in limbs})

    def join(self, arrays: Mapping[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
        """Names and concatenated values of the given limbs, in the order given: the reverse of ``split``."""
        names = [name for limb in arrays for name in self.names(limb)]
        return names, np.concatenate([self._limb_values(limb, array) for limb, array in arrays.items()])

    def replace(self, names: Sequence[str], values: Sequence[float], arrays: Mapping[str, np.ndarray]) -> np.ndarray:
        """A copy of ``values`` (ordered as ``names``) with the given limbs' joints set from ``arrays``."""
        index = {name: i for i, name in enumerate(names)}
        updated = np.array(values, dtype=float)
        for limb, array in arrays.items():
            missing = [name for name in self.names(limb) if name not in index]
            if missing:
                raise ValueError(f"{limb}: the names lack {', '.join(missing)}")
            updated[[index[name] for name in self.names(limb)]] = self._limb_values(limb, array)
        return updated

    def _limb_values(self, limb: str, array: np.ndarray) -> np.ndarray:
        """One value per joint of the limb, as floats, else ValueError."""
        values, count = np.asarray(array, dtype=float), len(self.names(limb))
        if values.shape != (count,):
            raise ValueError(f"{limb}: need {count} joint values ({', '.join(self.names(limb))}), got {values.shape}")
        return values

    # -- the limb's coordinates: here the joints are q itself (urdf_joints.UrdfJointMap maps a URDF's) ------
    def to_limb(self, limb: str, values: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """q (N, n_dof) of the limb's joint values (N, n_joints), and J = dq/d(joint values) (N, n_dof, n_joints),
        None where it is the identity (as here)."""
        return check_poses(get_limb(limb), np.atleast_2d(np.asarray(values, dtype=float))), None

    def from_limb(self, limb: str, q: np.ndarray) -> np.ndarray:
        """The joint values (N, n_joints) of poses q (N, n_dof)."""
        return np.array(q, dtype=float)

    def held(self, limb: str) -> tuple[str, ...]:
        """The limb's DOFs the joints cannot move, held at the limb's neutral value (none here)."""
        return ()

    def beyond_limits(self, limb: str, values: np.ndarray) -> list[str]:
        """The joints of joint values (n_joints,) beyond limits of their own, which projection and IK keep: none
        here (the training box is the limits, and ``in_box`` says it)."""
        return []

    def distance(self, model: LimbModel, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N,) the distance between joint values (N, n_joints): here projection.joint_distance."""
        return joint_distance(model, np.atleast_2d(a), np.atleast_2d(b))

    def search_model(self, model: LimbModel) -> LimbModel:
        """The model ``project`` and ``solve_ik`` search with, over the box they search in: here the limb's, in q."""
        return model

    def project(self, model: LimbModel, values: np.ndarray, margin: float) -> np.ndarray:
        """Joint values (N, n_joints) projected to C >= margin (``projection.project_to_valid``): here in q."""
        return project_to_valid(model, values, margin).positions

    def solve_ik(self, model: LimbModel, target: np.ndarray, initial: np.ndarray | None, enforce_limits: bool,
                 lengths: np.ndarray, margin: float, restarts: int) -> np.ndarray:  # fmt: skip
        """``ik.solve_ik`` for one target (3,) from joint values ``initial`` (n_joints,) or None (the neutral pose):
        the answer (n_joints,); here in q."""
        first = None if initial is None else np.atleast_2d(initial)
        return solve_ik(model, np.atleast_2d(target), first, enforce_limits=enforce_limits, lengths=lengths,
                        margin=margin, restarts=restarts).positions[0]  # fmt: skip

    def judge(self, model: LimbModel, values: np.ndarray, with_gradient: bool = False) -> Judgement:
        """In box, C and (with_gradient) dC/d(joint values) = dC/dq J by the chain rule, for (N, n_joints) values."""
        q, jac = self.to_limb(model.name, values, jacobian=with_gradient)
        value, gradient = model.evaluate(q, gradient=with_gradient)
        if with_gradient and jac is not None:
            gradient = np.einsum("ni,nij->nj", gradient, jac)
        return Judgement(limb=model.name, q=q, in_box=model.spec.in_box(q), value=value, gradient=gradient,
                         margin=model.default_margin)  # fmt: skip

    def joint_motion(self, limb: str, q: np.ndarray, velocity: np.ndarray, torque: np.ndarray,
                     seed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Positions, velocities and efforts in the joints of one simulated pose (n_dof,): here as they are."""
        return q, velocity, torque

    def limb_torque(self, limb: str, values: np.ndarray, efforts: np.ndarray) -> np.ndarray:
        """The torque (n_dof,) in q of efforts in the joints (n_joints,) at joint values ``values``: here the same."""
        return efforts


@dataclass(frozen=True)
class JointProjection:
    """Poses projected to C >= margin, in the map's joints."""

    values: np.ndarray  # (N, n_joints)
    judgement: Judgement  # of ``values``
    success: np.ndarray  # (N,) in the box with C >= margin at ``values``
    distance: np.ndarray  # (N,) radians moved, in the map's joints


def project_joints(model: LimbModel, joint_map: JointMap, values: np.ndarray, margin: float) -> JointProjection:
    """Joint values (N, n_joints) projected to C >= margin in the map's joints (``JointMap.project``), the answer
    judged as the map reads it."""
    values = np.atleast_2d(np.asarray(values, dtype=float))
    answer = joint_map.project(model, values, margin)
    judged = joint_map.judge(model, answer)
    return JointProjection(values=answer, judgement=judged, success=at_margin(judged.in_box, judged.value, margin),
                           distance=joint_map.distance(model, answer, values))  # fmt: skip


@dataclass(frozen=True)
class JointIK:
    values: np.ndarray  # (n_joints,)
    judgement: Judgement  # of ``values``, one pose
    reach_error: float  # metres, of ``values``


def solve_joints_ik(model: LimbModel, joint_map: JointMap, target: np.ndarray, initial: np.ndarray | None,
                    enforce_limits: bool, lengths: np.ndarray, margin: float, restarts: int) -> JointIK:  # fmt: skip
    """IK for one target (3,) in the map's joints (``JointMap.solve_ik``) from joint values ``initial``
    (n_joints,) or None (the neutral pose); the answer judged and its reach measured as the map reads it."""
    answer = joint_map.solve_ik(model, target, initial, enforce_limits, lengths, margin, restarts)
    judged = joint_map.judge(model, answer[None])
    point, _ = model.end_point(judged.q, lengths, jacobian=False)
    return JointIK(values=answer, judgement=judged, reach_error=float(np.linalg.norm(point[0] - target)))


def repeated_names(items: Sequence[str]) -> list[str]:
    """The names that occur more than once (a joint or limb claimed twice)."""
    return [item for item, count in Counter(items).items() if count > 1]
