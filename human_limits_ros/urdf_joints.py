"""URDF-named limbs: a JointMap whose joints are a URDF human's, for the node and ``human-limits audit``.

``urdf_joint_map`` builds one from a URDF (its text or a path) and a links file (the format of
config/ros4hri_links.yaml, ``{id}`` substituted): each limb's joints are those of its ``urdf.UrdfLimb``,
``to_limb`` gives q and J = dq/dq_urdf, ``judge`` chains dC/dq into dC/dq_urdf, ``from_limb`` goes back.
A DOF the URDF lacks is held at the limb's neutral value. Projection and IK search in the URDF's moving joints
within their limits (``JointSpaceModel``).
``for_body`` renames the joints for another ROS4HRI body (the body id ends every joint name); bodies differ
in size only, which the map, built on segment directions, does not see. No ROS here. docs/urdf.md.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .ik import solve_ik
from .joint_map import JointMap, repeated_names
from .kinematics import check_poses
from .limbs import JointBox, frozen, get_limb, wrapped_difference
from .model import MARGIN_RANGE, LimbModel
from .projection import project_to_valid
from .urdf import UrdfLimb, load_links, one_line

ROS4HRI_LINKS = "ros4hri_links.yaml"
PACKAGE = "human_limits_ros"
# ROS4HRI (REP-155): a tracked body's joint state, and what this package publishes beside it.
BODY_TOPIC = re.compile(r"^/humans/bodies/([A-Za-z0-9_]+)/joint_states$")
JOINT_STATE = "sensor_msgs/msg/JointState"  # their type, as the ROS graph and rosbag2 name it


def body_topic(body_id: str, leaf: str = "joint_states") -> str:
    return f"/humans/bodies/{body_id}/{leaf}"


def shipped_config(name: str) -> Path:
    """A file of the package's config/: beside the package in the repository (an editable install), else in the
    install prefix's share/human_limits_ros/config (colcon installs it there)."""
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "config" / name]
    candidates += [prefix / "share" / PACKAGE / "config" / name for prefix in here.parents]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ValueError(f"the package's config/{name} is not installed (looked beside {here} and in share/{PACKAGE})")


