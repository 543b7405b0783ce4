"""Forward kinematics of a serial chain of revolute joints, vectorised over poses (docs/urdf.md).

``RevoluteChain.from_model`` takes the placements and axes of a chain that pinocchio has read from a URDF;
``points`` gives the chain's frame origins for N poses at once, and their derivatives with respect to the
joint angles, with one array operation per joint rather than one pinocchio call per pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin


def _rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by ``angles`` (N,) about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])  # cross @ v = axis x v
    sin, cos = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3) + sin * cross + (1.0 - cos) * (cross @ cross)


@dataclass(frozen=True)
class RevoluteChain:
    """Joints 0..J-1, each the child of the one before (joint 0 of the root), and frames on them."""

    rotations: np.ndarray  # (J, 3, 3): each joint's placement in its parent's frame at angle 0
    offsets: np.ndarray  # (J, 3)
    axes: np.ndarray  # (J, 3): unit rotation axes in the joints' own frames
    frame_joints: np.ndarray  # (F,): the joint each frame is fixed to, -1 for the root
    frame_offsets: np.ndarray  # (F, 3): the frames' origins in their joints' frames

    @classmethod
    def from_model(cls, model: pin.Model, frames: Sequence[int]) -> RevoluteChain:
        """The chain of a pinocchio ``model`` whose joints are revolute, each the child of the one before, with
        the ``frames`` (frame ids) fixed to them or to the model's root."""
        if any(model.parents[joint] != joint - 1 for joint in range(1, model.njoints)):
            raise ValueError(f"not a serial chain: joint parents {list(model.parents)}")
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        joints = range(1, model.njoints)
        axes = np.array([np.asarray(data.joints[joint].S).reshape(6, -1)[3:, 0] for joint in joints])  # angular S
        placements = [model.jointPlacements[joint] for joint in joints]
        return cls(
            rotations=np.array([placement.rotation for placement in placements]),
            offsets=np.array([placement.translation for placement in placements]),
            axes=axes / np.linalg.norm(axes, axis=1, keepdims=True),
            frame_joints=np.array([model.frames[frame].parentJoint - 1 for frame in frames], dtype=np.intp),
            frame_offsets=np.array([model.frames[frame].placement.translation for frame in frames]),
        )

    def points(self, angles: np.ndarray, jacobian: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Frame origins (N, F, 3) in the root's frame for joint ``angles`` (N, J), and with ``jacobian`` their
        derivatives (N, F, 3, J): axis_j x (point - origin_j) for the joints the frame hangs from, else 0."""
        count, n_joints = angles.shape
        rotation, origin = np.broadcast_to(np.eye(3), (count, 3, 3)), np.zeros((count, 3))
        frame_rotations = np.empty((count, len(self.frame_joints), 3, 3))  # of the joints the frames are fixed to
        frame_rotations[:, self.frame_joints < 0] = np.eye(3)
        origins = np.empty((count, n_joints, 3))  # each joint's origin: the levers of the Jacobian
        world_axes = np.empty((count, n_joints, 3))
        for joint in range(n_joints):
            origin = origin + rotation @ self.offsets[joint]
            rotation = rotation @ self.rotations[joint]
            world_axes[:, joint] = rotation @ self.axes[joint]
            rotation = rotation @ _rotations(self.axes[joint], angles[:, joint])
            origins[:, joint] = origin
            frame_rotations[:, self.frame_joints == joint] = rotation[:, None]
        base = np.where(self.frame_joints[None, :, None] < 0, 0.0, origins[:, np.maximum(self.frame_joints, 0)])
        points = base + np.einsum("nfij,fj->nfi", frame_rotations, self.frame_offsets)
        if not jacobian:
            return points, None
        lever = points[:, :, None, :] - origins[:, None, :, :]  # (N, F, J, 3)
        derivative = np.cross(world_axes[:, None], lever)  # (N, F, J, 3)
        derivative *= (np.arange(n_joints)[None, :] <= self.frame_joints[:, None])[None, :, :, None]
        return points, np.swapaxes(derivative, 2, 3)
