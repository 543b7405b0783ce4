"""Train a limb network on oracle labels (Algorithm 1) and write it with its model card.

``human-limits-train --limb left_arm`` generates balanced data, trains an MLP
with torch on the CPU, measures it on a fresh balanced test set and on uniform
samples of the box, and writes ``<limb>.npz``, ``<limb>.json`` (the model card)
and ``<limb>.curve.csv`` (the learning curve) into the output directory.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .features import BIN_CHANNELS, FEATURE_SETS, FRAME_SOFTENING, FeatureMap, fourier_projection
from .limbs import LIMBS, LimbSpec, get_limb
from .model import SHIPPED_NETWORKS, LimbModel, ModelError, load_limb_model, save_limb_model
from .oracle import PosePrior, PosePriorError, poseprior_hashes
from .sampling import LabelledPoses, balanced_poses, boundary_poses, uniform_labelled

# Measured at 300k per category: the frames features gave the leg +0.4 points and the arm +0.1, not
# worth a frame that turns over where the upper arm points sideways, a common pose; the bins gave the
# arm +0.8 (96.1 -> 96.9 % before calibration).
DEFAULT_FEATURES = {"arm": "angles+directions+fourier+bins", "leg": "angles+directions+frames+fourier"}


@dataclass(frozen=True)
class TrainConfig:
    """What decides a training run; recorded in the model card."""

    per_category: int = 800_000
    epochs: int = 24
    batch_size: int = 2048
    learning_rate: float = 4e-3
    weight_decay: float = 0.0
    hidden: tuple[int, ...] = (128, 128, 128)
    activation: str = "tanh"
    features: str | None = None  # None: DEFAULT_FEATURES of the limb's kind
    fourier_features: int = 48
    fourier_scale: float = 3.0
    frame_softening: float = FRAME_SOFTENING
    bin_channels: int = BIN_CHANNELS
    balance_classes: bool = True  # weigh valid samples by n_invalid / n_valid in the loss
    boundary_samples: int = 0  # extra poses straddling the oracle's boundary (see sampling.boundary_poses)
    boundary_jitter_deg: float = 2.0
    seed: int = 0
    calibrate: bool = True  # shift the output bias to the most accurate threshold (calibrated_bias_shift)
    test_per_category: int = 50_000
    uniform_test: int = 200_000

    @classmethod
    def quick(cls, seed: int = 0) -> TrainConfig:
        """A small end-to-end run (CI): a few thousand samples, two epochs."""
        return cls(
            per_category=2_000, epochs=2, batch_size=256, test_per_category=2_000, uniform_test=10_000, seed=seed
        )


CALIBRATION_RECALL = 0.955  # the issue asks >= 95 % of each class; half a point of room for fresh data
CALIBRATION_SHIFTS = np.linspace(-2.0, 2.0, 801)  # logit units

RATIONALE = "RATIONALE.md"  # why the networks are built so, beside the cards (copied beside trained ones)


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


def calibrated_bias_shift(model: LimbModel, validation: LabelledPoses, min_recall: float = CALIBRATION_RECALL) -> float:
    """The shift of the output bias that maximises accuracy on a validation set, both recalls >= min_recall.

    The loss weighs the valid class up so that both recalls come out alike; this moves the threshold
    back to where the balanced data are classified best (0 if no shift keeps both recalls).
    """
    logit = model.logit(validation.poses, gradient=False)[0]
    valid = validation.valid
    best, best_accuracy = 0.0, -1.0
    for shift in CALIBRATION_SHIFTS:
        predicted = logit + shift > 0.0  # z > 0: C > 0
        recalls = (np.mean(predicted[valid]), np.mean(~predicted[~valid]))
        accuracy = float(np.mean(predicted == valid))
        if min(recalls) >= min_recall and accuracy > best_accuracy + 1e-12:
            best, best_accuracy = float(shift), accuracy
    return best


def _calibration_set(oracle: PosePrior, spec: LimbSpec, config: TrainConfig) -> LabelledPoses:
    """Balanced poses from a stream of their own, so calibration leaves every other draw of a run as it was."""
    return balanced_poses(oracle, spec, config.test_per_category, np.random.default_rng([config.seed, 1]))


def _bin_table_module(rows: int, channels: int):
    """The ``bins`` features in torch, as features._bin_features computes them: a trainable (rows, 2 rows,
    channels) table, read by quadratic B-splines at the bone's (azimuth, elevation), times cos^2(elevation)."""
    import torch

    class BinTable(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.table = torch.nn.Parameter(0.01 * torch.randn(rows, 2 * rows, channels))
            self.width = np.pi / rows

        @staticmethod
        def _spline(position):
            middle = torch.floor(position + 0.5)
            t = position - middle
            return torch.stack([0.5 * (0.5 - t) ** 2, 0.75 - t * t, 0.5 * (0.5 + t) ** 2], 1), middle.long()

        def forward(self, bone):
            """(N, channels) features of unit bone vectors (N, 3) in the oracle's frame."""
            radius = torch.hypot(bone[:, 0], bone[:, 1])
            azimuth, elevation = torch.atan2(bone[:, 1], bone[:, 0]), torch.atan2(bone[:, 2], radius)
            wa, ia = self._spline((azimuth + np.pi) / self.width - 0.5)
            we, ie = self._spline((elevation + 0.5 * np.pi) / self.width - 0.5)
            out = 0.0
            for e in range(3):
                row = torch.clamp(ie + e - 1, 0, rows - 1)
                for a in range(3):
                    out = out + (wa[:, a] * we[:, e])[:, None] * self.table[row, (ia + a - 1) % (2 * rows)]
            return out * (radius * radius)[:, None]

    return BinTable()


def _fit(
    spec: LimbSpec,
    train: LabelledPoses,
    test: LabelledPoses,
    config: TrainConfig,
    projection: np.ndarray | None,
    reference: np.ndarray | None,
    bin_frame: np.ndarray | None,
    bin_rows: int,
    progress: bool,
):
    """Adam on binary cross-entropy; returns layer arrays, the bins table (None without) and the learning
    curve rows. The fixed features are computed once; the bins table trains with the layers."""
    import torch
    from tqdm import tqdm

    torch.manual_seed(config.seed)

    fixed_features = config.features.removesuffix("+bins")
    feature_map = FeatureMap(spec, fixed_features, projection, reference, config.frame_softening)
    first_bone = FeatureMap(spec, "directions")

    def inputs(data: LabelledPoses):
        """float32 fixed features and, for the bins, the first bone in the oracle's frame (N, 3), computed in
        chunks into one array each, so millions of poses fit in memory."""
        out = np.empty((len(data.poses), feature_map.size), dtype=np.float32)
        bone = np.empty((len(data.poses), 3 if bin_frame is not None else 0), dtype=np.float32)
        for i in range(0, len(data.poses), 100_000):
            out[i : i + 100_000] = feature_map(data.poses[i : i + 100_000])[0]
            if bin_frame is not None:
                bone[i : i + 100_000] = first_bone(data.poses[i : i + 100_000])[0][:, :3] @ bin_frame.T
        return torch.from_numpy(out), torch.from_numpy(bone)

    (x, bone), (x_test, bone_test) = inputs(train), inputs(test)
    y = torch.tensor(train.valid, dtype=torch.float32)
    y_test = torch.tensor(test.valid, dtype=torch.float32)
    activation = {"tanh": torch.nn.Tanh}[config.activation]
    channels = config.bin_channels if bin_frame is not None else 0
    layers, width = [], x.shape[1] + channels
    for size in config.hidden:
        layers += [torch.nn.Linear(width, size), activation()]
        width = size
    net = torch.nn.Sequential(*layers, torch.nn.Linear(width, 1))
    parameters = list(net.parameters())
    if channels:
        bins = _bin_table_module(bin_rows, channels)
        parameters += list(bins.parameters())

        def forward(features, bones):
            return net(torch.cat([features, bins(bones)], 1))[:, 0]
    else:

        def forward(features, _bones):
            return net(features)[:, 0]

    steps_per_epoch = max(1, len(x) // config.batch_size)
    optimiser = torch.optim.AdamW(parameters, lr=config.learning_rate, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimiser, max_lr=config.learning_rate, total_steps=config.epochs * steps_per_epoch
    )
    # Weigh the valid class up to the invalid classes' count, so both recalls come out alike.
    balance = torch.tensor(float((~train.valid).sum()) / max(1, int(train.valid.sum())))
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=balance if config.balance_classes else None)
    generator = torch.Generator().manual_seed(config.seed)
    curve = []
    bar = tqdm(total=config.epochs * steps_per_epoch, desc=f"train {spec.name}", unit="batch", disable=not progress)
    for epoch in range(1, config.epochs + 1):
        order = torch.randperm(len(x), generator=generator)
        total = 0.0
        for step in range(steps_per_epoch):
            batch = order[step * config.batch_size : (step + 1) * config.batch_size]
            optimiser.zero_grad()
            loss = loss_fn(forward(x[batch], bone[batch]), y[batch])
            loss.backward()
            optimiser.step()
            schedule.step()
            total += loss.item()
            bar.update()
        with torch.no_grad():
            logits = forward(x_test, bone_test)
            test_loss = float(loss_fn(logits, y_test))
            test_accuracy = float(((logits > 0) == (y_test > 0.5)).float().mean())
        curve.append(
            {
                "epoch": epoch,
                "train_loss": total / steps_per_epoch,
                "test_loss": test_loss,
                "test_accuracy": test_accuracy,
            }
        )
        bar.set_postfix(loss=f"{test_loss:.4f}", acc=f"{test_accuracy:.4f}")
    bar.close()
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    weights = [m.weight.detach().double().numpy().T.copy() for m in linear]
    biases = [m.bias.detach().double().numpy().copy() for m in linear]
    table = bins.table.detach().double().numpy().copy() if channels else None
    return weights, biases, table, curve


@dataclass(frozen=True)
class _Draws:
    """Every random draw of a training run, in the order one seeded stream makes them."""

    train: LabelledPoses
    test: LabelledPoses  # fresh draws: never seen in training
    uniform: LabelledPoses
    projection: np.ndarray | None


def _draws(oracle: PosePrior, spec: LimbSpec, config: TrainConfig) -> _Draws:
    rng = np.random.default_rng(config.seed)
    train = balanced_poses(oracle, spec, config.per_category, rng)
    if config.boundary_samples:
        extra = boundary_poses(
            oracle, spec, train, config.boundary_samples, np.radians(config.boundary_jitter_deg), rng
        )
        train = LabelledPoses(
            np.concatenate([train.poses, extra.poses]), np.concatenate([train.categories, extra.categories])
        )
    test = balanced_poses(oracle, spec, config.test_per_category, rng)
    uniform = uniform_labelled(oracle, spec, config.uniform_test, rng)
    projection = (
        fourier_projection(spec, config.fourier_features, config.fourier_scale, rng)
        if "fourier" in config.features.split("+")
        else None
    )
    return _Draws(train, test, uniform, projection)


def train_limb(
    spec: LimbSpec,
    oracle: PosePrior,
    config: TrainConfig,
    output: Path,
    left_networks: Path | None = None,
    progress: bool = True,
) -> LimbModel:
    """Generate data, train, calibrate, measure and write the network of one limb; returns it loaded back.

    For a right limb, the left network in ``left_networks`` (if there, when training ends) is
    measured on the same test sets as its mirror image, for the model card.
    """
    config = dataclasses.replace(config, features=config.features or DEFAULT_FEATURES[spec.kind])
    started = time.perf_counter()
    draws = _draws(oracle, spec, config)
    parts = config.features.split("+")
    reference = oracle.frame_reference(spec) if "frames" in parts else None
    bin_frame = oracle.bin_frame(spec) if "bins" in parts else None
    bin_rows = round(180.0 / oracle.bin_deg)  # the oracle's elevation bins
    weights, biases, table, curve = _fit(
        spec, draws.train, draws.test, config, draws.projection, reference, bin_frame, bin_rows, progress
    )
    output.mkdir(parents=True, exist_ok=True)
    with (output / f"{spec.name}.curve.csv").open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(curve[0]))
        writer.writeheader()
        writer.writerows(curve)
    model = LimbModel(
        spec, config.features, config.activation, tuple(weights), tuple(biases), {}, draws.projection, reference,
        config.frame_softening, bin_frame, table,
    )  # fmt: skip
    return _finish(model, oracle, config, draws, output, left_networks, time.perf_counter() - started)


