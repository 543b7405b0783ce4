"""Network inputs computed from joint angles, with their exact Jacobians, as compiled loops over poses.

Features are taken in canonical (left-limb) coordinates, so a right pose and its mirror image on the
left give the same features. Feature sets, joined by "+" (e.g. ``angles+directions+fourier+bins``):
``angles`` (the paper's encoding), ``directions`` (the unit segment directions, which the oracle's
labels are a function of), ``frames`` (the second bone in the oracle's local frame), ``fourier``
(random Fourier features of the directions), ``bins`` (a learned B-spline table over the first
bone's oracle bin), ``bins2`` (one over the second bone's) and ``planes`` (linear functions of the
second bone's local direction whose coefficients the ``bins`` table holds, as the oracle's plane and box
tests are; ``planes2`` likewise of the third bone's, from the ``bins2`` table), last. What each is, and
why: docs/features.md.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .feature_kernels import FeatureLayout, feature_kernel, pullback_kernel
from .kinematics import chain_arrays
from .limbs import LIMBS, LimbSpec

FEATURE_SETS = (
    "angles",
    "directions",
    "angles+directions",
    "angles+directions+fourier",
    "angles+directions+frames",
    "angles+directions+frames+fourier",
    "angles+directions+fourier+bins",
    "angles+directions+frames+fourier+bins+bins2",
    "angles+directions+fourier+bins+planes",
    "angles+directions+frames+fourier+bins+bins2+planes",
    "angles+directions+frames+fourier+bins+bins2+planes+planes2",
)
# The oracle's frame axis cross(reference, u) / |...| becomes cross(...) / sqrt(|...|^2 + softening^2).
FRAME_SOFTENING = 0.5
BIN_CHANNELS = 8  # values per bin of a ``bins`` table (measured at 300k per category: 16 gave no more)
# ``planes``: linear functions a . d + b of the second bone's local direction d, (a, b) read from the last
# 4 * PLANES channels of the ``bins`` table (the oracle tests a conditioned bone by one plane and four box edges)
PLANES = 6


def oracle_fixed_vector(spec: LimbSpec, bin_frame: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(3,) the oracle's vector a that frames the third bone (planes2), from the bins' frame and the reference
    (reference = torso frame times a); for a right limb its second component turned, as the mirror turns the
    second bone's frame's second axis (features in canonical coordinates)."""
    fixed = -np.asarray(bin_frame) @ np.asarray(reference)
    return fixed * np.array([1.0, -1.0, 1.0]) if spec.side == "right" else fixed


def uses_frame_reference(feature_set: str) -> bool:
    """Whether a feature set frames the second bone by the oracle's reference vector (``PosePrior.frame_reference``)."""
    return bool({"frames", "bins2", "planes"} & set(feature_set.split("+")))


def empty_bin_table() -> np.ndarray:
    """The (rows, columns, channels) table of a feature set without ``bins``: no channels."""
    return np.zeros((1, 2, 0))


def canonical_limb(spec: LimbSpec) -> LimbSpec:
    """The left limb of the same kind, whose coordinates the features read."""
    return LIMBS[f"left_{spec.kind}"]


def angle_layout(spec: LimbSpec) -> tuple[np.ndarray, np.ndarray]:
    """Per angle feature: the DOF it reads and the phase, as cos(q[dof] - phase)."""
    dofs, phases = [], []
    for dof in range(spec.n_dof):
        if spec.periodic[dof]:
            dofs += [dof, dof]
            phases += [0.0, np.pi / 2.0]  # cos q, sin q
        else:
            dofs.append(dof)
            phases.append(spec.lower[dof])
    return np.array(dofs), np.array(phases)


def fourier_projection(spec: LimbSpec, count: int, scale: float, rng: np.random.Generator) -> np.ndarray:
    """A random Gaussian projection (3 * n_segments, count) of the directions for ``fourier`` features."""
    return rng.normal(scale=scale, size=(3 * len(spec.segment_directions), count))


Pullback = Callable[[np.ndarray], np.ndarray]


