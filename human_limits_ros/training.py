"""Train a limb network C(q), the signed distance to the oracle's limit, and write it with its model card.

``human-limits-train --limb left_arm`` (training_cli.py) draws balanced poses (Algorithm 1), estimates the
oracle's signed distance at each (distance_labels), and fits an MLP in torch to it (Huber), with a
classification term on C/tau for the sign and an eikonal term that keeps |dC/dq| near 1 on training and
box-uniform poses. It then measures the network on fresh draws (classification, |dC/dq|, the margin survey
whose safety margin goes into the card) and writes ``<limb>.npz``, ``<limb>.json`` and ``<limb>.curve.csv``.
``--paper`` trains the paper's formulation instead (3x128 tanh on its angle encoding, sigmoid output, 400k
samples, binary cross-entropy). ``human-limits-refine`` fine-tunes trained networks on the poses they hand
back (simulated_refinement.py). The loss and the measured reasons for it: docs/distance.md and
networks/RATIONALE.md.
"""

from __future__ import annotations

import csv
import dataclasses
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .distance_labels import MAX_DISTANCE, RaySearch, signed_distance
from .features import BIN_CHANNELS, FEATURE_SETS, FRAME_SOFTENING, fourier_projection, uses_frame_reference
from .handed_back import handed_back_poses
from .limbs import LimbSpec
from .margins import (
    SURVEY_IK_TARGETS,
    SURVEY_INTERIOR,
    SURVEY_PERTURBED,
    SURVEY_PROJECTIONS,
    SURVEY_UNIFORM,
    gradient_measures,
    survey_margins,
)
from .model import (
    DISTANCE,
    OUTPUTS,
    SHIPPED_NETWORKS,
    SIGMOID,
    LimbModel,
    load_limb_model,
    save_limb_model,
)
from .oracle import PosePrior, poseprior_hashes
from .sampling import LabelledPoses, balanced_poses, uniform_labelled

DEFAULT_FEATURES = {"arm": "angles+directions+fourier+bins+planes",
                    "leg": "angles+directions+frames+fourier+bins+bins2+planes+planes2"}  # fmt: skip
RATIONALE = "RATIONALE.md"  # why the networks are built so, beside the cards (copied beside trained ones)
GRADIENT_BOUND_PERCENTILE = 99.99  # of |dC/dq| over box and test poses: the card's bound for the simulator
PAPER_SAMPLES = 400_000  # the paper: "400,000 samples in total"
CALIBRATION_RECALL = 0.955  # the target asks >= 95 % of each class; half a point of room for fresh data
CALIBRATION_SHIFTS_DEG = np.linspace(-3.0, 3.0, 121)