def calibrate_trained(name: str, directory: Path, oracle: PosePrior, left_networks: Path | None = None) -> LimbModel:
    """Calibrate a network trained with ``calibrate`` off, as if the run had calibrated it.

    The run's draws are replayed from its card's settings (checked against the stored Fourier projection),
    so the card's metrics are measured on the same test sets a calibrating run would have used.
    """
    model = load_limb_model(name, directory)
    recorded = model.card["training"]
    config = TrainConfig(
        **{
            field.name: (tuple(recorded[field.name]) if field.name == "hidden" else recorded[field.name])
            for field in dataclasses.fields(TrainConfig)
            if field.name in recorded
        }
        | {"calibrate": True}
    )
    if recorded.get("calibrate"):
        raise ValueError(f"{name}: already calibrated (output bias shift {recorded['output_bias_shift']})")
    draws = _draws(oracle, model.spec, config)
    if draws.projection is not None and not np.array_equal(draws.projection, model.projection):
        raise ValueError(f"{name}: replaying the card's settings does not give its Fourier projection")
    return _finish(model, oracle, config, draws, directory, left_networks, recorded["wall_time_s"])


def _finish(
    model: LimbModel,
    oracle: PosePrior,
    config: TrainConfig,
    draws: _Draws,
    output: Path,
    left_networks: Path | None,
    elapsed: float,
) -> LimbModel:
    """Calibrate (if configured), measure on the test sets, write the network and its card."""
    spec, shift = model.spec, 0.0
    if config.calibrate:
        shift = calibrated_bias_shift(model, _calibration_set(oracle, spec, config))
        biases = (*model.biases[:-1], model.biases[-1] + shift)
        model = dataclasses.replace(model, biases=biases)
    metrics = {
        "balanced_test": classification_metrics(model, draws.test),
        "uniform_test": classification_metrics(model, draws.uniform),
    }
    left = f"left_{spec.kind}"
    if spec.side == "right" and left_networks is not None and (left_networks / f"{left}.json").is_file():
        # The left network evaluated on this limb: features are canonical, so this is its mirror image.
        mirrored = dataclasses.replace(load_limb_model(left, left_networks), spec=spec)
        metrics["mirrored_left_network"] = {
            "balanced_test": classification_metrics(mirrored, draws.test),
            "uniform_test": classification_metrics(mirrored, draws.uniform),
        }
    card = {
        "training": {
            **{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()},
            "samples": len(draws.train.poses),
            "categories": len(spec.oracle_bones) + 1,
            "oracle_side_bones": list(spec.oracle_bones),
            "wall_time_s": round(elapsed, 1),
            "output_bias_shift": shift,
        },
        "poseprior_sha256": poseprior_hashes(oracle.path),
        "metrics": metrics,
        "rationale": RATIONALE,
        "learning_curve": f"{spec.name}.curve.csv",
    }
    save_limb_model(
        output, spec, model.feature_set, model.activation, list(model.weights), list(model.biases), card,
        model.projection, model.reference, model.frame_softening, model.bin_frame, model.bin_table,
    )  # fmt: skip
    if not (output / RATIONALE).exists():
        shutil.copy2(SHIPPED_NETWORKS / RATIONALE, output / RATIONALE)
    return load_limb_model(spec.name, output)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train the learned joint-limit network C(q) of one or all limbs.")
    parser.add_argument("--limb", default="all", help=f"limb name or 'all' ({', '.join(LIMBS)})")
    parser.add_argument("--output", type=Path, default=SHIPPED_NETWORKS, help="directory for networks and cards")
    parser.add_argument("--poseprior", type=Path, default=None, help="folder of Akhter & Black's tables")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--mirror-from", type=Path, help="where the left networks are, to measure them mirrored (default: --output)"
    )
    parser.add_argument("--quick", action="store_true", help="a small run: a few thousand samples, two epochs")
    parser.add_argument("--per-category", type=int, help="balanced samples per category (K)")
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--features", choices=FEATURE_SETS)
    parser.add_argument("--hidden", type=int, nargs="+", help="hidden layer widths")
    parser.add_argument("--fourier-features", type=int, help="number of random Fourier features")
    parser.add_argument("--fourier-scale", type=float, help="standard deviation of the Fourier projection")
    parser.add_argument("--frame-softening", type=float, help="soft normalisation of the frames features")
    parser.add_argument("--boundary-samples", type=int, help="extra poses straddling the boundary")
    parser.add_argument("--no-calibration", action="store_true", help="keep the output bias as trained")
    parser.add_argument(
        "--calibrate-trained", action="store_true",
        help="calibrate the networks in --output that were trained with --no-calibration, without retraining",
    )  # fmt: skip
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    config = TrainConfig.quick(args.seed) if args.quick else TrainConfig(seed=args.seed)
    overrides = {
        "per_category": args.per_category,
        "epochs": args.epochs,
        "features": args.features,
        "hidden": tuple(args.hidden) if args.hidden else None,
        "fourier_features": args.fourier_features,
        "fourier_scale": args.fourier_scale,
        "boundary_samples": args.boundary_samples,
        "frame_softening": args.frame_softening,
        "calibrate": False if args.no_calibration else None,
    }
    config = TrainConfig(**(asdict(config) | {k: v for k, v in overrides.items() if v is not None}))
    try:
        oracle = PosePrior(args.poseprior)
        names = list(LIMBS) if args.limb == "all" else [get_limb(args.limb).name]
    except (PosePriorError, ValueError) as error:
        print(f"human-limits-train: {error}", file=sys.stderr)
        return 2
    left_networks = args.mirror_from or args.output
    for name in sorted(names, key=lambda n: not n.startswith("left")):  # left first, for the mirror check
        if args.calibrate_trained:
            try:
                model = calibrate_trained(name, args.output, oracle, left_networks)
            except (ValueError, ModelError) as error:
                print(f"human-limits-train: {error}", file=sys.stderr)
                return 2
        else:
            model = train_limb(get_limb(name), oracle, config, args.output, left_networks, not args.no_progress)
        test = model.card["metrics"]["balanced_test"]
        print(
            f"{name}: balanced accuracy {test['accuracy']:.4f} (recall valid {test['recall_valid']:.4f}, "
            f"invalid {test['recall_invalid']:.4f}), uniform accuracy "
            f"{model.card['metrics']['uniform_test']['accuracy']:.4f} -> {args.output / (name + '.npz')}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
