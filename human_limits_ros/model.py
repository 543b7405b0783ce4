"""Load a trained limb network and evaluate C(q) with its exact gradient, in numpy.

A network is two files in a directory: ``<limb>.npz`` (the weights, plain
arrays that load without executing code) and ``<limb>.json`` (its model card,
which records the sha256 of the weights, the output's meaning, the safety
margin and the gradient bound; a mismatch refuses to load). The shipped
networks output C directly: the signed distance to the limit in radians
(docs/distance.md); the paper's formulation, C = sigmoid(z) - 1/2, loads too.
The forward pass and the back-propagation to q are written out in numpy so
that a single pose costs microseconds and batches run as a few matrix products.
"""

from __future__ import annotations

import hashlib
import json
import numbers
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from threadpoolctl import ThreadpoolController

from .compiled_math import tanh32
from .features import FEATURE_SETS, FRAME_SOFTENING, FeatureMap
from .kinematics import check_poses, forward_kinematics
from .limbs import LimbSpec, get_limb
from .one_pose import network_output, one_pose_value, pack_network

SHIPPED_NETWORKS = Path(__file__).resolve().parent / "networks"
CARD_FORMAT = "human_limits.model_card/1"
# Poses per pass: a pass's layer activations (512 x 128 float32, 256 KB) stay in a core's L2 cache (512 KB on
# this project's machines). 100,000 poses, 4096 a pass against 512: 150-158k against 190-250k poses/s on one
# host, 76-106k against 87-118k on another (docs/benchmarks.md).
CHUNK = 512
_BLAS = ThreadpoolController()
_POOL = ThreadPoolExecutor(max_workers=os.cpu_count() or 1, thread_name_prefix="human_limits_model")


class ModelError(RuntimeError):
    """A network file is missing, corrupt or does not match its card."""


ACTIVATIONS = ("tanh",)  # smooth and bounded: what the simulator's constraint impulse needs
DISTANCE = "distance"  # the network's output is C, the signed distance to the limit in radians
SIGMOID = "sigmoid(logit) - 0.5"  # the paper's formulation: C in [-1/2, 1/2], a classifier's score
OUTPUTS = (DISTANCE, SIGMOID)


def valid(in_box: np.ndarray | bool, value: np.ndarray | float, margin: float = 0.0) -> np.ndarray:
    """The project's one validity rule: inside the training box and C > margin (docs/conventions.md)."""
    return np.logical_and(in_box, np.asarray(value) > margin)


MARGIN_RANGE = (np.radians(-5.0), np.radians(30.0))  # margins on C that mean something (radians)


def check_margin(margin: float) -> float:
    """The margin (radians) if it means something, else ValueError saying so."""
    if isinstance(margin, bool) or not isinstance(margin, numbers.Real):
        raise ValueError(f"margin must be a number of radians, got {margin!r}")
    margin = float(margin)
    low, high = MARGIN_RANGE
    if not np.isfinite(margin) or not low <= margin <= high:
        raise ValueError(
            f"margin must be a finite number of radians in [{exact_number(low)}, {exact_number(high)}] "
            f"([{np.degrees(low):g}°, {np.degrees(high):g}°]), got {margin}"
        )
    return margin


def exact_number(value: float) -> str:
    """A bound as a message states it: short where that is the number itself, else every digit, so that the
    number read back is the bound (0.523599 is not 30 degrees in radians, and would be refused)."""
    short = f"{value:g}"
    return short if float(short) == value else repr(float(value))


def at_margin(in_box: np.ndarray | bool, value: np.ndarray | float, margin: float) -> np.ndarray:
    """What projection, IK and the simulator hand back, and LimbCheck.safe: inside the box and C >= margin."""
    return np.logical_and(in_box, np.asarray(value) >= margin)


@njit(cache=True, fastmath=True, nogil=True, error_model="numpy")
def tanh_layer(pre, bias, slope):  # pragma: no cover - compiled
    """A batch's hidden layer in place: pre (N, width) becomes tanh(pre + bias), slope its derivative 1 - tanh^2.

    The compiled tanh runs 5x faster over a layer than numpy's float32 tanh, here one element at a time."""
    for i in range(pre.shape[0]):
        for j in range(pre.shape[1]):
            y = tanh32(pre[i, j] + bias[j])
            pre[i, j] = y
            slope[i, j] = np.float32(1.0) - y * y


