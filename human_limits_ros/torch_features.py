"""The network's features in torch, differentiable in q: what training fits through (features.py in torch).

Training needs dC/dq inside the loss (the eikonal term keeps |dC/dq| near 1), so the features are computed
from q in torch rather than once in numpy; the learned bin tables are parameters here. The arithmetic is
that of the compiled kernels in features.py (a test holds them to each other) and the same layout: the
fixed features in FEATURE_SETS order, then the tables. What each feature is: docs/features.md.
"""

from __future__ import annotations

import numpy as np
import torch

from .features import BIN_CHANNELS, PLANES, angle_layout, canonical_limb, oracle_fixed_vector
from .limbs import LimbSpec


def _rotation(axis: int, angle: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) right-handed rotations about x (0), y (1) or z (2)."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    rows = {
        0: ((one, zero, zero), (zero, c, -s), (zero, s, c)),
        1: ((c, zero, s), (zero, one, zero), (-s, zero, c)),
        2: ((c, -s, zero), (s, c, zero), (zero, zero, one)),
    }[axis]
    return torch.stack([torch.stack(row, -1) for row in rows], -2)


def segment_directions(spec: LimbSpec, q: torch.Tensor) -> torch.Tensor:
    """(N, 3 n_segments) unit segment directions of poses (N, n_dof), as kinematics with unit lengths."""
    frame = torch.eye(3, dtype=q.dtype).expand(len(q), 3, 3)
    directions = []
    for point, direction in enumerate(spec.segment_directions):
        for dof, joint in enumerate(spec.joint_axes):
            if joint.point == point:
                frame = frame @ _rotation(joint.axis, joint.sign * q[:, dof])
        directions.append(frame @ torch.tensor(direction, dtype=q.dtype))
    return torch.cat(directions, 1)


