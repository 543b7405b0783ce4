"""Vectorised port of Akhter & Black's pose-conditioned validity test (CVPR 2015).

It labels the training data. The tables are the authors' research data and are
read at run time from a folder (argument, or the environment variable
``HUMAN_LIMITS_POSEPRIOR``); the project never ships them. The procedure
(docs/oracle.md) is followed step by step, batched over poses: every bone of a
chain is judged in a local frame built from its parent bone, by a table
look-up on a 3-degree spherical bin (torso children) or by a plane and a box
chosen by the parent's bin (the others).
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit

from .kinematics import forward_kinematics
from .limbs import LimbSpec

POSEPRIOR_ENV = "HUMAN_LIMITS_POSEPRIOR"
POSEPRIOR_FILES = ("jointAngleModel_v2.mat", "staticPose.mat", "testPose.mat")
N_BONES, N_JOINTS = 16, 17
TORSO_CHILDREN = (3, 6, 8, 10, 14)
SHOULDER_LINE_CHILDREN = (3, 6, 8)  # the others hang from the hip line
N_AZIMUTH, N_ELEVATION = 121, 61
MIRROR = np.array([-1.0, 1.0, 1.0])  # a right limb's points are the left's seen through x -> -x

# The fixed neutral body a limb pose is placed into (docs/oracle.md): joints 1..17.
NEUTRAL_BODY = np.array(
    [
        (0, -0.4, 0),
        (0, 0, 0),
        (-0.2, 0, 0),
        (-0.2, -0.4, 0),
        (-0.2, -0.8, -0.1),
        (0.2, 0, 0),
        (0.2, -0.4, 0),
        (0.2, -0.8, -0.1),
        (0, 0.2, 0),
        (-0.15, -0.6, 0),
        (-0.15, -1.2, 0),
        (-0.15, -1.6, 0),
        (-0.15, -1.6, -0.2),
        (0.15, -0.6, 0),
        (0.15, -1.2, 0),
        (0.15, -1.6, 0),
        (0.15, -1.6, -0.2),
    ],
    dtype=float,
)


class PosePriorError(RuntimeError):
    """The oracle's tables are missing or not what they should be."""


def default_poseprior_dir() -> Path:
    """The environment variable, else ``../shared/poseprior`` beside the repository."""
    if os.environ.get(POSEPRIOR_ENV):
        return Path(os.environ[POSEPRIOR_ENV])
    return Path(__file__).resolve().parents[2] / "shared" / "poseprior"


def poseprior_available(path: str | os.PathLike | None = None) -> bool:
    folder = Path(path) if path is not None else default_poseprior_dir()
    return all((folder / name).is_file() for name in POSEPRIOR_FILES)


def poseprior_hashes(path: str | os.PathLike | None = None) -> dict[str, str]:
    """sha256 of each table file, for model cards."""
    folder = Path(path) if path is not None else default_poseprior_dir()
    return {name: hashlib.sha256((folder / name).read_bytes()).hexdigest() for name in POSEPRIOR_FILES}