class FeatureMap:
    """Features of one limb and feature set, built once; evaluates values and their pullback.

    The pullback maps dC/dF (N, k) to dC/dq (N, n_dof) without forming the
    (N, k, n_dof) Jacobian: back-propagation continued through the features.
    Both are compiled loops over poses, so a single pose costs microseconds.
    """

    def __init__(
        self,
        spec: LimbSpec,
        name: str,
        projection: np.ndarray | None = None,
        reference: np.ndarray | None = None,
        softening: float = FRAME_SOFTENING,
        bin_frame: np.ndarray | None = None,
        bin_table: np.ndarray | None = None,
        bin_table2: np.ndarray | None = None,
    ) -> None:
        if name not in FEATURE_SETS:
            raise ValueError(f"unknown feature set {name!r}; choose one of {', '.join(FEATURE_SETS)}")
        parts = name.split("+")
        for needed, given, what in (
            ("fourier" in parts, projection, "a fourier projection"),
            (uses_frame_reference(name), reference, "a frame reference"),
            ("bins" in parts, bin_frame, "a bin frame"),
            ("bins" in parts, bin_table, "a bin table"),
            ("bins2" in parts, bin_table2, "a second bin table"),
        ):
            if needed != (given is not None):
                need = "needs" if given is None else "takes no"
                raise ValueError(f"feature set {name!r} {need} {what}")
        self.spec, self.name = spec, name
        self.canonical = canonical_limb(spec)
        self.dofs, self.phases = angle_layout(self.canonical)
        self.use_angles, self.use_directions, self.use_frames = (
            part in parts for part in ("angles", "directions", "frames")
        )
        self.chain = chain_arrays(self.canonical)
        n_directions = 3 * len(spec.segment_directions)
        self.projection = np.zeros((n_directions, 0)) if projection is None else np.asarray(projection, dtype=float)
        if self.projection.shape[0] != n_directions:
            raise ValueError(f"fourier projection must have {n_directions} rows, got {self.projection.shape}")
        self.reference = np.zeros(3) if reference is None else np.asarray(reference, dtype=float)
        if self.reference.shape != (3,):
            raise ValueError(f"the frame reference must have shape (3,), got {self.reference.shape}")
        if not softening > 0.0:
            raise ValueError(f"frame softening must be positive, got {softening}")
        self.softening = float(softening)
        self.bin_frame = np.eye(3) if bin_frame is None else np.asarray(bin_frame, dtype=float)
        self.bin_table = empty_bin_table() if bin_table is None else np.ascontiguousarray(bin_table, dtype=float)
        if self.bin_frame.shape != (3, 3) or not np.allclose(self.bin_frame @ self.bin_frame.T, np.eye(3)):
            raise ValueError(f"the bin frame must be a (3, 3) orthogonal matrix, got shape {self.bin_frame.shape}")
        self.bin_table2 = empty_bin_table() if bin_table2 is None else np.ascontiguousarray(bin_table2, dtype=float)
        for table in (self.bin_table, self.bin_table2):
            rows, columns = table.shape[:2] if table.ndim == 3 else (0, 0)
            if not (rows >= 1 and columns == 2 * rows):
                raise ValueError(f"a bin table must have shape (rows, 2 * rows, channels), got {table.shape}")
        plane_count, plane_count2 = (PLANES if part in parts else 0 for part in ("planes", "planes2"))
        for table, count in ((self.bin_table, plane_count), (self.bin_table2, plane_count2)):
            if table.shape[2] < 4 * count:
                raise ValueError(f"planes need {4 * count} channels of their bin table, got {table.shape}")
        if plane_count2 and len(spec.segment_directions) < 3:
            raise ValueError(f"feature set {name!r} reads a third bone, which {spec.name} has not")
        fixed = oracle_fixed_vector(spec, self.bin_frame, self.reference) if plane_count2 else np.zeros(3)
        n_frames = 3 * self.use_frames
        chain = self.chain
        self.layout = FeatureLayout(self.dofs, self.phases, self.use_angles, self.use_directions, self.use_frames,
                                    self.reference, self.softening, self.projection, chain.axes, chain.signs,
                                    chain.points, chain.directions, self.bin_frame, self.bin_table,
                                    self.bin_table2, plane_count, plane_count2, fixed)  # fmt: skip
        self.size = (
            len(self.dofs) * self.use_angles
            + n_directions * self.use_directions
            + n_frames
            + 2 * self.projection.shape[1]
            + self.bin_table.shape[2]
            + self.bin_table2.shape[2]
            - 3 * (plane_count + plane_count2)
        )

    def __call__(self, q: np.ndarray, pullback: bool = False) -> tuple[np.ndarray, Pullback | None]:
        """Features (N, k) of poses q (N, n_dof) in the limb's own coordinates, and optionally the pullback."""
        values, stored = feature_kernel(np.ascontiguousarray(q * self.spec.mirror_signs), self.layout, pullback)
        if not pullback:
            return values, None

        def pull(grad: np.ndarray) -> np.ndarray:
            grad = np.ascontiguousarray(grad, dtype=float)
            grad_q = pullback_kernel(grad, self.layout, stored)
            return grad_q * self.spec.mirror_signs  # the mirror is diagonal

        return values, pull