@dataclass(frozen=True, eq=False)  # compared and hashed by identity: caches key on a loaded network
class LimbModel:
    """C(q) for one limb: a pose is valid when it lies inside the box and C > 0 (``valid``).

    ``output`` says what C is: DISTANCE (the shipped networks: radians to the limit) or SIGMOID (the paper's)."""

    spec: LimbSpec
    feature_set: str
    activation: str
    weights: tuple[np.ndarray, ...]  # (in, out) per layer, last layer to one output
    biases: tuple[np.ndarray, ...]
    card: dict
    output: str = DISTANCE
    projection: np.ndarray | None = None  # the fourier features' matrix, if the feature set has them
    reference: np.ndarray | None = None  # the frames features' vector (PosePrior.frame_reference), if any
    frame_softening: float = FRAME_SOFTENING  # how softly the frames features normalise (features.py)
    bin_frame: np.ndarray | None = None  # the bins features' rotation into the oracle's frame (PosePrior.bin_frame)
    bin_table: np.ndarray | None = None  # the bins features' trained table (rows, 2 rows, channels)
    bin_table2: np.ndarray | None = None  # the bins2 features' trained table, over the second bone

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def dof_names(self) -> tuple[str, ...]:
        return self.spec.dof_names

    @property
    def lower(self) -> np.ndarray:
        return self.spec.lower

    @property
    def upper(self) -> np.ndarray:
        return self.spec.upper

    @property
    def safety_margin(self) -> float | None:
        """The card's safety margin (radians): poses with C >= it are valid by the oracle (margins.py); None if
        the network has none (the paper's formulation)."""
        return self.card.get("safety_margin", {}).get("safety_margin_rad")

    @property
    def default_margin(self) -> float:
        """The margin projection, IK and the node keep unless told otherwise: the safety margin (0 without one)."""
        return self.safety_margin or 0.0

    @property
    def lipschitz(self) -> float | None:
        """A bound on |dC/dq| (per radian) recorded by training, which lets the simulator skip evaluations far
        from the limit; None if the card has none."""
        return self.card.get("gradient_bound")

    def __post_init__(self) -> None:
        if self.output not in OUTPUTS:
            raise ValueError(f"unknown output {self.output!r}; expected one of {', '.join(OUTPUTS)}")
        object.__setattr__(
            self,
            "features",
            FeatureMap(self.spec, self.feature_set, self.projection, self.reference, self.frame_softening,
                       self.bin_frame, self.bin_table, self.bin_table2),
        )  # fmt: skip
        # The network was trained in float32; evaluating it so halves the cost of its matrix products.
        layers = [(w.astype(np.float32), b.astype(np.float32)) for w, b in zip(self.weights, self.biases, strict=True)]
        object.__setattr__(self, "_layers", layers)
        # What the one-pose kernels read besides q, built once and packed: the simulator's per-step call
        # (one_pose.py).
        network = pack_network(self.spec.mirror_signs, self.features.layout, layers, self.output == SIGMOID)
        object.__setattr__(self, "network", network)

    def load_kernels(self) -> None:
        """Evaluate once along every compiled path (one pose and a batch, with and without gradient): numba
        loads a kernel's machine code from its cache on its first call, 20-90 ms each, which a node's first
        requests would otherwise pay (docs/reliability.md, "Every kernel loaded before the first tick")."""
        poses = np.stack([self.spec.neutral, self.spec.neutral])
        for q in (poses[:1], poses):
            for gradient in (True, False):
                self.evaluate(q, gradient=gradient)

    def evaluate_one(self, q: np.ndarray) -> tuple[float, np.ndarray]:
        """C and dC/dq (n_dof,) of one pose (n_dof,), unchecked: the simulator's per-step call.

        Same arithmetic as ``evaluate`` (float32 layers), as compiled loops instead of matrix products,
        which for one pose are all call overhead.
        """
        return one_pose_value(q, self.network)

    def _output(self, q: np.ndarray, gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The network's output z (N,) and dz/dq, before the output's transform (none for DISTANCE)."""
        q = check_poses(self.spec, q)
        if len(q) == 1:  # with or without the gradient, so that one pose's C does not depend on asking for it
            z, grad = network_output(q[0], self.network)
            return np.array([z]), (grad[None] if gradient else None)
        if len(q) <= CHUNK:
            # Small products: BLAS threads only add start-up and spin-waits (measured 1.5-25x slower).
            with _BLAS.limit(limits=1, user_api="blas"):
                return self._layers_output(q, gradient)
        # Large batches: chunks side by side on all cores, each single-threaded (the compiled kernels and
        # BLAS release the GIL), so the feature kernels run in parallel too, not only the matrix products.
        with _BLAS.limit(limits=1, user_api="blas"):
            chunks = list(_POOL.map(lambda i: self._layers_output(q[i : i + CHUNK], gradient), range(0, len(q), CHUNK)))
        output = np.concatenate([c[0] for c in chunks])
        return output, (np.concatenate([c[1] for c in chunks]) if gradient else None)

    def _layers_output(self, q: np.ndarray, gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        features, pullback = self.features(q, pullback=gradient)
        hidden, slopes = features.astype(np.float32), []
        for weight, bias in self._layers[:-1]:
            hidden = hidden @ weight
            slopes.append(np.empty_like(hidden))
            tanh_layer(hidden, bias, slopes[-1])
        out_weight, out_bias = self._layers[-1]
        output = (hidden @ out_weight + out_bias)[:, 0].astype(np.float64)
        if not gradient:
            return output, None
        back = out_weight[:, 0]
        for (weight, _), slope in zip(self._layers[-2::-1], slopes[::-1], strict=True):
            back = (back * slope) @ weight.T
        return output, pullback(back)

    def evaluate(self, q: np.ndarray, gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """C (N,) and dC/dq (N, n_dof) for poses q (N, n_dof) in radians; gradient=False skips it.

        For the shipped networks C is the signed distance to the limit in radians (``output`` DISTANCE)."""
        z, z_grad = self._output(q, gradient)
        if self.output == DISTANCE:
            return z, z_grad
        sigmoid = 0.5 * (1.0 + np.tanh(0.5 * z))  # the logistic function, overflow-free
        if not gradient:
            return sigmoid - 0.5, None
        return sigmoid - 0.5, (sigmoid * (1.0 - sigmoid))[:, None] * z_grad

    def value(self, q: np.ndarray) -> np.ndarray:
        """C (N,) alone."""
        return self.evaluate(q, gradient=False)[0]

    def end_point(self, q: np.ndarray, lengths: Sequence[float] | None = None,
                  jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:  # fmt: skip
        """The end effector (wrist or heel) (N, 3) of poses q (N, n_dof) and its Jacobian (N, 3, n_dof), limb
        frame; ``lengths`` the bone lengths (None: the limb's defaults). What IK reaches with."""
        spec = self.spec
        index = spec.point_names.index(spec.end_effector)
        points, jac = forward_kinematics(spec, q, lengths, jacobian=jacobian)
        return points[:, index], (jac[:, index] if jacobian else None)

    def in_box(self, q: np.ndarray) -> np.ndarray:
        return self.spec.in_box(check_poses(self.spec, q))

    def is_valid(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: inside the box and C > margin (radians for the shipped networks; ``check_margin``)."""
        return valid(self.in_box(q), self.value(q), check_margin(margin))


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_limb_model(
    directory: str | os.PathLike,
    spec: LimbSpec,
    feature_set: str,
    activation: str,
    weights: list[np.ndarray],
    biases: list[np.ndarray],
    card: dict,
    projection: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    frame_softening: float = FRAME_SOFTENING,
    bin_frame: np.ndarray | None = None,
    bin_table: np.ndarray | None = None,
    bin_table2: np.ndarray | None = None,
    output: str = DISTANCE,
) -> Path:
    """Write ``<limb>.npz`` and its card ``<limb>.json``; returns the card path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    npz = directory / f"{spec.name}.npz"
    arrays = {f"weight_{i}": np.asarray(w, dtype=np.float64) for i, w in enumerate(weights)}
    arrays |= {f"bias_{i}": np.asarray(b, dtype=np.float64) for i, b in enumerate(biases)}
    if projection is not None:
        arrays["fourier_projection"] = np.asarray(projection, dtype=np.float64)
    if reference is not None:
        arrays["frame_reference"] = np.asarray(reference, dtype=np.float64)
        arrays["frame_softening"] = np.float64(frame_softening)
    if bin_table is not None:
        arrays["bin_frame"] = np.asarray(bin_frame, dtype=np.float64)
        arrays["bin_table"] = np.asarray(bin_table, dtype=np.float64)
    if bin_table2 is not None:
        arrays["bin_table2"] = np.asarray(bin_table2, dtype=np.float64)
    np.savez(npz, **arrays)
    card = {
        "format": CARD_FORMAT,
        **card,
        "limb": spec.name,
        "dof_names": list(spec.dof_names),
        "box": {"lower": spec.lower.tolist(), "upper": spec.upper.tolist()},
        "features": feature_set,
        "architecture": {
            "activation": activation,
            "layer_sizes": [int(weights[0].shape[0])] + [int(w.shape[1]) for w in weights],
            "output": output,
        },
        "weights_file": npz.name,
        "weights_sha256": sha256_file(npz),
    }
    path = directory / f"{spec.name}.json"
    path.write_text(json.dumps(card, indent=2) + "\n")
    return path


def _check_card_numbers(card: dict, card_path: Path) -> None:
    """ModelError unless the numbers the package acts on are numbers that mean something: the safety margin (a
    margin, check_margin) and the gradient bound (> 0) where the card gives them."""
    section = card.get("safety_margin", {})
    margin = section.get("safety_margin_rad") if isinstance(section, dict) else section
    if not isinstance(section, dict) or (margin is not None and not _is_margin(margin)):
        raise ModelError(f"{card_path}: safety_margin.safety_margin_rad is no margin in radians: {margin!r}")
    bound = card.get("gradient_bound")
    if bound is not None and not (isinstance(bound, numbers.Real) and 0.0 < bound < np.inf):
        raise ModelError(f"{card_path}: gradient_bound is no bound > 0: {bound!r}")


def _is_margin(margin: object) -> bool:
    try:
        check_margin(margin)
    except ValueError:
        return False
    return True


def load_limb_model(name: str, directory: str | os.PathLike | None = None) -> LimbModel:
    """Load the network of limb ``name`` (shipped ones by default), checking its weights' sha256."""
    spec = get_limb(name)
    directory = Path(directory) if directory is not None else SHIPPED_NETWORKS
    card_path = directory / f"{spec.name}.json"
    try:
        card = json.loads(card_path.read_text())
    except FileNotFoundError:
        raise ModelError(f"no network for {spec.name}: {card_path} not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ModelError(f"{card_path}: not a valid model card ({error})") from None
    except OSError as error:  # the folder is a file, the card a folder, no permission
        raise ModelError(f"no network for {spec.name}: {card_path} cannot be read ({error.strerror})") from None
    try:
        npz = directory / card["weights_file"]
        expected = card["weights_sha256"]
        feature_set, activation = card["features"], card["architecture"]["activation"]
        output = card["architecture"]["output"]
    except (KeyError, TypeError) as error:
        raise ModelError(f"{card_path}: model card lacks {error}") from None
    if card.get("limb") != spec.name:
        raise ModelError(f"{card_path}: card is for limb {card.get('limb')!r}, not {spec.name!r}")
    _check_card_numbers(card, card_path)
    if feature_set not in FEATURE_SETS or activation not in ACTIVATIONS or output not in OUTPUTS:
        raise ModelError(
            f"{card_path}: unknown features {feature_set!r}, activation {activation!r} or output {output!r}"
        )
    if not npz.is_file():
        raise ModelError(f"{card_path}: weights file {npz} not found")
    actual = sha256_file(npz)
    if actual != expected:
        raise ModelError(f"{npz}: sha256 {actual[:12]}… does not match its model card ({expected[:12]}…)")
    try:
        with np.load(npz, allow_pickle=False) as arrays:
            count = len([key for key in arrays.files if key.startswith("weight_")])
            weights = tuple(arrays[f"weight_{i}"] for i in range(count))
            biases = tuple(arrays[f"bias_{i}"] for i in range(count))
            projection = arrays["fourier_projection"] if "fourier_projection" in arrays.files else None
            reference = arrays["frame_reference"] if "frame_reference" in arrays.files else None
            softening = float(arrays["frame_softening"]) if "frame_softening" in arrays.files else FRAME_SOFTENING
            bin_frame, bin_table, bin_table2 = (
                arrays[key] if key in arrays.files else None for key in ("bin_frame", "bin_table", "bin_table2")
            )
    except (OSError, ValueError, KeyError) as error:
        raise ModelError(f"{npz}: unreadable weights ({error})") from None
    try:
        model = LimbModel(
            spec, feature_set, activation, weights, biases, card, output=output, projection=projection,
            reference=reference, frame_softening=softening, bin_frame=bin_frame, bin_table=bin_table,
            bin_table2=bin_table2,
        )  # fmt: skip
    except ValueError as error:
        raise ModelError(f"{npz}: arrays do not fit {feature_set} features ({error})") from None
    probe = np.where(spec.periodic, 0.0, spec.lower)[None]
    try:
        model.evaluate(probe)
    except ValueError as error:
        raise ModelError(f"{npz}: layer shapes do not fit {feature_set} features ({error})") from None
    return model