def _normalise(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def gram_schmidt(c1: np.ndarray, c2: np.ndarray, c3: np.ndarray) -> np.ndarray:
    """(..., 3, 3) orthonormal frame whose columns follow c1, c2, c3 in order."""
    e1 = _normalise(c1)
    e2 = _normalise(c2 - np.sum(c2 * e1, -1, keepdims=True) * e1)
    e3 = c3 - np.sum(c3 * e1, -1, keepdims=True) * e1 - np.sum(c3 * e2, -1, keepdims=True) * e2
    return np.stack([e1, e2, _normalise(e3)], axis=-1)


def _spherical_bins(b: np.ndarray, bin_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """0-based (azimuth, elevation) bins of local bone vectors (N, 3)."""
    theta = np.degrees(np.arctan2(b[:, 1], b[:, 0]))
    phi = np.degrees(np.arctan2(b[:, 2], np.hypot(b[:, 0], b[:, 1])))
    t = np.floor((theta + 180.0) / bin_deg).astype(np.intp)
    p = np.floor((phi + 90.0) / bin_deg).astype(np.intp)
    return np.clip(t, 0, N_AZIMUTH - 1), np.clip(p, 0, N_ELEVATION - 1)


class LimbTables(NamedTuple):
    """One limb's share of the oracle, as the compiled judge reads it (``PosePrior.limb_tables``)."""

    parent_points: np.ndarray  # (n_bones,) per judged bone, the limb point its vector runs to (parent joint)
    child_points: np.ndarray  # (n_bones,) ... and from (child joint); bone vectors run child to parent
    torso_frame: np.ndarray  # (3, 3) the first bone's frame: the torso's, the same for every limb pose
    fixed_vector: np.ndarray  # (3,) the tables' vector a
    references: np.ndarray  # (n_bones - 1, 3) the reference direction di of each later bone's parent
    spread: np.ndarray  # (121, 61) bool: the first bone's valid bins
    planes: np.ndarray  # (n_bones - 1, 121, 61, 4) the later bones' planes, by the parent's bin (NaN: unseen)
    frames: np.ndarray  # (n_bones - 1, 121, 61, 3, 3)
    bounds: np.ndarray  # (n_bones - 1, 121, 61, 4)
    bin_deg: float


@njit(cache=True, nogil=True)
def _unit(x, y, z):  # pragma: no cover - compiled
    norm = np.sqrt(x * x + y * y + z * z)
    return x / norm, y / norm, z / norm


@njit(cache=True, nogil=True)
def _cross(a0, a1, a2, b0, b1, b2):  # pragma: no cover - compiled
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, nogil=True)
def _bin(b0, b1, b2, bin_deg):  # pragma: no cover - compiled
    """0-based spherical bin of a local bone vector, as ``_spherical_bins``."""
    theta = np.arctan2(b1, b0) * (180.0 / np.pi)
    phi = np.arctan2(b2, np.hypot(b0, b1)) * (180.0 / np.pi)
    t = min(max(int(np.floor((theta + 180.0) / bin_deg)), 0), N_AZIMUTH - 1)
    p = min(max(int(np.floor((phi + 90.0) / bin_deg)), 0), N_ELEVATION - 1)
    return t, p


@njit(cache=True, nogil=True)
def _limb_categories(points, tables, out):  # pragma: no cover - compiled
    """Algorithm 1's category of each limb pose (points (N, n_points, 3)): the procedure of
    ``local_bones`` and ``bone_validity`` per pose, in scalars, stopping at the first invalid bone."""
    n_bones = tables.parent_points.shape[0]
    frame = np.empty((3, 3))
    fixed, bin_deg = tables.fixed_vector, tables.bin_deg
    for i in range(points.shape[0]):
        frame[:] = tables.torso_frame
        out[i] = 0
        p0 = p1 = p2 = 0.0
        parent_t, parent_p = 0, 0
        for k in range(n_bones):
            parent, child = tables.parent_points[k], tables.child_points[k]
            b0 = points[i, parent, 0] - points[i, child, 0]
            b1 = points[i, parent, 1] - points[i, child, 1]
            b2 = points[i, parent, 2] - points[i, child, 2]
            if k:
                u0, u1, u2 = _unit(p0, p1, p2)
                d = tables.references[k - 1]
                r0 = frame[0, 0] * d[0] + frame[0, 1] * d[1] + frame[0, 2] * d[2]
                r1 = frame[1, 0] * d[0] + frame[1, 1] * d[1] + frame[1, 2] * d[2]
                r2 = frame[2, 0] * d[0] + frame[2, 1] * d[1] + frame[2, 2] * d[2]
                a0 = frame[0, 0] * fixed[0] + frame[0, 1] * fixed[1] + frame[0, 2] * fixed[2]
                a1 = frame[1, 0] * fixed[0] + frame[1, 1] * fixed[1] + frame[1, 2] * fixed[2]
                a2 = frame[2, 0] * fixed[0] + frame[2, 1] * fixed[1] + frame[2, 2] * fixed[2]
                near = np.sqrt((u0 - a0) ** 2 + (u1 - a1) ** 2 + (u2 - a2) ** 2)
                opposite = np.sqrt((u0 + a0) ** 2 + (u1 + a1) ** 2 + (u2 + a2) ** 2)
                if near < 1e-4 or opposite < 1e-4:
                    v0, v1, v2 = _unit(*_cross(u0, u1, u2, r0, r1, r2))
                else:
                    v0, v1, v2 = _unit(*_cross(a0, a1, a2, u0, u1, u2))
                w0, w1, w2 = _unit(*_cross(u0, u1, u2, v0, v1, v2))
                e0, e1, e2 = _unit(u0, u1, u2)  # Gram-Schmidt of [u, v, w], as gram_schmidt
                s = v0 * e0 + v1 * e1 + v2 * e2
                f0, f1, f2 = _unit(v0 - s * e0, v1 - s * e1, v2 - s * e2)
                s, t = w0 * e0 + w1 * e1 + w2 * e2, w0 * f0 + w1 * f1 + w2 * f2
                g0, g1, g2 = _unit(w0 - s * e0 - t * f0, w1 - s * e1 - t * f1, w2 - s * e2 - t * f2)
                frame[0, 0], frame[1, 0], frame[2, 0] = e0, e1, e2
                frame[0, 1], frame[1, 1], frame[2, 1] = f0, f1, f2
                frame[0, 2], frame[1, 2], frame[2, 2] = g0, g1, g2
            l0 = frame[0, 0] * b0 + frame[1, 0] * b1 + frame[2, 0] * b2
            l1 = frame[0, 1] * b0 + frame[1, 1] * b1 + frame[2, 1] * b2
            l2 = frame[0, 2] * b0 + frame[1, 2] * b1 + frame[2, 2] * b2
            t, p = _bin(l0, l1, l2, bin_deg)
            if k == 0:
                valid = tables.spread[t, p]
            else:
                plane = tables.planes[k - 1, parent_t, parent_p]
                box = tables.bounds[k - 1, parent_t, parent_p]
                axes = tables.frames[k - 1, parent_t, parent_p]
                d0, d1, d2 = _unit(l0, l1, l2)
                seen = not (np.isnan(plane[0]) or np.isnan(plane[1]) or np.isnan(plane[2]) or np.isnan(plane[3]))
                in_front = plane[0] * d0 + plane[1] * d1 + plane[2] * d2 + plane[3] > 0
                c1 = axes[0, 1] * d0 + axes[1, 1] * d1 + axes[2, 1] * d2
                c2 = axes[0, 2] * d0 + axes[1, 2] * d1 + axes[2, 2] * d2
                valid = seen and not in_front and box[0] <= c1 <= box[1] and box[2] <= c2 <= box[3]
            if not valid:
                out[i] = n_bones - k
                break
            p0, p1, p2, parent_t, parent_p = b0, b1, b2, t, p


@dataclass(frozen=True)
class _ChildTable:
    """What the oracle needs to judge one bone, with per-bin frames precomputed."""

    bone: int
    parent: int
    spread: np.ndarray | None  # torso children: (121, 61) bool, non-zero = valid
    plane: np.ndarray | None  # others: (121, 61, 4) unit-normal plane, NaN = bin never seen
    frame: np.ndarray | None  # (121, 61, 3, 3) Gram-Schmidt of [e1, e2, e1 x e2]
    bounds: np.ndarray | None  # (121, 61, 4) lo1, hi1, lo2, hi2


class PosePrior:
    """The oracle: load the tables once, then judge batches of poses."""

    def __init__(self, path: str | os.PathLike | None = None) -> None:
        self.path = Path(path) if path is not None else default_poseprior_dir()
        tables = ("jmp", "chlds", "prnts", "edges", "angleSprd", "sepPlane", "E2", "bounds")
        model = self._load("jointAngleModel_v2.mat", tables)
        static = self._load("staticPose.mat", ("di", "a"))
        name = "jointAngleModel_v2.mat"
        try:
            self.bin_deg = float(np.asarray(model["jmp"]).item())
            children = [int(c) for c in np.asarray(model["chlds"]).ravel()]
            parents = [int(p) for p in np.asarray(model["prnts"]).ravel()]
            # Bone k runs from joint edges[k, 0] (parent) to edges[k, 1] (child), 1-based in the table.
            self._edges = np.asarray(model["edges"], dtype=np.intp).reshape(N_BONES, 2) - 1
            self.reference_dirs = np.asarray(static["di"], dtype=float).reshape(3, N_BONES).T
            self.fixed_vector = np.asarray(static["a"], dtype=float).reshape(3)
            self._tables = {
                child: self._child_table(model, i, child, parent)
                for i, (child, parent) in enumerate(zip(children, parents, strict=True))
            }
        except (ValueError, IndexError, TypeError, AttributeError) as error:
            raise PosePriorError(f"{self.path / name}: malformed oracle table ({error})") from None
        if len(children) != 11:
            raise PosePriorError(f"{self.path / name}: expected 11 judged bones, found {len(children)}")
        self._limb_tables: dict[str, LimbTables] = {}

    @functools.cached_property
    def test_pose(self) -> np.ndarray:
        """(17, 3) joint positions valid on every bone, testPose.mat's S1: the tables' own check of a port
        (docs/oracle.md), read on first use; judging needs only the other two tables."""
        test = self._load("testPose.mat", ("S1",))
        try:
            return np.asarray(test["S1"], dtype=float).reshape(3, N_JOINTS).T
        except ValueError as error:
            raise PosePriorError(f"{self.path / 'testPose.mat'}: malformed oracle table ({error})") from None

    def _load(self, name: str, keys: tuple[str, ...]) -> dict:
        from scipy.io import loadmat

        file = self.path / name
        if not file.is_file():
            raise PosePriorError(
                f"oracle table {file} not found: point {POSEPRIOR_ENV} (or --poseprior) at the folder "
                f"holding {', '.join(POSEPRIOR_FILES)} (Akhter & Black's pose prior)"
            )
        try:
            data = loadmat(file)
        except Exception as error:  # scipy raises many kinds on a damaged file
            raise PosePriorError(f"{file}: not a readable MATLAB table ({error})") from None
        missing = [key for key in keys if key not in data]
        if missing:
            raise PosePriorError(f"{file}: malformed oracle table, missing {', '.join(missing)}")
        return data

    def _child_table(self, model: dict, i: int, child: int, parent: int) -> _ChildTable:
        shape = (N_AZIMUTH, N_ELEVATION)
        if child in TORSO_CHILDREN:
            spread = np.asarray(model["angleSprd"].flat[i])
            if spread.shape != shape:
                raise ValueError(f"angleSprd{{{i + 1}}} has shape {spread.shape}, expected {shape}")
            return _ChildTable(child, parent, spread != 0, None, None, None)
        plane = np.asarray(model["sepPlane"].flat[i], dtype=float)
        e2 = np.asarray(model["E2"].flat[i], dtype=float)
        bounds = np.asarray(model["bounds"].flat[i], dtype=float)
        for key, table, depth in (("sepPlane", plane, 4), ("E2", e2, 3), ("bounds", bounds, 4)):
            if table.shape != (*shape, depth):
                raise ValueError(f"{key}{{{i + 1}}} has shape {table.shape}, expected {(*shape, depth)}")
        with np.errstate(invalid="ignore", divide="ignore"):
            plane = plane / np.linalg.norm(plane[..., :3], axis=-1, keepdims=True)
            e1 = plane[..., :3]
            frame = gram_schmidt(e1, e2, np.cross(e1, e2))
        return _ChildTable(child, parent, None, plane, frame, bounds)

    def local_bones(
        self, poses: np.ndarray, bones: tuple[int, ...] | None = None
    ) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
        """Each bone in the local frame the oracle judges it in: frames (N, 3, 3) and vectors (N, 3) by bone.

        ``bones`` (1-based, default: every judged bone) must list whole chains from a torso child outwards.
        """
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 3 or poses.shape[1:] != (N_JOINTS, 3):
            raise ValueError(f"poses must have shape (N, {N_JOINTS}, 3), got {poses.shape}")
        bones = tuple(self._tables) if bones is None else tuple(bones)
        vectors = poses[:, self._edges[:, 0]] - poses[:, self._edges[:, 1]]  # child -> parent

        def bone(k: int) -> np.ndarray:
            return vectors[:, k - 1]

        frames: dict[int, np.ndarray] = {}
        local: dict[int, np.ndarray] = {}
        for child in bones:
            table = self._tables[child]
            if table.spread is not None:
                line = bone(5) - bone(2) if child in SHOULDER_LINE_CHILDREN else bone(13) - bone(9)
                u, v = _normalise(line), _normalise(bone(1))
            else:
                if table.parent not in frames:
                    raise ValueError(f"bone {child} needs its parent bone {table.parent} judged before it")
                parent_frame = frames[table.parent]
                u = _normalise(bone(table.parent))
                reference = parent_frame @ self.reference_dirs[table.parent - 1]
                ra = parent_frame @ self.fixed_vector
                degenerate = (np.linalg.norm(u - ra, axis=-1) < 1e-4) | (np.linalg.norm(u + ra, axis=-1) < 1e-4)
                with np.errstate(invalid="ignore", divide="ignore"):
                    v = np.where(degenerate[:, None], _normalise(np.cross(u, reference)), _normalise(np.cross(ra, u)))
            frames[child] = gram_schmidt(u, v, _normalise(np.cross(u, v)))
            local[child] = np.einsum("nji,nj->ni", frames[child], bone(child))
        return frames, local

    def bone_validity(self, poses: np.ndarray, bones: tuple[int, ...] | None = None) -> np.ndarray:
        """(N, len(bones)) flags for 1-based bones of (N, 17, 3) joint positions.

        ``bones`` must list whole chains from a torso child outwards (default:
        every judged bone); a child's flag does not look at its parent's flag.
        """
        _, local = self.local_bones(poses, bones)
        bins = {child: _spherical_bins(vector, self.bin_deg) for child, vector in local.items()}
        flags = []
        for child, vector in local.items():
            table = self._tables[child]
            if table.spread is not None:
                flags.append(table.spread[bins[child]])
            else:
                flags.append(self._conditioned_flags(table, vector, bins[table.parent]))
        return np.stack(flags, axis=1)

    def frame_reference(self, spec: LimbSpec) -> np.ndarray:
        """(3,) what the ``frames`` features need of the oracle: the vector it crosses the limb's first bone
        with to frame the second (the torso frame times its fixed vector a), in canonical coordinates.

        A right limb's pose maps to the left limb's by the mirror x -> -x; the oracle's construction keeps
        its form there with the reference mirrored too (the frame's second axis then changes sign).
        """
        first = spec.oracle_bones[0]
        frames, _ = self.local_bones(NEUTRAL_BODY[None], (first,))
        reference = frames[first][0] @ self.fixed_vector
        return reference * MIRROR if spec.side == "right" else reference

    def bin_frame(self, spec: LimbSpec) -> np.ndarray:
        """(3, 3) what the ``bins`` features need of the oracle: the rotation taking the limb's first bone,
        as a unit direction in canonical coordinates, to the local vector whose spherical bin the oracle
        looks up (the torso frame, bone vectors running child to parent; a right limb mirrored back)."""
        frames, _ = self.local_bones(NEUTRAL_BODY[None], (spec.oracle_bones[0],))
        mirror = MIRROR if spec.side == "right" else np.ones(3)
        return -frames[spec.oracle_bones[0]][0].T * mirror

    @staticmethod
    def _conditioned_flags(
        table: _ChildTable, local: np.ndarray, parent_bin: tuple[np.ndarray, np.ndarray]
    ) -> np.ndarray:
        """A non-torso bone: on the valid side of its parent bin's plane and inside its box."""
        direction = _normalise(local)
        plane = table.plane[parent_bin]
        seen = ~np.isnan(plane).any(axis=-1)
        with np.errstate(invalid="ignore"):
            in_front = np.sum(plane[:, :3] * direction, -1) + plane[:, 3] > 0
            coords = np.einsum("nji,nj->ni", table.frame[parent_bin][:, :, 1:], direction)
            lo1, hi1, lo2, hi2 = np.moveaxis(table.bounds[parent_bin], -1, 0)
            inside = (coords[:, 0] >= lo1) & (coords[:, 0] <= hi1) & (coords[:, 1] >= lo2) & (coords[:, 1] <= hi2)
        return seen & ~in_front & inside

    def place_limb(self, spec: LimbSpec, q: np.ndarray) -> np.ndarray:
        """(N, 17, 3) oracle poses: the neutral body with this limb set to q."""
        points, _ = forward_kinematics(spec, q)
        return self.place_points(spec, points)

    @staticmethod
    def place_points(spec: LimbSpec, points: np.ndarray) -> np.ndarray:
        """(N, 17, 3) oracle poses: the neutral body with this limb's points (N, n_points, 3), limb frame,
        root first as ``spec.point_names``, placed at ``spec.root``."""
        poses = np.broadcast_to(NEUTRAL_BODY, (points.shape[0], N_JOINTS, 3)).copy()
        poses[:, np.array(spec.oracle_joints) - 1] = points + spec.root
        return poses

    def limb_tables(self, spec: LimbSpec) -> LimbTables:
        """The compiled judge's view of one limb (built once per limb and oracle)."""
        if spec.name not in self._limb_tables:
            joints = list(spec.oracle_joints)
            ends = [tuple(joints.index(j) for j in self._edges[bone - 1] + 1) for bone in spec.oracle_bones]
            first = spec.oracle_bones[0]
            frames, _ = self.local_bones(NEUTRAL_BODY[None], (first,))
            later = [self._tables[bone] for bone in spec.oracle_bones[1:]]
            self._limb_tables[spec.name] = LimbTables(
                parent_points=np.array([parent for parent, _ in ends], dtype=np.int64),
                child_points=np.array([child for _, child in ends], dtype=np.int64),
                torso_frame=np.ascontiguousarray(frames[first][0]),
                fixed_vector=self.fixed_vector.copy(),
                references=np.array([self.reference_dirs[table.parent - 1] for table in later]),
                spread=np.ascontiguousarray(self._tables[first].spread),
                planes=np.ascontiguousarray([table.plane for table in later]),
                frames=np.ascontiguousarray([table.frame for table in later]),
                bounds=np.ascontiguousarray([table.bounds for table in later]),
                bin_deg=self.bin_deg,
            )
        return self._limb_tables[spec.name]

    def limb_categories(self, spec: LimbSpec, q: np.ndarray) -> np.ndarray:
        """(N,) Algorithm 1's categories of limb poses q, compiled (the same verdicts as ``limb_validity``)."""
        points, _ = forward_kinematics(spec, np.asarray(q, dtype=float))
        out = np.empty(len(points), dtype=np.int64)
        _limb_categories(points, self.limb_tables(spec), out)
        return out

    def limb_validity(self, spec: LimbSpec, q: np.ndarray) -> np.ndarray:
        """(N, n_bones) flags of the limb's judged bones, root to tip."""
        return self.bone_validity(self.place_limb(spec, np.asarray(q, dtype=float)), spec.oracle_bones)


def categories(flags: np.ndarray) -> np.ndarray:
    """Algorithm 1's categories: 0 if all bones valid, else n_bones - (index of the first invalid)."""
    n_bones = flags.shape[1]
    first_invalid = np.argmin(flags, axis=1)
    return np.where(flags.all(axis=1), 0, n_bones - first_invalid)