@dataclass(frozen=True)
class TrainConfig:
    """What decides a training run; recorded in the model card."""

    per_category: int = 1_000_000
    epochs: int = 20
    batch_size: int = 2048
    uniform_batch: int = 1024  # box-uniform poses per step for the eikonal term
    learning_rate: float = 4e-3
    hidden: tuple[int, ...] = (128, 128, 128)
    activation: str = "tanh"
    output: str = DISTANCE
    features: str | None = None  # None: DEFAULT_FEATURES of the limb's kind
    fourier_features: int = 48
    fourier_scale: float = 3.0
    frame_softening: float = FRAME_SOFTENING
    bin_channels: int = BIN_CHANNELS
    bin_subdivision: int = 1  # knots of the bin tables per oracle bin and axis (1: at the bins' centres)
    distance_weight: float = 1.0  # Huber on (C - d) / huber_deg
    huber_deg: float = 1.0
    overshoot_weight: float = 0.0  # ((C - d) / huber_deg)^2 where C is above the oracle's distance d
    sign_weight: float = 0.5  # binary cross-entropy on C / sign_scale (the logit for SIGMOID)
    sign_scale_deg: float = 1.0
    eikonal_weight: float = 3.0  # (|dC/dq| - 1)^2
    slope_floor_weight: float = 0.0  # relu(slope_floor - |dC/dq|)^2: no flat C, without pulling |dC/dq| to 1
    slope_floor: float = 0.5
    balance_classes: bool = True  # weigh valid samples by n_invalid / n_valid in the sign and distance terms
    calibrate: bool = True  # shift C so that balanced data are classified best (calibrated_shift)
    random_rays: int = 24  # the distance search's random directions (distance_labels.RaySearch)
    seed: int = 0
    test_per_category: int = 50_000
    uniform_test: int = 200_000
    survey_uniform: int = SURVEY_UNIFORM  # margins.survey_margins sizes
    survey_perturbed: int = SURVEY_PERTURBED
    survey_interior: int = SURVEY_INTERIOR
    survey_projections: int = SURVEY_PROJECTIONS  # handed_back.handed_back_poses sizes
    survey_ik_targets: int = SURVEY_IK_TARGETS

    @classmethod
    def quick(cls, seed: int = 0) -> TrainConfig:
        """A small end-to-end run (CI): a few thousand samples, two epochs, small surveys."""
        return cls(per_category=2_000, epochs=2, batch_size=256, uniform_batch=128, test_per_category=2_000,
                   uniform_test=10_000, random_rays=4, seed=seed, survey_uniform=20_000, survey_perturbed=5_000,
                   survey_interior=1_000, survey_projections=400, survey_ik_targets=400)  # fmt: skip

    @classmethod
    def paper(cls, spec: LimbSpec, seed: int = 0) -> TrainConfig:
        """Jiang & Liu's own formulation: 3x128 tanh on the angle encoding, sigmoid output, 400k samples, 30
        epochs of binary cross-entropy, no distance or eikonal terms."""
        return cls(per_category=-(-PAPER_SAMPLES // (len(spec.oracle_bones) + 1)), epochs=30, output=SIGMOID,
                   features="angles", distance_weight=0.0, sign_weight=1.0, sign_scale_deg=float(np.degrees(1.0)),
                   eikonal_weight=0.0, calibrate=False, seed=seed)  # fmt: skip

    @property
    def distance(self) -> bool:
        return self.output == DISTANCE


def classification_metrics(model: LimbModel, data: LabelledPoses) -> dict:
    """Accuracy, per-class recall and confusion matrix of the model's verdict (valid: in the box, C > 0)
    against the oracle's labels."""
    predicted = model.is_valid(data.poses)
    truth = data.valid
    confusion = [
        [int(np.sum(~truth & ~predicted)), int(np.sum(~truth & predicted))],
        [int(np.sum(truth & ~predicted)), int(np.sum(truth & predicted))],
    ]
    per_category = {
        f"D{c}": float(np.mean(predicted[data.categories == c] == (c == 0))) for c in np.unique(data.categories)
    }
    return {
        "samples": len(truth),
        "accuracy": float(np.mean(predicted == truth)),
        "recall_valid": float(np.mean(predicted[truth])) if truth.any() else float("nan"),
        "recall_invalid": float(np.mean(~predicted[~truth])) if (~truth).any() else float("nan"),
        "confusion_matrix": {
            "rows": "true invalid, true valid",
            "cols": "predicted invalid, valid",
            "counts": confusion,
        },
        "accuracy_per_category": per_category,
    }


def calibrated_shift(model: LimbModel, validation: LabelledPoses, min_recall: float = CALIBRATION_RECALL) -> float:
    """The constant (radians) added to C that classifies a validation set best with both recalls >= min_recall.

    C is a distance, so the shift moves the learned boundary by as much, everywhere; 0 if no shift keeps both
    recalls."""
    value = model.value(validation.poses)
    truth = validation.valid
    best, best_accuracy = 0.0, -1.0
    for shift in np.radians(CALIBRATION_SHIFTS_DEG):
        predicted = value + shift > 0.0
        recalls = (np.mean(predicted[truth]), np.mean(~predicted[~truth]))
        accuracy = float(np.mean(predicted == truth))
        if min(recalls) >= min_recall and accuracy > best_accuracy + 1e-12:
            best, best_accuracy = float(shift), accuracy
    return best


@dataclass(frozen=True)
class _Draws:
    """Every random draw of a training run, in the order one seeded stream makes them."""

    train: LabelledPoses
    distance: np.ndarray | None  # (N,) the oracle's estimated signed distance of the training poses
    test: LabelledPoses  # fresh draws: never seen in training
    uniform: LabelledPoses
    projection: np.ndarray | None


def ray_search(config: TrainConfig) -> RaySearch:
    """The distance labels' search: random directions, then two narrowing cones around the best (half each)."""
    return RaySearch(config.random_rays, ((0.3, config.random_rays // 2), (0.12, config.random_rays // 2)))


def _draws(oracle: PosePrior, spec: LimbSpec, config: TrainConfig, progress: bool) -> _Draws:
    rng = np.random.default_rng(config.seed)
    train = balanced_poses(oracle, spec, config.per_category, rng)
    test = balanced_poses(oracle, spec, config.test_per_category, rng)
    uniform = uniform_labelled(oracle, spec, config.uniform_test, rng)
    parts = config.features.split("+")
    projection = None
    if "fourier" in parts:
        projection = fourier_projection(spec, config.fourier_features, config.fourier_scale, rng)
    distance = None
    if config.distance:
        started = time.perf_counter()
        distance, verdict = signed_distance(oracle, spec, train.poses, np.random.default_rng([config.seed, 2]),
                                            ray_search(config))  # fmt: skip
        assert np.array_equal(verdict, train.valid)
        if progress:
            print(f"{spec.name}: distances of {len(distance):,} poses in {time.perf_counter() - started:.0f} s",
                  file=sys.stderr)  # fmt: skip
    return _Draws(train, distance, test, uniform, projection)


def _fit(spec: LimbSpec, oracle: PosePrior, draws: _Draws, config: TrainConfig, progress: bool):
    """AdamW with a one-cycle schedule on the loss of the module docstring; returns the trained torch features
    and MLP, and the learning curve."""
    import torch

    from .torch_features import TorchFeatures

    torch.manual_seed(config.seed)
    parts = config.features.split("+")
    reference = oracle.frame_reference(spec) if uses_frame_reference(config.features) else None
    bin_frame = oracle.bin_frame(spec) if "bins" in parts else None
    features = TorchFeatures(spec, config.features, draws.projection, reference, config.frame_softening, bin_frame,
                             config.bin_subdivision * round(180.0 / oracle.bin_deg), config.bin_channels,
                             config.seed).float()  # fmt: skip
    width = features(torch.zeros(1, spec.n_dof)).shape[1]
    activation = {"tanh": torch.nn.Tanh}[config.activation]
    layers = []
    for size in config.hidden:
        layers += [torch.nn.Linear(width, size), activation()]
        width = size
    mlp = torch.nn.Sequential(*layers, torch.nn.Linear(width, 1))

    def network(q):
        return mlp(features(q))[:, 0]

    balance = float((~draws.train.valid).sum()) / max(1, int(draws.train.valid.sum()))
    curve = fit_epochs(network, list(mlp.parameters()) + list(features.parameters()), spec,
                       TrainingSet(draws.train, draws.distance), draws.test, config, balance, config.epochs,
                       config.learning_rate, progress)  # fmt: skip
    return features, mlp, curve


@dataclass(frozen=True)
class TrainingSet:
    """Labelled poses and, for a distance network, the oracle's estimated signed distance of each."""

    labelled: LabelledPoses
    distance: np.ndarray | None


def fit_epochs(network, parameters: list, spec: LimbSpec, data: TrainingSet, test: LabelledPoses,
               config: TrainConfig, balance: float, epochs: int, learning_rate: float, progress: bool,
               warmup: float = 0.3, first_epoch: int = 1) -> list[dict]:  # fmt: skip
    """AdamW with a one-cycle schedule (``warmup``: its rising share) on the loss of the module docstring over
    ``data``, the valid class weighed by ``balance``; returns the learning curve (epochs numbered from
    ``first_epoch``)."""
    import torch
    from tqdm import tqdm

    x = torch.tensor(data.labelled.poses, dtype=torch.float32)
    y = torch.tensor(data.labelled.valid, dtype=torch.float32)
    target = torch.tensor(data.distance, dtype=torch.float32) if data.distance is not None else None
    x_test, y_test = torch.tensor(test.poses, dtype=torch.float32), test.valid
    lower, upper = torch.tensor(spec.lower, dtype=torch.float32), torch.tensor(spec.upper, dtype=torch.float32)
    steps_per_epoch = max(1, len(x) // config.batch_size)
    optimiser = torch.optim.AdamW(parameters, lr=learning_rate, weight_decay=0.0)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=learning_rate, pct_start=warmup,
                                                   total_steps=epochs * steps_per_epoch)  # fmt: skip
    weight_valid = torch.tensor(balance)
    sign_loss = torch.nn.BCEWithLogitsLoss(pos_weight=weight_valid if config.balance_classes else None)
    scale, huber, floor = np.radians(config.sign_scale_deg), np.radians(config.huber_deg), float(MAX_DISTANCE)
    generator = torch.Generator().manual_seed(config.seed + first_epoch - 1)
    slope_terms = bool(config.eikonal_weight or config.slope_floor_weight)  # the terms on dC/dq
    curve = []
    bar = tqdm(total=epochs * steps_per_epoch, desc=f"train {spec.name}", unit="batch", disable=not progress)
    for epoch in range(first_epoch, first_epoch + epochs):
        order = torch.randperm(len(x), generator=generator)
        totals = {"sign": 0.0, "distance": 0.0, "eikonal": 0.0, "slope_floor": 0.0}
        for step in range(steps_per_epoch):
            batch = order[step * config.batch_size : (step + 1) * config.batch_size]
            q = x[batch]
            if slope_terms:
                box = lower + (upper - lower) * torch.rand(config.uniform_batch, spec.n_dof, generator=generator)
                q = torch.cat([q, box]).requires_grad_(True)
            value = network(q)
            labelled = value[: len(batch)]
            terms = {"sign": sign_loss(labelled / scale, y[batch])}
            if target is not None:
                goal = target[batch]
                far = goal.abs() >= floor  # "at least this far": one-sided
                error = torch.where(far, torch.relu(floor - torch.sign(goal) * labelled), labelled - goal) / huber
                weight = torch.where(y[batch] > 0.5, weight_valid, torch.ones_like(goal)) if config.balance_classes \
                    else 1.0  # fmt: skip
                loss = torch.nn.functional.huber_loss(error, torch.zeros_like(error), delta=1.0, reduction="none")
                if config.overshoot_weight:  # C above d: closer to the limit than C says; squared, not linear
                    overshoot = torch.where(far, torch.where(goal < 0, error, 0.0), torch.relu(error))
                    loss = loss + config.overshoot_weight * overshoot**2
                terms["distance"] = (weight * loss).mean()
            if slope_terms:
                (gradient,) = torch.autograd.grad(value.sum(), q, create_graph=True)
                slope = gradient.norm(dim=1)
                if config.eikonal_weight:
                    terms["eikonal"] = ((slope - 1.0) ** 2).mean()
                if config.slope_floor_weight:
                    terms["slope_floor"] = (torch.relu(config.slope_floor - slope) ** 2).mean()
            weights = {"sign": config.sign_weight, "distance": config.distance_weight,
                       "eikonal": config.eikonal_weight, "slope_floor": config.slope_floor_weight}  # fmt: skip
            loss = sum(weights[name] * term for name, term in terms.items())
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            for name, term in terms.items():
                totals[name] += term.item()
            bar.update()
        with torch.no_grad():
            accuracy = float(np.mean((network(x_test).numpy() > 0.0) == y_test))
        curve.append({"epoch": epoch, **{f"train_{k}": v / steps_per_epoch for k, v in totals.items()},
                      "test_accuracy": accuracy})  # fmt: skip
        bar.set_postfix(acc=f"{accuracy:.4f}")
    bar.close()
    return curve


def exported_model(spec: LimbSpec, oracle: PosePrior, config: TrainConfig, features, mlp,
              projection: np.ndarray | None) -> LimbModel:  # fmt: skip
    """The trained torch modules as a LimbModel (float64 arrays, the compiled features; the fixed arrays as
    drawn, not their float32 copies in the torch features)."""
    import torch

    linear = [m for m in mlp if isinstance(m, torch.nn.Linear)]

    def array(tensor):
        return None if tensor is None else tensor.detach().double().numpy().copy()

    parts = config.features.split("+")
    return LimbModel(
        spec, config.features, config.activation, tuple(m.weight.detach().double().numpy().T.copy() for m in linear),
        tuple(array(m.bias) for m in linear), {}, output=config.output, projection=projection,
        reference=oracle.frame_reference(spec) if uses_frame_reference(config.features) else None,
        frame_softening=config.frame_softening, bin_frame=oracle.bin_frame(spec) if "bins" in parts else None,
        bin_table=array(features.table), bin_table2=array(features.table2),
    )  # fmt: skip


def train_limb(spec: LimbSpec, oracle: PosePrior, config: TrainConfig, output: Path,
               left_networks: Path | None = None, progress: bool = True) -> LimbModel:  # fmt: skip
    """Draw, fit, measure and write the network of one limb; returns it loaded back.

    For a right limb, the left network in ``left_networks`` (if there, when training ends) is measured on the
    same test sets as its mirror image, for the model card."""
    config = dataclasses.replace(config, features=config.features or DEFAULT_FEATURES[spec.kind])
    if config.output not in OUTPUTS or config.features not in FEATURE_SETS:
        raise ValueError(f"unknown output {config.output!r} or features {config.features!r}")
    if config.bin_subdivision < 1:
        raise ValueError(f"bin_subdivision must be a positive number of knots per bin, got {config.bin_subdivision}")
    started = time.perf_counter()
    draws = _draws(oracle, spec, config, progress)
    features, mlp, curve = _fit(spec, oracle, draws, config, progress)
    model = exported_model(spec, oracle, config, features, mlp, draws.projection)
    record = {**{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()},
              "samples": len(draws.train.poses), "categories": len(spec.oracle_bones) + 1,
              "oracle_side_bones": list(spec.oracle_bones)}  # fmt: skip
    return write_network(spec, oracle, config, model, curve, draws.test, draws.uniform, output, started,
                         {"training": record}, left_networks)  # fmt: skip


def write_network(spec: LimbSpec, oracle: PosePrior, config: TrainConfig, model: LimbModel, curve: list[dict],
                  test: LabelledPoses, uniform: LabelledPoses, output: Path, started: float, records: dict,
                  left_networks: Path | None = None) -> LimbModel:  # fmt: skip
    """Calibrate a fitted network, measure it (classification on ``test`` and ``uniform``, and for a distance
    its gradient and margin survey with ``config``'s seed and sizes), write it with its card and learning curve
    into ``output``; returns it loaded back. ``records``: the card's sections of how it was made, the last of
    them this run's (its wall time and calibration shift go there)."""
    shift = 0.0
    if config.calibrate:  # on balanced draws of a stream of their own
        shift = calibrated_shift(model, balanced_poses(oracle, spec, config.test_per_category,
                                                       np.random.default_rng([config.seed, 1])))  # fmt: skip
        model = dataclasses.replace(model, biases=(*model.biases[:-1], model.biases[-1] + shift))
    output.mkdir(parents=True, exist_ok=True)
    with (output / f"{spec.name}.curve.csv").open("w", newline="") as file:
        # a refinement's epochs may have columns the training's had not (a term added since): left empty there
        writer = csv.DictWriter(file, fieldnames=list(dict.fromkeys(key for row in curve for key in row)), restval="")
        writer.writeheader()
        writer.writerows(curve)
    metrics = {"balanced_test": classification_metrics(model, test),
               "uniform_test": classification_metrics(model, uniform)}  # fmt: skip
    left = f"left_{spec.kind}"
    if spec.side == "right" and left_networks is not None and (left_networks / f"{left}.json").is_file():
        # The left network evaluated on this limb: features are canonical, so this is its mirror image.
        mirrored = dataclasses.replace(load_limb_model(left, left_networks), spec=spec)
        metrics["mirrored_left_network"] = {
            "balanced_test": classification_metrics(mirrored, test),
            "uniform_test": classification_metrics(mirrored, uniform),
        }
    # Fresh streams of their own for the measures of C as a distance, so they do not move any draw above.
    card: dict = {}
    if config.distance:
        norms = np.concatenate([np.linalg.norm(model.evaluate(q)[1], axis=1) for q in
                                (uniform.poses, test.poses)])  # fmt: skip
        bound = float(np.ceil(20.0 * np.percentile(norms, GRADIENT_BOUND_PERCENTILE)) / 20.0)  # up, to 0.05
        card = distance_survey(model, oracle, config) | {"gradient_bound": bound}
    this_run = list(records)[-1]
    card |= {
        **records,
        this_run: records[this_run] | {"wall_time_s": round(time.perf_counter() - started, 1), "output_shift": shift},
        "poseprior_sha256": poseprior_hashes(oracle.path),
        "metrics": metrics,
        "rationale": RATIONALE,
        "learning_curve": f"{spec.name}.curve.csv",
    }
    save_limb_model(
        output, spec, model.feature_set, model.activation, list(model.weights), list(model.biases), card,
        model.projection, model.reference, model.frame_softening, model.bin_frame, model.bin_table, model.bin_table2,
        model.output,
    )  # fmt: skip
    if not (output / RATIONALE).exists():
        shutil.copy2(SHIPPED_NETWORKS / RATIONALE, output / RATIONALE)
    return load_limb_model(spec.name, output)


def distance_survey(model: LimbModel, oracle: PosePrior, config: TrainConfig) -> dict:
    """The card's measures of C as a distance: its gradient and its margin survey (the safety margin, judged on
    the poses projection and IK hand back too), on fresh streams of their own so that they move no training
    draw."""
    measures = gradient_measures(model.evaluate, model.spec, np.random.default_rng([config.seed, 3]))
    handed_back = handed_back_poses(model, oracle, np.random.default_rng([config.seed, 5]), config.survey_projections,
                                    config.survey_ik_targets)  # fmt: skip
    survey = survey_margins(model.value, oracle, model.spec, np.random.default_rng([config.seed, 4]),
                            config.survey_uniform, config.survey_perturbed, config.survey_interior,
                            handed_back=handed_back)  # fmt: skip
    return {"gradient": measures, "safety_margin": survey.as_dict()}
