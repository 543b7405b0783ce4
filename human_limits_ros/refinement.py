"""Refine a trained network on the poses it hands back, where its level sets err (``human-limits-refine``).

Projection, IK and the simulator end pressed against the level set C = margin, and IK's answers there, near
the edges of a leg's reach, are where its level sets were wrong most (docs/distance.md). Refinement draws
those poses from the network itself (projections and IK answers at its safety margin and the two candidates
below it, and poses of the survey's kind on the level sets 2-10 degrees), takes the simulator's pressed
configurations from its caller (simulated_refinement.py, a layer up), jitters them all by 1 and 2 degrees,
adds fresh balanced poses, labels all of them with the oracle's distance, and fine-tunes the network for a few
epochs with the training loss; it then calibrates, measures and writes it as training does. The measured
reasons: networks/RATIONALE.md.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .distance_labels import signed_distance
from .handed_back import handed_back_poses
from .ik import RESTARTS
from .margins import CANDIDATES_DEG, perturbed_valid_poses
from .model import DISTANCE, LimbModel, load_limb_model
from .oracle import PosePrior
from .sampling import LabelledPoses, balanced_poses, uniform_labelled
from .training import TrainConfig, TrainingSet, exported_model, fit_epochs, ray_search, write_network

LEVEL_BAND_DEG = (2.0, 10.0)  # the level sets whose poses of the survey's kind are refined on
JITTER_DEG = (1.0, 2.0)  # each hard pose is added as drawn and moved by N(0, each of these) per DOF
BAND_POOL = 25  # box-uniform and perturbed-valid poses drawn per level-set pose wanted (4:1)


@dataclass(frozen=True)
class RefineConfig:
    """What decides a refinement; recorded in the model card's ``refinement`` section."""

    per_category: int = 150_000  # fresh balanced poses beside the hard ones, so that the rest is kept
    starts: int = 6_000  # projections of each kind and IK targets per margin
    ik_restarts: int = RESTARTS  # as the node's SolveIK
    level_poses: int = 60_000
    # The simulator's configurations pressed against the level sets of mined_margins below the safety margin:
    # random-torque runs of these seeds at each (the report judges on others), each sampled at this many
    # configurations, and this many of those pressed kept at random.
    pressed_seeds: tuple[int, ...] = (100, 101, 102)
    pressed_samples: int = 40_000
    pressed_poses: int = 40_000
    # ... and against the safety margin's own level set too: to hold the margin where the simulator presses,
    # not to lower it as the legs' refinement does (tried on the arms: networks/RATIONALE.md)
    press_at_margin: bool = False
    epochs: int = 3
    learning_rate: float = 1e-3
    warmup: float = 0.1  # the one-cycle schedule's rising share
    eikonal_weight: float | None = None  # the fine-tune's (|dC/dq| - 1)^2 weight; None: the training's
    slope_floor_weight: float | None = None  # the fine-tune's relu(floor - |dC/dq|)^2 weight; None: the training's

    @classmethod
    def quick(cls) -> RefineConfig:
        """A small end-to-end run (CI)."""
        return cls(per_category=2_000, starts=200, ik_restarts=2, level_poses=1_000, pressed_seeds=(100,),
                   pressed_samples=2_000, pressed_poses=500, epochs=1)  # fmt: skip


def mined_margins(model: LimbModel) -> tuple[float, ...]:
    """The margins (radians) whose handed-back poses are refined on: the safety margin and the two candidates
    below it (the largest candidate and the two below it if the card has none)."""
    candidates = np.radians(CANDIDATES_DEG)
    top = model.safety_margin if model.safety_margin is not None else candidates[-1]
    below = candidates[candidates < top - 1e-9][-2:]
    return tuple(float(m) for m in (*below, top))