@dataclass(frozen=True, eq=False)
class JointSpaceModel:
    """A limb's model in the URDF joints that move it (inert joints left out, as C does not depend on them): C
    of the pose they set and dC/dx = dC/dq dq/dx, over their part of the URDF's joint box (UrdfLimb.joint_box:
    the limits, a continuous joint over a turn); DOFs the URDF lacks stay at the limb's neutral values. What
    projection and IK search in, so that their answers lie within the URDF's limits and on its own joints,
    whatever branch of q they map to (docs/urdf.md). Evaluates as LimbModel does (spec, evaluate, value,
    end_point, default_margin).

    Where the joints map outside the training box in q (ISB's leg with its knee straight within a degree, where the
    shank's twist and so the ankle's angles are ill-defined), C means nothing and no margin is met: the value is
    the lowest margin accepted (model.MARGIN_RANGE) minus the largest excess beyond the box, its gradient
    the way back."""

    model: LimbModel
    limb_map: UrdfLimb
    free: np.ndarray  # indices of the moving joints among limb_map.joint_names
    spec: JointBox

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def default_margin(self) -> float:
        return self.model.default_margin

    def joint_values(self, x: np.ndarray) -> np.ndarray:
        """All the URDF limb's joint values (N, n_joints) of poses x (N, n_dof): the inert joints at 0."""
        values = np.zeros((len(x), self.limb_map.n_joints))
        values[:, self.free] = check_poses(self.spec, x)
        return values

    def evaluate(self, x: np.ndarray, gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        q, jac = self.limb_map.to_limb(self.joint_values(x), jacobian=gradient)
        value, grad = self.model.evaluate(q, gradient=gradient)
        box = self.model.spec
        beyond = np.where(box.periodic, 0.0, np.maximum(box.lower - q, q - box.upper))
        outside = np.flatnonzero(~box.in_box(q))
        worst = np.argmax(beyond[outside], axis=1)
        value = value.copy()
        value[outside] = MARGIN_RANGE[0] - beyond[outside, worst]
        if gradient:
            grad = grad.copy()
            grad[outside] = 0.0
            grad[outside, worst] = np.where(q[outside, worst] > box.upper[worst], -1.0, 1.0)
            grad = np.einsum("ni,nij->nj", grad, jac[..., self.free])
        return value, grad

    def value(self, x: np.ndarray) -> np.ndarray:
        return self.evaluate(x, gradient=False)[0]

    def end_point(self, x: np.ndarray, lengths: Sequence[float] | None = None,
                  jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:  # fmt: skip
        """The end effector (N, 3) of the pose the joints set and its Jacobian (N, 3, n_dof) = dp/dq dq/dx."""
        q, jac = self.limb_map.to_limb(self.joint_values(x), jacobian=jacobian)
        point, point_jac = self.model.end_point(q, lengths, jacobian)
        return point, (np.einsum("nki,nij->nkj", point_jac, jac[..., self.free]) if jacobian else None)


@functools.cache
def joint_space_model(model: LimbModel, limb_map: UrdfLimb) -> JointSpaceModel:
    """One JointSpaceModel per model and URDF limb, so that projection's anchor poses are drawn once for it."""
    free = np.array([i for i, name in enumerate(limb_map.joint_names) if name not in limb_map.inert], dtype=int)
    box = replace(limb_map.joint_box.restricted(free), neutral=frozen(limb_map.from_limb(model.spec.neutral)[free]))
    return JointSpaceModel(model, limb_map, free, box)


@dataclass(frozen=True)
class UrdfJointMap(JointMap):
    """Served limbs, each with the joints of a URDF that move it (``maps``); ``body_id``: the id that ends every
    joint name, "" if the names carry none."""

    maps: Mapping[str, UrdfLimb] = field(default_factory=dict)
    body_id: str = ""

    @classmethod
    def from_maps(cls, maps: Mapping[str, UrdfLimb], body_id: str = "") -> UrdfJointMap:
        if not maps:
            raise ValueError("no limbs to serve")
        repeated = repeated_names([name for limb_map in maps.values() for name in limb_map.joint_names])
        if repeated:
            users = {name: [limb for limb, m in maps.items() if name in m.joint_names] for name in repeated}
            raise ValueError("URDF joints read by two limbs: " + ", ".join(
                f"{name} ({', '.join(limbs)})" for name, limbs in users.items()))  # fmt: skip
        return cls(joints={limb: m.joint_names for limb, m in maps.items()}, maps=dict(maps), body_id=body_id)

    def subset(self, limbs: Sequence[str]) -> UrdfJointMap:
        return UrdfJointMap.from_maps({limb: self._map(limb) for limb in limbs}, self.body_id)

    def for_body(self, body_id: str) -> UrdfJointMap:
        """The same limbs for the body ``body_id``: every joint name's ending ``self.body_id`` replaced by it."""
        self.check_renamable()
        cut = len(self.body_id)
        joints = {limb: tuple(name[:-cut] + body_id for name in names) for limb, names in self.joints.items()}
        return UrdfJointMap(joints=joints, maps=self.maps, body_id=body_id)

    def check_renamable(self) -> None:
        """ValueError unless every joint name ends in the body id (what ``for_body`` replaces)."""
        if not self.body_id:
            raise ValueError("the body id the URDF was expanded with is not given: its joint names cannot be renamed "
                             "per body")  # fmt: skip
        other = [name for names in self.joints.values() for name in names if not name.endswith(self.body_id)]
        if other:
            raise ValueError(f"joint names that do not end in the body id {self.body_id!r}: {', '.join(other)}")

    def _map(self, limb: str) -> UrdfLimb:
        self.names(limb)  # an unserved limb gets its message
        return self.maps[limb]

    def to_limb(self, limb: str, values: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        return self._map(limb).to_limb(np.atleast_2d(np.asarray(values, dtype=float)), jacobian=jacobian)

    def from_limb(self, limb: str, q: np.ndarray) -> np.ndarray:
        return self._map(limb).from_limb(np.atleast_2d(np.asarray(q, dtype=float)))

    def held(self, limb: str) -> tuple[str, ...]:
        return self._map(limb).held

    def beyond_limits(self, limb: str, values: np.ndarray) -> list[str]:
        """The joints beyond the URDF's limits: projection and IK answer within them, while CheckPose's in_box is
        the training box in q (the simulator's URDF joints may lie beyond them: docs/urdf.md)."""
        beyond = self._map(limb).joint_box.outside(np.asarray(values, dtype=float))
        return [name for name, out in zip(self.names(limb), beyond, strict=True) if out]

    def distance(self, model: LimbModel, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N,) Euclidean distance of joint values, continuous joints on the circle."""
        circular = self._map(model.name).continuous
        return np.linalg.norm(wrapped_difference(np.atleast_2d(a), np.atleast_2d(b), circular), axis=-1)

    def search_model(self, model: LimbModel) -> JointSpaceModel:
        return joint_space_model(model, self._map(model.name))

    def project(self, model: LimbModel, values: np.ndarray, margin: float) -> np.ndarray:
        """Joint values (N, n_joints) projected to C >= margin in the URDF's moving joints, within their limits
        (JointSpaceModel); inert joints keep their values."""
        space = self.search_model(model)
        answer = np.array(values, dtype=float)
        answer[:, space.free] = project_to_valid(space, answer[:, space.free], margin).positions
        return answer

    def solve_ik(self, model: LimbModel, target: np.ndarray, initial: np.ndarray | None, enforce_limits: bool,
                 lengths: np.ndarray, margin: float, restarts: int) -> np.ndarray:  # fmt: skip
        """``ik.solve_ik`` in the URDF's moving joints, within their limits (JointSpaceModel), from joint values
        ``initial`` (n_joints,) or None (the limb's neutral pose in them): the answer (n_joints,); inert joints
        keep their initial values (without: the URDF's zero, clipped to their limits)."""
        space = self.search_model(model)
        answer = np.array(space.limb_map.joint_box.neutral if initial is None else initial, dtype=float)
        first = None if initial is None else answer[None, space.free]
        solution = solve_ik(space, np.atleast_2d(target), first, enforce_limits=enforce_limits, lengths=lengths,
                            margin=margin, restarts=restarts)  # fmt: skip
        answer[space.free] = solution.positions[0]
        return answer

    def joint_motion(self, limb: str, q: np.ndarray, velocity: np.ndarray, torque: np.ndarray,
                     seed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """URDF joint values of q (from_limb tracking from ``seed``, the previous answer, beyond the URDF's limits
        where q is: the learned limits hold a simulated limb, not the URDF's box), the least-squares joint
        velocities of q's velocity (J⁺ q̇: zero for inert joints) and the efforts that do the torque's work
        (Jᵀ τ)."""
        values = self._map(limb).from_limb(np.atleast_2d(q), seed, tracking=seed is not None, within_limits=False)[0]
        _, jac = self.to_limb(limb, values)
        return values, np.linalg.pinv(jac[0]) @ velocity, jac[0].T @ torque

    def bone_lengths(self, limb: str) -> np.ndarray:
        """The limb's bone lengths for IK (m, root to tip): the URDF's segments (UrdfLimb.segment_lengths), and
        the package's default for one it lacks (a leg's foot without a toe link; IK's heel does not use it)."""
        lengths = self._map(limb).segment_lengths
        return np.array([*lengths, *get_limb(limb).segment_lengths[len(lengths) :]])

    def limb_torque(self, limb: str, values: np.ndarray, efforts: np.ndarray) -> np.ndarray:
        """The torque in q whose work is closest to the joint efforts' at ``values``: τ = (Jᵀ)⁺ efforts."""
        _, jac = self.to_limb(limb, values)
        return np.linalg.pinv(jac[0].T) @ efforts


def urdf_joint_map(urdf: str | os.PathLike, links_file: str | os.PathLike | None, limbs: Sequence[str],
                   body_id: str = "") -> UrdfJointMap:  # fmt: skip
    """The limbs' map from a URDF (XML text or a path) and a links file (None: ROS4HRI's, config/ros4hri_links.yaml)
    with ``{id}`` = ``body_id``. ValueError of one line naming the problem."""
    urdf_text = urdf if isinstance(urdf, str) and urdf.lstrip().startswith("<") else _read(urdf)  # before the id
    path = Path(links_file) if links_file else shipped_config(ROS4HRI_LINKS)
    if not path.is_file():
        raise ValueError(f"links file {path} not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:  # load_links would say the same, but the id is asked first
        raise ValueError(f"{path}: not a readable links configuration ({one_line(error)})") from None
    if "{id}" in text and not body_id:
        raise ValueError(f"the links file {path} names links by body id ({{id}}): give the id the URDF was expanded "
                         f"with")  # fmt: skip
    config = load_links(path, **({"id": body_id} if body_id else {}))
    missing = [limb for limb in limbs if limb not in config.limbs]
    if missing:
        raise ValueError(f"the links file {path} has no {', '.join(missing)} (it has {', '.join(config.limbs)})")
    return UrdfJointMap.from_maps({get_limb(limb).name: config.limb_map(urdf_text, limb) for limb in limbs}, body_id)


def _read(path: str | os.PathLike) -> str:
    if not Path(path).is_file():
        raise ValueError(f"URDF file {path} not found (give an expanded URDF: xacro files need xacro first)")
    try:
        return Path(path).read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"URDF file {path}: not readable ({error})") from None