def _spline(position: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    middle = torch.floor(position + 0.5)
    t = position - middle
    return torch.stack([0.5 * (0.5 - t) ** 2, 0.75 - t * t, 0.5 * (0.5 + t) ** 2], 1), middle.long()


def bin_lookup(table: torch.Tensor, bone: torch.Tensor) -> torch.Tensor:
    """(N, channels): the table's quadratic B-spline at unit vectors (N, 3), times cos^2(elevation)."""
    rows = table.shape[0]
    width = np.pi / rows
    r2 = bone[:, 0] ** 2 + bone[:, 1] ** 2
    azimuth, elevation = torch.atan2(bone[:, 1], bone[:, 0]), torch.atan2(bone[:, 2], torch.sqrt(r2 + 1e-30))
    wa, ia = _spline((azimuth + np.pi) / width - 0.5)
    we, ie = _spline((elevation + 0.5 * np.pi) / width - 0.5)
    out = 0.0
    for e in range(3):
        row = torch.clamp(ie + e - 1, 0, rows - 1)
        for a in range(3):
            out = out + (wa[:, a] * we[:, e])[:, None] * table[row, (ia + a - 1) % (2 * rows)]
    return out * r2[:, None]


def _planes(coefficients: torch.Tensor, bone: torch.Tensor) -> torch.Tensor:
    """(N, planes): a . d + b per plane, (a, b) the coefficients' consecutive fours, d the bone (N, 3)."""
    coefficients = coefficients.reshape(len(bone), -1, 4)
    return (coefficients[:, :, :3] * bone[:, None, :]).sum(2) + coefficients[:, :, 3]


class TorchFeatures(torch.nn.Module):
    """The features of one limb and feature set from q; ``table``/``table2`` are the learned bin tables."""

    def __init__(self, spec: LimbSpec, feature_set: str, projection=None, reference=None, softening: float = 0.5,
                 bin_frame=None, bin_rows: int = 60, channels: int = BIN_CHANNELS, seed: int = 0) -> None:  # fmt: skip
        super().__init__()
        self.spec, self.parts = spec, tuple(feature_set.split("+"))
        self.canonical = canonical_limb(spec)
        dofs, phases = angle_layout(self.canonical)
        n_directions = 3 * len(spec.segment_directions)
        self.register_buffer("dofs", torch.tensor(dofs))
        self.register_buffer("phases", torch.tensor(phases, dtype=torch.float64))
        self.register_buffer("mirror", torch.tensor(np.asarray(spec.mirror_signs), dtype=torch.float64))
        for name, array, absent in (("projection", projection, np.zeros((n_directions, 0))),
                                    ("reference", reference, np.zeros(3)), ("bin_frame", bin_frame, np.eye(3))):
            self.register_buffer(name, torch.tensor(absent if array is None else array, dtype=torch.float64))
        self.softening = float(softening)
        generator = torch.Generator().manual_seed(seed)

        self.planes, self.planes2 = (PLANES if part in self.parts else 0 for part in ("planes", "planes2"))
        fixed = oracle_fixed_vector(spec, self.bin_frame.numpy(), self.reference.numpy()) if self.planes2 else None
        self.register_buffer("fixed", torch.tensor(np.zeros(3) if fixed is None else fixed, dtype=torch.float64))

        def table(part: str, channels: int) -> torch.nn.Parameter | None:
            if part not in self.parts:
                return None
            return torch.nn.Parameter(0.01 * torch.randn(bin_rows, 2 * bin_rows, channels, generator=generator))

        self.table = table("bins", channels + 4 * self.planes)
        self.table2 = table("bins2", channels + 4 * self.planes2)

    def _second_bone(self, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The second bone in the oracle's exact frame (feature_kernels._second_bone) and s^2 = |reference x u|^2."""
        u, b = -directions[:, 0:3], -directions[:, 3:6]
        c = torch.cross(self.reference.expand_as(u), u, dim=1)
        s2 = (c * c).sum(1)
        v = c / torch.sqrt(s2 + 1e-24)[:, None]
        w = torch.cross(u, v, dim=1)
        return torch.stack([(u * b).sum(1), (v * b).sum(1), (w * b).sum(1)], 1), s2

    def _third_bone(self, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The third bone in the oracle's frame built from the second, and its weight (feature_kernels._third_bone)."""
        u1, u, b = -directions[:, 0:3], -directions[:, 3:6], -directions[:, 6:9]
        c1 = torch.cross(self.reference.expand_as(u1), u1, dim=1)
        s1 = (c1 * c1).sum(1)
        v1 = c1 / torch.sqrt(s1 + 1e-24)[:, None]
        a = self.fixed[0] * u1 + self.fixed[1] * v1 + self.fixed[2] * torch.cross(u1, v1, dim=1)
        c = torch.cross(a, u, dim=1)
        s = (c * c).sum(1)
        v = c / torch.sqrt(s + 1e-24)[:, None]
        w = torch.cross(u, v, dim=1)
        return torch.stack([(u * b).sum(1), (v * b).sum(1), (w * b).sum(1)], 1), s1 * s

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        qc = q * self.mirror
        directions = segment_directions(self.canonical, qc)
        parts = []
        if "angles" in self.parts:
            parts.append(torch.cos(qc[:, self.dofs] - self.phases))
        if "directions" in self.parts:
            parts.append(directions)
        if "frames" in self.parts:
            u, b = -directions[:, 0:3], -directions[:, 3:6]
            c = torch.cross(self.reference.expand_as(u), u, dim=1)
            v = c / torch.sqrt((c * c).sum(1) + self.softening**2)[:, None]
            w = torch.cross(u, v, dim=1)
            parts.append(torch.stack([(u * b).sum(1), (v * b).sum(1), (w * b).sum(1)], 1))
        if "fourier" in self.parts:
            phase = directions @ self.projection
            parts += [torch.cos(phase), torch.sin(phase)]
        if self.table is not None:
            bins = bin_lookup(self.table, directions[:, :3] @ self.bin_frame.T)
            parts.append(bins[:, : bins.shape[1] - 4 * self.planes])
        if self.table2 is not None or self.planes:
            local, s2 = self._second_bone(directions)
        if self.table2 is not None:
            bins2 = bin_lookup(self.table2, local)
            parts.append(bins2[:, : bins2.shape[1] - 4 * self.planes2] * s2[:, None])
        if self.planes:
            parts.append(_planes(bins[:, bins.shape[1] - 4 * self.planes :], local) * s2[:, None])
        if self.planes2:
            third, weight = self._third_bone(directions)
            parts.append(_planes(bins2[:, bins2.shape[1] - 4 * self.planes2 :], third) * weight[:, None])
        return torch.cat(parts, 1)