def hard_poses(model: LimbModel, oracle: PosePrior, config: RefineConfig, rng: np.random.Generator,
               pressed: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """The poses the network hands back at ``mined_margins`` and of the survey's kind on its level sets 2-10
    degrees, then the simulator's ``pressed`` configurations (if given), each as drawn and jittered, inside
    the box."""
    spec = model.spec
    handed_back = handed_back_poses(model, oracle, rng, config.starts, config.starts, config.ik_restarts)
    found = [poses for margin in mined_margins(model) for poses in handed_back(margin).values()]
    pool = np.concatenate([spec.sample_box(BAND_POOL * config.level_poses * 4 // 5, rng),
                           perturbed_valid_poses(oracle, spec, BAND_POOL * config.level_poses // 5, rng)])  # fmt: skip
    value = np.degrees(model.value(pool))
    found.append(pool[(value >= LEVEL_BAND_DEG[0]) & (value < LEVEL_BAND_DEG[1])][: config.level_poses])
    groups = [np.concatenate(found)] if pressed is None else [np.concatenate(found), pressed]
    poses = []
    for drawn in groups:
        moved = [drawn + rng.normal(scale=np.radians(jitter), size=drawn.shape) for jitter in JITTER_DEG]
        jittered = np.concatenate([drawn, *moved])
        poses.append(jittered[spec.in_box(jittered)])
    return np.concatenate(poses)


def torch_modules(model: LimbModel, bin_rows: int, bin_channels: int):
    """The torch features and MLP holding a LimbModel's arrays (training.exported_model's inverse), float32."""
    import torch

    from .torch_features import TorchFeatures

    features = TorchFeatures(model.spec, model.feature_set, model.projection, model.reference,
                             model.frame_softening, model.bin_frame, bin_rows, bin_channels).float()  # fmt: skip
    with torch.no_grad():
        for parameter, table in ((features.table, model.bin_table), (features.table2, model.bin_table2)):
            if parameter is not None:
                parameter.copy_(torch.tensor(table))
    layers = []
    for weight, bias in zip(model.weights, model.biases, strict=True):
        linear = torch.nn.Linear(*weight.shape)
        with torch.no_grad():
            linear.weight.copy_(torch.tensor(weight.T))
            linear.bias.copy_(torch.tensor(bias))
        layers += [linear, torch.nn.Tanh()]
    return features, torch.nn.Sequential(*layers[:-1])


def refinable(name: str, directory: Path) -> LimbModel:
    """The network ``name`` in ``directory``, if it can be refined: a distance not refined before."""
    model = load_limb_model(name, directory)
    if model.output != DISTANCE:
        raise ValueError(f"{name}: the network in {directory} is no distance; it has no level sets to refine")
    if "refinement" in model.card:
        raise ValueError(f"{name}: the network in {directory} is refined already; refine the one training wrote")
    return model


def refine_limb(name: str, directory: Path, oracle: PosePrior, config: RefineConfig = RefineConfig(),
                output: Path | None = None, progress: bool = True,
                pressed: np.ndarray | None = None) -> LimbModel:  # fmt: skip
    """Refine the network ``name`` in ``directory`` and write it into ``output`` (default: in place); returns
    it loaded back. ``pressed``: the simulator's configurations pressed against its level sets (the caller
    mines them as ``config`` says). The draws come from streams of the card's seed that training does not use."""
    started = time.perf_counter()
    model = refinable(name, directory)
    spec, card = model.spec, model.card
    base = card["training"]
    train_config = TrainConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in base.items()
                                  if k in {f.name for f in dataclasses.fields(TrainConfig)}})  # fmt: skip
    rng = np.random.default_rng([train_config.seed, 6])
    hard = hard_poses(model, oracle, config, rng, pressed)
    fresh = balanced_poses(oracle, spec, config.per_category, rng)
    poses = np.concatenate([fresh.poses, hard])
    distance, valid = signed_distance(oracle, spec, poses, np.random.default_rng([train_config.seed, 7]),
                                      ray_search(train_config))  # fmt: skip
    data = TrainingSet(LabelledPoses(poses, np.where(valid, 0, 1)), distance)
    test = balanced_poses(oracle, spec, train_config.test_per_category, rng)
    uniform = uniform_labelled(oracle, spec, train_config.uniform_test, rng)

    rows = round(180.0 / oracle.bin_deg) * train_config.bin_subdivision
    features, mlp = torch_modules(model, rows, train_config.bin_channels)

    def network(q):
        return mlp(features(q))[:, 0]

    balance = float((~fresh.valid).sum()) / max(1, int(fresh.valid.sum()))  # the training's, not the hard poses'
    with (directory / f"{name}.curve.csv").open() as file:
        curve = [{k: int(v) if k == "epoch" else float(v) for k, v in row.items() if v != ""}
                 for row in csv.DictReader(file)]  # fmt: skip
    weights = {"eikonal_weight": config.eikonal_weight, "slope_floor_weight": config.slope_floor_weight}
    fit_config = dataclasses.replace(train_config, **{k: v for k, v in weights.items() if v is not None})
    curve += fit_epochs(network, list(mlp.parameters()) + list(features.parameters()), spec, data, test,
                        fit_config, balance, config.epochs, config.learning_rate, progress, config.warmup,
                        first_epoch=len(curve) + 1)  # fmt: skip
    # C as it was before training's calibration shift, which calibrating again replaces
    refined = exported_model(spec, oracle, train_config, features, mlp, model.projection)
    refined = dataclasses.replace(refined, biases=(*refined.biases[:-1],
                                                   refined.biases[-1] - base.get("output_shift", 0.0)))  # fmt: skip
    record = asdict(config) | {"from_weights_sha256": card["weights_sha256"], "hard_poses": len(hard),
                               "pressed_configurations": 0 if pressed is None else len(pressed),
                               "samples": len(poses), "margins_deg": [round(float(np.degrees(m)), 6)
                                                                      for m in mined_margins(model)]}  # fmt: skip
    return write_network(spec, oracle, train_config, refined, curve, test, uniform, output or directory, started,
                         {"training": base, "refinement": record}, directory)  # fmt: skip
