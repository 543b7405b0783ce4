"""Refinement with the simulator's pressed configurations (``human-limits-refine``), a layer above both.

Refinement (refinement.py) mines what projection and IK hand back; held at a margin, the simulator presses
a limb against the level set where those don't go, and there a leg's level set at 6 degrees was wrong
(docs/distance.md, "Refinement on what is handed back"). This module runs the random-torque experiment
(sim_experiments.constraint_satisfaction) at the margins refinement aims for, keeps the configurations it
pressed against them, and hands them to ``refinement.refine_limb``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .arguments import loss_weight, positive_count, positive_number
from .limbs import LIMBS, get_limb
from .model import SHIPPED_NETWORKS, LimbModel, ModelError
from .oracle import PosePrior, PosePriorError
from .refinement import RefineConfig, mined_margins, refinable, refine_limb
from .sim_experiments import constraint_satisfaction
from .training import TrainConfig

PRESSED_BAND_DEG = (-0.5, 2.0)  # a configuration is pressed against C = m if m + these bound its C


def pressed_configurations(model: LimbModel, margins: Sequence[float], seeds: Sequence[int], samples: int,
                           count: int, rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """(<= count, n_dof) configurations of random-torque runs held at each margin (radians), one run of
    ``samples`` sampled configurations per seed, whose C lies within PRESSED_BAND_DEG of that margin;
    ``count`` of them drawn at random."""
    low, high = np.radians(PRESSED_BAND_DEG)
    pressed = []
    for margin in margins:
        for seed in seeds:
            run = constraint_satisfaction(model, seed=seed, samples=samples, margin=margin, box_only=False)
            pressed.append(run.learned_poses[(run.learned >= margin + low) & (run.learned < margin + high)])
    found = np.concatenate(pressed)
    return found[rng.permutation(len(found))[:count]]


def refine_with_simulator(name: str, directory: Path, oracle: PosePrior, config: RefineConfig | None = None,
                          output: Path | None = None, progress: bool = True) -> LimbModel:  # fmt: skip
    """``refine_limb`` with the simulator's configurations pressed against the level sets of the margins
    refinement mines below the network's safety margin, and at it with ``config.press_at_margin``
    (``config``: RefineConfig() unless given)."""
    config = config or RefineConfig()
    model = refinable(name, directory)
    rng = np.random.default_rng([model.card["training"]["seed"], 8])  # a stream refinement does not use
    margins = mined_margins(model) if config.press_at_margin else mined_margins(model)[:-1]
    pressed = pressed_configurations(model, margins, config.pressed_seeds, config.pressed_samples,
                                     config.pressed_poses, rng)  # fmt: skip
    return refine_limb(name, directory, oracle, config, output, progress, pressed)


def command_line() -> argparse.ArgumentParser:
    """``human-limits-refine``'s options."""
    parser = argparse.ArgumentParser(
        description="Fine-tune trained distance networks on the poses they hand back (projection, IK, the "
        "simulator pressed against their level sets) with fresh balanced poses, and measure them again. "
        "Settings: refinement.RefineConfig; the seed: the card's."
    )
    parser.add_argument("--limb", default="all", help=f"limb name or 'all' ({', '.join(LIMBS)})")
    parser.add_argument("--output", type=Path, required=True,
                        help=f"directory of the networks, refined in place (required, so that no run refines the "
                             f"shipped networks, {SHIPPED_NETWORKS}, unless named)")  # fmt: skip
    parser.add_argument("--poseprior", type=Path, default=None, help="folder of Akhter & Black's tables")
    parser.add_argument("--eikonal-weight", type=loss_weight, default=None,
                        help="weight of the (|dC/dq| - 1)^2 term while refining (default: the training's)")
    parser.add_argument("--slope-floor-weight", type=loss_weight, default=None,
                        help=f"weight of the relu({TrainConfig().slope_floor:g} - |dC/dq|)^2 term while refining, "
                             f"which keeps C from going flat (default: the training's)")  # fmt: skip
    defaults = RefineConfig()
    parser.add_argument("--learning-rate", type=positive_number, default=defaults.learning_rate,
                        help=f"the one-cycle schedule's peak (default {defaults.learning_rate:g})")
    parser.add_argument("--per-category", type=positive_count, default=defaults.per_category,
                        help=f"fresh balanced poses per category beside the hard ones "
                             f"(default {defaults.per_category:,})")  # fmt: skip
    parser.add_argument("--press-at-margin", action="store_true",
                        help="press the simulator against the safety margin's level set too, not only the two "
                             "candidates below it: to hold the margin, not to lower it")  # fmt: skip
    parser.add_argument("--pressed-runs", type=positive_count, default=len(defaults.pressed_seeds),
                        help=f"random-torque runs per pressed level set, seeds from {defaults.pressed_seeds[0]} "
                             f"(default {len(defaults.pressed_seeds)})")  # fmt: skip
    parser.add_argument("--pressed-poses", type=positive_count, default=defaults.pressed_poses,
                        help=f"pressed configurations kept at random (default {defaults.pressed_poses:,})")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def refine_config(args: argparse.Namespace) -> RefineConfig:
    """The RefineConfig that ``command_line``'s parsed options ask for."""
    first = RefineConfig().pressed_seeds[0]
    return RefineConfig(eikonal_weight=args.eikonal_weight, slope_floor_weight=args.slope_floor_weight,
                        learning_rate=args.learning_rate,
                        per_category=args.per_category, press_at_margin=args.press_at_margin,
                        pressed_seeds=tuple(range(first, first + args.pressed_runs)),
                        pressed_poses=args.pressed_poses)  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = command_line().parse_args(argv)
    config = refine_config(args)
    try:
        oracle = PosePrior(args.poseprior)
        names = list(LIMBS) if args.limb == "all" else [get_limb(args.limb).name]
        for name in names:
            model = refine_with_simulator(name, args.output, oracle, config, progress=not args.no_progress)
            test = model.card["metrics"]["balanced_test"]
            print(f"{name}: refined; balanced accuracy {test['accuracy']:.4f}, safety margin "
                  f"{np.degrees(model.safety_margin or np.nan):.1f}°")  # fmt: skip
    except (PosePriorError, ModelError, ValueError) as error:
        print(f"human-limits-refine: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
