"""``human-limits-train``: train the limb networks (training.py) or, with ``--survey``, measure trained ones
again and rewrite their cards. The settings and their measured reasons: docs/distance.md and
networks/RATIONALE.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from .arguments import loss_weight, positive_count, positive_number, seed_value, writable_folder
from .features import FEATURE_SETS
from .limbs import LIMBS, get_limb
from .model import DISTANCE, SHIPPED_NETWORKS, LimbModel, ModelError, load_limb_model
from .oracle import PosePrior, PosePriorError
from .training import TrainConfig, distance_survey, train_limb

SURVEY_SIZES = ("survey_uniform", "survey_perturbed", "survey_interior")  # --survey-sizes
SURVEY_SETTINGS = ("seed", *SURVEY_SIZES, "survey_projections", "survey_ik_targets")


def resurvey(name: str, directory: Path, oracle: PosePrior, sizes: dict[str, int] | None = None) -> LimbModel:
    """Measure a trained network's card again (``--survey``), in place: the gradient and the margin survey with
    the seed and sizes its training used, so that unchanged code reproduces the card; ``sizes`` (TrainConfig's
    survey_* fields) replace the card's sizes, and the card records them."""
    model = load_limb_model(name, directory)
    if model.output != DISTANCE:
        raise ValueError(f"{name}: the network in {directory} is no distance; its margins mean nothing in degrees")
    path = directory / f"{name}.json"
    card = json.loads(path.read_text())
    settings = card.get("training", {})
    config = TrainConfig(**{key: settings[key] for key in SURVEY_SETTINGS if key in settings} | (sizes or {}))
    card |= distance_survey(model, oracle, config)
    if sizes:
        card["training"] = settings | sizes
    path.write_text(json.dumps(card, indent=2) + "\n")
    return load_limb_model(name, directory)


# What only a training uses: --survey refuses them rather than leave them unused.
TRAINING_ONLY = ("--seed", "--mirror-from", "--per-category", "--epochs", "--features", "--hidden",
                 "--fourier-features", "--fourier-scale", "--eikonal-weight", "--slope-floor-weight", "--random-rays",
                 "--bin-subdivision", "--overshoot-weight")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train the learned joint-limit network C(q) of one or all limbs.")
    parser.add_argument("--limb", default="all", help=f"limb name or 'all' ({', '.join(LIMBS)})")
    parser.add_argument("--output", type=Path, required=True,
                        help=f"directory for networks and cards (required, so that no run overwrites the shipped "
                             f"networks, {SHIPPED_NETWORKS}, unless named)")  # fmt: skip
    parser.add_argument("--poseprior", type=Path, default=None, help="folder of Akhter & Black's tables")
    parser.add_argument("--seed", type=seed_value, default=0)
    parser.add_argument(
        "--mirror-from", type=Path, help="where the left networks are, to measure them mirrored (default: --output)"
    )
    modes = parser.add_mutually_exclusive_group()
    modes.add_argument("--quick", action="store_true", help="a small run: a few thousand samples, two epochs")
    modes.add_argument("--paper", action="store_true", help="the paper's formulation (sigmoid classifier, 400k)")
    modes.add_argument("--survey", action="store_true",
                       help="train nothing: measure the networks in --output again (gradient, margin survey, "
                            "safety margin) and rewrite their cards")  # fmt: skip
    parser.add_argument("--per-category", type=positive_count, help="balanced samples per category (K)")
    parser.add_argument("--epochs", type=positive_count)
    parser.add_argument("--features", choices=FEATURE_SETS)
    parser.add_argument("--hidden", type=positive_count, nargs="+", help="hidden layer widths")
    parser.add_argument("--fourier-features", type=positive_count,
                        help="number of random Fourier features (the feature set says whether there are any)")
    parser.add_argument("--fourier-scale", type=positive_number, help="standard deviation of the Fourier projection")
    parser.add_argument("--eikonal-weight", type=loss_weight, help="weight of the (|dC/dq| - 1)^2 term")
    parser.add_argument("--slope-floor-weight", type=loss_weight,
                        help=f"weight of the relu({TrainConfig().slope_floor:g} - |dC/dq|)^2 term")  # fmt: skip
    parser.add_argument("--random-rays", type=positive_count, help="random directions of the distance search")
    parser.add_argument("--bin-subdivision", type=positive_count, help="bin-table knots per oracle bin and axis")
    parser.add_argument("--overshoot-weight", type=loss_weight,
                        help="weight of the squared penalty on C above the oracle's distance")  # fmt: skip
    parser.add_argument("--survey-sizes", type=positive_count, nargs=3, metavar=("UNIFORM", "PERTURBED", "INTERIOR"),
                        help="the margin survey's poses (margins.survey_margins); with --survey they replace "
                             "the card's")  # fmt: skip
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    given = [option for option in TRAINING_ONLY
             if getattr(args, option[2:].replace("-", "_")) != parser.get_default(option[2:].replace("-", "_"))]
    if args.survey and given:
        parser.error(f"--survey trains nothing: {', '.join(given)} would not be used")
    try:
        oracle = PosePrior(args.poseprior)
        names = list(LIMBS) if args.limb == "all" else [get_limb(args.limb).name]
        if not args.survey:  # a survey rewrites the cards of networks already there
            writable_folder(args.output)
    except (PosePriorError, ValueError) as error:
        print(f"human-limits-train: {error}", file=sys.stderr)
        return 2
    overrides = {
        "per_category": args.per_category,
        "epochs": args.epochs,
        "features": args.features,
        "hidden": tuple(args.hidden) if args.hidden else None,
        "fourier_features": args.fourier_features,
        "fourier_scale": args.fourier_scale,
        "eikonal_weight": args.eikonal_weight,
        "slope_floor_weight": args.slope_floor_weight,
        "random_rays": args.random_rays,
        "overshoot_weight": args.overshoot_weight,
        "bin_subdivision": args.bin_subdivision,
    }
    sizes = {} if args.survey_sizes is None else dict(zip(SURVEY_SIZES, args.survey_sizes, strict=True))
    overrides |= sizes
    if args.survey:
        for name in names:
            try:
                margin = resurvey(name, args.output, oracle, sizes).safety_margin
            except (ModelError, ValueError) as error:
                print(f"human-limits-train: {error}", file=sys.stderr)
                return 2
            print(f"{name}: safety margin {'none' if margin is None else f'{np.degrees(margin):.1f}°'}")
        return 0
    left_networks = args.mirror_from or args.output
    for name in sorted(names, key=lambda n: not n.startswith("left")):  # left first, for the mirror check
        spec = get_limb(name)
        base = TrainConfig.quick(args.seed) if args.quick else TrainConfig.paper(spec, args.seed) if args.paper \
            else TrainConfig(seed=args.seed)  # fmt: skip
        config = dataclasses.replace(base, **{k: v for k, v in overrides.items() if v is not None})
        model = train_limb(spec, oracle, config, args.output, left_networks, not args.no_progress)
        test = model.card["metrics"]["balanced_test"]
        margin = model.safety_margin
        print(
            f"{name}: balanced accuracy {test['accuracy']:.4f} (recall valid {test['recall_valid']:.4f}, "
            f"invalid {test['recall_invalid']:.4f}), safety margin "
            f"{'none' if margin is None else f'{margin:.4f} rad ({np.degrees(margin):.1f}°)'} "
            f"-> {args.output / (name + '.npz')}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
