"""Load a trained limb network and evaluate C(q) with its exact gradient, in numpy.

A network is two files in a directory: ``<limb>.npz`` (the weights, plain
arrays that load without executing code) and ``<limb>.json`` (its model card,
which records the sha256 of the weights; a mismatch refuses to load). The
forward pass and the back-propagation to q are written out in numpy so that a
single pose costs microseconds and batches run as a few matrix products.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .features import FEATURE_SETS, compute_features
from .kinematics import check_poses
from .limbs import LimbSpec, get_limb

SHIPPED_NETWORKS = Path(__file__).resolve().parent / "networks"
CARD_FORMAT = "human_limits.model_card/1"


class ModelError(RuntimeError):
    """A network file is missing, corrupt or does not match its card."""


def _tanh(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.tanh(x)
    return y, 1.0 - y * y


def _silu(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = 0.5 * (1.0 + np.tanh(0.5 * x))  # the logistic function, overflow-free
    return x * s, s * (1.0 + x * (1.0 - s))


ACTIVATIONS = {"tanh": _tanh, "silu": _silu}


@dataclass(frozen=True)
class LimbModel:
    """C(q) for one limb: C >= 0 valid, in [-0.5, 0.5], and a pose is valid only inside the box too."""

    spec: LimbSpec
    feature_set: str
    activation: str
    weights: tuple[np.ndarray, ...]  # (in, out) per layer, last layer to one output
    biases: tuple[np.ndarray, ...]
    card: dict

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

    def logit(self, q: np.ndarray, gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The network's pre-sigmoid output z (N,) and dz/dq: C = sigmoid(z) - 0.5.

        Optimisers step on z: it does not saturate far from the boundary, where C's gradient vanishes.
        """
        q = check_poses(self.spec, q)
        features, feature_jac = compute_features(self.spec, q, self.feature_set, jacobian=gradient)
        activate = ACTIVATIONS[self.activation]
        hidden, slopes = features, []
        for weight, bias in zip(self.weights[:-1], self.biases[:-1], strict=True):
            hidden, slope = activate(hidden @ weight + bias)
            slopes.append(slope)
        logit = (hidden @ self.weights[-1] + self.biases[-1])[:, 0]
        if not gradient:
            return logit, None
        back = np.broadcast_to(self.weights[-1][:, 0], hidden.shape)
        for weight, slope in zip(self.weights[-2::-1], slopes[::-1], strict=True):
            back = (back * slope) @ weight.T
        return logit, np.einsum("nk,nkd->nd", back, feature_jac)

    def evaluate(self, q: np.ndarray, gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """C (N,) and dC/dq (N, n_dof) for poses q (N, n_dof) in radians; gradient=False skips it."""
        logit, logit_grad = self.logit(q, gradient)
        sigmoid = 0.5 * (1.0 + np.tanh(0.5 * logit))  # the logistic function, overflow-free
        if not gradient:
            return sigmoid - 0.5, None
        return sigmoid - 0.5, (sigmoid * (1.0 - sigmoid))[:, None] * logit_grad

    def value(self, q: np.ndarray) -> np.ndarray:
        """C (N,) alone."""
        return self.evaluate(q, gradient=False)[0]

    def in_box(self, q: np.ndarray) -> np.ndarray:
        return self.spec.in_box(check_poses(self.spec, q))

    def is_valid(self, q: np.ndarray) -> np.ndarray:
        """(N,) bool: inside the box and C > 0."""
        return self.in_box(q) & (self.value(q) > 0.0)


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
) -> Path:
    """Write ``<limb>.npz`` and its card ``<limb>.json``; returns the card path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    npz = directory / f"{spec.name}.npz"
    arrays = {f"weight_{i}": np.asarray(w, dtype=np.float64) for i, w in enumerate(weights)}
    arrays |= {f"bias_{i}": np.asarray(b, dtype=np.float64) for i, b in enumerate(biases)}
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
            "output": "sigmoid(logit) - 0.5",
        },
        "weights_file": npz.name,
        "weights_sha256": sha256_file(npz),
    }
    path = directory / f"{spec.name}.json"
    path.write_text(json.dumps(card, indent=2) + "\n")
    return path


def load_limb_model(name: str, directory: str | os.PathLike | None = None) -> LimbModel:
    """Load the network of limb ``name`` (shipped ones by default), checking its weights' sha256."""
    spec = get_limb(name)
    directory = Path(directory) if directory is not None else SHIPPED_NETWORKS
    card_path = directory / f"{spec.name}.json"
    try:
        card = json.loads(card_path.read_text())
    except FileNotFoundError:
        raise ModelError(f"no network for {spec.name}: {card_path} not found") from None
    except json.JSONDecodeError as error:
        raise ModelError(f"{card_path}: not a valid model card ({error})") from None
    try:
        npz = directory / card["weights_file"]
        expected = card["weights_sha256"]
        feature_set, activation = card["features"], card["architecture"]["activation"]
    except (KeyError, TypeError) as error:
        raise ModelError(f"{card_path}: model card lacks {error}") from None
    if card.get("limb") != spec.name:
        raise ModelError(f"{card_path}: card is for limb {card.get('limb')!r}, not {spec.name!r}")
    if feature_set not in FEATURE_SETS or activation not in ACTIVATIONS:
        raise ModelError(f"{card_path}: unknown features {feature_set!r} or activation {activation!r}")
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
    except (OSError, ValueError, KeyError) as error:
        raise ModelError(f"{npz}: unreadable weights ({error})") from None
    model = LimbModel(spec, feature_set, activation, weights, biases, card)
    probe = np.where(spec.periodic, 0.0, spec.lower)[None]
    try:
        model.evaluate(probe)
    except ValueError as error:
        raise ModelError(f"{npz}: layer shapes do not fit {feature_set} features ({error})") from None
    return model
