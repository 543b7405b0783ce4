"""How well the networks reproduce the oracle: confusion matrices, learning curves, where the errors lie,
and whether a right limb needs its own network or can use the mirrored left one.
Where the networks err and why: docs/distance.md.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools

import numpy as np

from ..limbs import LimbSpec
from ..model import SHIPPED_NETWORKS, LimbModel
from ..sampling import oracle_categories
from ..training import classification_metrics
from .context import EvalContext, Section, every_limb
from .figures import ORACLE_COLOUR, FigureWriter, count, limb_panels, number, percent, table

# ---------------------------------------------------------------------------------------------------------
# Confusion matrices


def measure_classification(ctx: EvalContext, model: LimbModel) -> dict:
    spec = model.spec
    uniform = ctx.uniform(spec)
    shares = {f"D{c}": float(np.mean(uniform.categories == c)) for c in range(len(spec.oracle_bones) + 1)}
    return {
        "balanced_test": classification_metrics(model, ctx.balanced(spec)),
        "uniform_box": classification_metrics(model, uniform),
        "uniform_category_shares": shares,
    }


def _confusion_panel(axis, counts: list[list[int]], title: str) -> None:
    counts = np.asarray(counts, dtype=float)
    share = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1.0)
    axis.imshow(share, cmap="Blues", vmin=0.0, vmax=1.0)
    for (row, col), value in np.ndenumerate(counts):
        axis.text(
            col,
            row,
            f"{share[row, col]:.1%}\n{int(value):,}",
            ha="center",
            va="center",
            color="white" if share[row, col] > 0.5 else "black",
            fontsize=8,
        )
    axis.set_xticks([0, 1], ["pred. invalid", "pred. valid"], fontsize=8)
    axis.set_yticks([0, 1], ["invalid", "valid"], fontsize=8)
    axis.set_title(title, fontsize=9)


def render_classification(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    test_sets = (("balanced_test", "balanced test (Algorithm 1)"), ("uniform_box", "uniform in the box"))
    figure, axes = limb_panels(len(results), rows=2, height=2.8, width=3.0)
    for column, (limb, numbers) in enumerate(results.items()):
        for row, (key, label) in enumerate(test_sets):
            metrics = numbers[key]
            _confusion_panel(
                axes[row, column],
                metrics["confusion_matrix"]["counts"],
                f"{limb}, {label}\naccuracy {metrics['accuracy']:.2%}",
            )
    sizes = ctx.sizes
    caption = ctx.seed_note(
        f"Confusion matrices (rows: oracle's label, normalised per row). Balanced test: "
        f"{sizes.balanced_per_category:,} poses per category; uniform: {sizes.uniform_samples:,} poses"
    )
    rows = []
    for limb, numbers in results.items():
        balanced, uniform = numbers["balanced_test"], numbers["uniform_box"]
        rows.append(
            [
                limb,
                percent(balanced["accuracy"], 2),
                percent(balanced["recall_valid"], 2),
                percent(balanced["recall_invalid"], 2),
                percent(uniform["accuracy"], 2),
                percent(uniform["recall_valid"], 2),
                percent(uniform["recall_invalid"], 2),
            ]
        )
    header = [
        "limb",
        "balanced accuracy",
        "recall valid",
        "recall invalid",
        "uniform accuracy",
        "recall valid",
        "recall invalid",
    ]
    category_rows = [
        [
            limb,
            *(
                f"{percent(numbers['uniform_category_shares'][c])} / {percent(accuracy, 2)}"
                for c, accuracy in numbers["balanced_test"]["accuracy_per_category"].items()
            ),
        ]
        for limb, numbers in results.items()
    ]
    most = max(len(row) for row in category_rows)
    category_rows = [row + [""] * (most - len(row)) for row in category_rows]
    return (
        "C(q) ≥ 0 against the oracle's verdict, on a fresh balanced test set drawn as in Algorithm 1 (never seen "
        "in training) and on uniform samples of the training box (the unbalanced view a user meets).\n\n"
        + table(header, rows)
        + "\nPer category: share of uniform samples in the category / accuracy on the balanced test set "
        "(D0 valid; Dk: the k-th bone from the tip is the first invalid one from the root).\n\n"
        + table(["limb", *(f"D{c}" for c in range(most - 1))], category_rows)
        + "\n"
        + figures.save(figure, "confusion", caption)
    )


CLASSIFICATION = Section(
    "classification",
    "Classification against the oracle",
    True,
    every_limb,
    measure_classification,
    render_classification,
)

# ---------------------------------------------------------------------------------------------------------
# Learning curves


def measure_learning_curve(ctx: EvalContext, model: LimbModel) -> dict:
    folder = ctx.network_dir or SHIPPED_NETWORKS
    path = folder / model.card.get("learning_curve", f"{model.name}.curve.csv")
    training = model.card.get("training", {})
    settings = {key: training.get(key) for key in ("samples", "epochs", "seed", "features", "hidden")}
    if not path.is_file():
        return {"missing": f"{path.name} not found beside the network", "training": settings}
    with path.open(newline="") as file:
        rows = list(csv.DictReader(file))
    # The training terms as recorded: train_loss/test_loss (the paper's), or train_sign/train_distance/
    # train_eikonal (the distance's, docs/distance.md).
    losses = {key: [float(row[key]) for row in rows] for key in rows[0] if key not in ("epoch", "test_accuracy")}
    losses = {key: values for key, values in losses.items() if any(values)}  # a term the training did not use: 0
    return {"epoch": [int(row["epoch"]) for row in rows], "losses": losses,
            "test_accuracy": [float(row["test_accuracy"]) for row in rows], "training": settings}  # fmt: skip


def render_learning_curves(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results))
    rows = []
    for axis, (limb, curve) in zip(axes[0], results.items(), strict=True):
        settings = curve["training"]
        axis.set_title(f"{limb} ({count(settings['samples'])} samples)", fontsize=9)
        final = ["n/a"] * 2
        if "missing" in curve:
            axis.text(0.5, 0.5, curve["missing"], ha="center", va="center", transform=axis.transAxes, fontsize=8)
        else:
            losses = curve["losses"]
            for name, values in losses.items():
                axis.plot(curve["epoch"], values, label=name.replace("_", " "))
            axis.set_yscale("log")
            axis.set_xlabel("epoch")
            axis.set_ylabel("loss")  # the distance networks' is more than a cross-entropy (docs/distance.md)
            accuracy_axis = axis.twinx()
            accuracy_axis.plot(curve["epoch"], curve["test_accuracy"], color=ORACLE_COLOUR, label="test accuracy")
            accuracy_axis.set_ylabel("test accuracy", color=ORACLE_COLOUR)
            axis.legend(fontsize=7, loc="center right")
            final = [
                ", ".join(f"{name.replace('_', ' ')} {number(values[-1], 4)}" for name, values in losses.items()),
                percent(curve["test_accuracy"][-1], 2),
            ]
        rows.append([limb, count(settings["samples"]), settings["epochs"], *final, settings["seed"]])
    sizes = "; ".join(
        f"{limb} {count(curve['training']['samples'])} samples, training seed {curve['training']['seed']}"
        for limb, curve in results.items()
    )
    caption = f"Learning curves recorded in training (test: the training run's own balanced test set): {sizes}"
    return (
        "From the `<limb>.curve.csv` files beside the networks, written by `human-limits-train`.\n\n"
        + table(
            [
                "limb",
                "training samples",
                "epochs",
                "final loss terms",
                "final test accuracy",
                "training seed",
            ],
            rows,
        )
        + "\n"
        + figures.save(figure, "learning_curves", caption)
    )


LEARNING_CURVES = Section(
    "learning_curves", "Learning curves", True, every_limb, measure_learning_curve, render_learning_curves
)

# ---------------------------------------------------------------------------------------------------------
# Errors against the distance to the oracle's boundary

RADII_DEG = (0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 30.0)
BAND_SHARE = 0.95  # "95 % of the errors lie within X degrees of the boundary"


def boundary_distance(
    ctx: EvalContext, spec: LimbSpec, poses: np.ndarray, valid: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """(N,) smallest radius of RADII_DEG (degrees) at which a perturbation flips the oracle; inf beyond.

    Perturbations of each radius: one joint at a time either way (2 n_dof), plus random directions (Euclidean
    in joint space); clipped to the box, which keeps them within the radius. A flip found at radius r bounds
    the true distance from above."""
    distance = np.full(len(poses), np.inf)
    axes = np.concatenate([np.eye(spec.n_dof), -np.eye(spec.n_dof)])
    per_pose = len(axes) + ctx.sizes.boundary_directions
    for radius in RADII_DEG:
        active = np.flatnonzero(np.isinf(distance))
        if len(active) == 0:
            break
        random = rng.standard_normal((len(active), ctx.sizes.boundary_directions, spec.n_dof))
        random /= np.linalg.norm(random, axis=-1, keepdims=True)
        directions = np.concatenate([np.broadcast_to(axes, (len(active), *axes.shape)), random], axis=1)
        moved = spec.clip_to_box((poses[active, None] + np.radians(radius) * directions).reshape(-1, spec.n_dof))
        verdict = (oracle_categories(ctx.oracle, spec, moved) == 0).reshape(len(active), per_pose)
        flipped = np.any(verdict != valid[active, None], axis=1)
        distance[active[flipped]] = radius
    return distance


def measure_boundary(ctx: EvalContext, model: LimbModel) -> dict:
    spec = model.spec
    rng = ctx.rng("boundary", spec.name)
    test = ctx.balanced(spec)
    pick = rng.choice(len(test.poses), size=min(ctx.sizes.boundary_poses, len(test.poses)), replace=False)
    poses, valid = test.poses[pick], test.valid[pick]
    wrong = model.is_valid(poses) != valid
    distance = boundary_distance(ctx, spec, poses, valid, rng)
    edges = (0.0, *RADII_DEG)
    bins = [
        {
            "from_deg": low,
            "to_deg": high,
            "poses": int(np.sum(distance == high)),
            "errors": int(np.sum(wrong & (distance == high))),
        }
        for low, high in itertools.pairwise(edges)
    ]
    bins.append(
        {
            "from_deg": RADII_DEG[-1],
            "to_deg": None,
            "poses": int(np.sum(np.isinf(distance))),
            "errors": int(np.sum(wrong & np.isinf(distance))),
        }
    )
    for entry in bins:
        entry["error_rate"] = entry["errors"] / entry["poses"] if entry["poses"] else None
    errors_within = [float(np.mean(distance[wrong] <= r)) if wrong.any() else None for r in RADII_DEG]
    band = next((r for r, share in zip(RADII_DEG, errors_within, strict=True) if share and share >= BAND_SHARE), None)
    return {
        "poses": len(poses),
        "errors": int(wrong.sum()),
        "error_rate": float(wrong.mean()),
        "bins": bins,
        "radii_deg": list(RADII_DEG),
        "errors_within_radius": errors_within,
        "poses_within_radius": [float(np.mean(distance <= r)) for r in RADII_DEG],
        "band_deg": band,  # smallest radius holding BAND_SHARE of the errors; None: beyond the largest
        "poses_within_band": float(np.mean(distance <= band)) if band is not None else None,
    }


def band_text(band: float | None) -> str:
    """The error band as printed: a radius, or beyond the largest one tried."""
    return f"> {RADII_DEG[-1]:g}°" if band is None else f"{band:g}°"


def render_boundary(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results))
    rows = []
    edges = (0.0, *RADII_DEG)
    labels = [f"{low:g}–{high:g}" for low, high in itertools.pairwise(edges)] + [f">{RADII_DEG[-1]:g}"]
    for axis, (limb, numbers) in zip(axes[0], results.items(), strict=True):
        rates = [entry["error_rate"] or 0.0 for entry in numbers["bins"]]
        axis.bar(range(len(rates)), rates, color="tab:red", alpha=0.7, label="error rate in bin")
        axis.set_xticks(range(len(labels)), labels, rotation=60, fontsize=7)
        axis.set_xlabel("distance to the oracle's boundary (°)")
        axis.set_ylabel("error rate")
        axis.set_title(f"{limb}: {numbers['errors']} errors in {numbers['poses']:,}", fontsize=9)
        cumulative = axis.twinx()
        cumulative.plot(
            range(len(RADII_DEG)),
            [s or 0.0 for s in numbers["errors_within_radius"]],
            "k.-",
            label="share of errors within",
        )
        cumulative.set_ylim(0.0, 1.02)
        cumulative.set_ylabel("share of errors within")
        band = numbers["band_deg"]
        rows.append(
            [
                limb,
                count(numbers["poses"]),
                count(numbers["errors"]),
                percent(numbers["error_rate"], 2),
                band_text(band),
                percent(numbers["poses_within_band"]),
            ]
        )
    sizes = ctx.sizes
    caption = ctx.seed_note(
        f"Error rate against the estimated distance to the oracle's boundary; {sizes.boundary_poses:,} balanced "
        f"test poses per limb; per pose and radius, each joint alone either way and {sizes.boundary_directions} "
        "random perturbations"
    )
    return (
        "Each test pose's distance to the oracle's boundary is estimated as the smallest radius (of "
        f"{', '.join(f'{r:g}' for r in RADII_DEG)}°) at which a perturbation of that size flips the oracle's "
        f"verdict: each joint alone, either way, and {sizes.boundary_directions} random directions (Euclidean in "
        "joint space), clipped to the box. A flip bounds the distance from above, so the band is, if anything, "
        "narrower than shown. "
        f"The band is the smallest radius holding {BAND_SHARE:.0%} of the network's errors; the last column is "
        "the share of all test poses that lie that close to the boundary.\n\n"
        + table(
            [
                "limb",
                "test poses",
                "errors",
                "error rate",
                f"{BAND_SHARE:.0%} of errors within",
                "test poses that close",
            ],
            rows,
        )
        + "\n"
        + figures.save(figure, "boundary_errors", caption)
    )


BOUNDARY = Section("boundary_errors", "Where the network is wrong", True, every_limb, measure_boundary, render_boundary)

# ---------------------------------------------------------------------------------------------------------
# Right limbs: own network or the mirrored left one


def mirrored_left(ctx: EvalContext, spec: LimbSpec) -> LimbModel:
    """The left network of the same kind evaluated on this limb: features are canonical, so its mirror image."""
    return dataclasses.replace(ctx.models[f"left_{spec.kind}"], spec=spec)


def measure_mirroring(ctx: EvalContext, model: LimbModel) -> dict:
    spec = model.spec
    balanced, uniform = ctx.balanced(spec), ctx.uniform(spec)
    networks = {"dedicated": model, "mirrored_left": mirrored_left(ctx, spec)}
    numbers: dict = {
        name: {
            "balanced_test": classification_metrics(network, balanced),
            "uniform_box": classification_metrics(network, uniform),
        }
        for name, network in networks.items()
    }
    verdicts = [network.is_valid(uniform.poses) for network in networks.values()]
    numbers["agreement_uniform"] = float(np.mean(verdicts[0] == verdicts[1]))
    return numbers


def render_mirroring(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results), width=4.0)
    rows = []
    for axis, (limb, numbers) in zip(axes[0], results.items(), strict=True):
        keys = ("accuracy", "recall_valid", "recall_invalid")
        for offset, (network, colour) in enumerate((("dedicated", "tab:blue"), ("mirrored_left", "tab:purple"))):
            values = [numbers[network]["balanced_test"][key] for key in keys]
            axis.bar(np.arange(3) + 0.4 * offset - 0.2, values, 0.4, color=colour, label=network.replace("_", " "))
        axis.set_xticks(range(3), [key.replace("_", " ") for key in keys], fontsize=8)
        low = min(numbers[n]["balanced_test"][k] for n in ("dedicated", "mirrored_left") for k in keys)
        axis.set_ylim(max(0.0, low - 0.05), 1.0)
        axis.set_title(f"{limb}, balanced test", fontsize=9)
        axis.legend(fontsize=7)
        rows += [
            [
                limb,
                network.replace("_", " "),
                percent(numbers[network]["balanced_test"]["accuracy"], 2),
                percent(numbers[network]["uniform_box"]["accuracy"], 2),
                percent(numbers[network]["balanced_test"]["recall_valid"], 2),
                percent(numbers[network]["balanced_test"]["recall_invalid"], 2),
            ]
            for network in ("dedicated", "mirrored_left")
        ]
    agreement = [[limb, percent(numbers["agreement_uniform"], 2)] for limb, numbers in results.items()]
    sizes = ctx.sizes
    caption = ctx.seed_note(
        f"Right limbs, dedicated network vs mirrored left network, against the right-side oracle; "
        f"{sizes.balanced_per_category:,} balanced test poses per category"
    )
    return (
        "The oracle's tables were learned per side and are not exactly symmetric. The left network, evaluated on "
        "the right limb through the mirror (its features read canonical coordinates), is its mirror image; both "
        "are scored on the same fresh right-side test sets.\n\n"
        + table(["limb", "network", "balanced accuracy", "uniform accuracy", "recall valid", "recall invalid"], rows)
        + "\nShare of uniform poses on which the two networks agree:\n\n"
        + table(["limb", "agreement"], agreement)
        + "\n"
        + figures.save(figure, "mirroring", caption)
    )


MIRRORING = Section(
    "mirroring",
    "Right limbs: dedicated vs mirrored left networks",
    True,
    lambda spec: spec.side == "right",
    measure_mirroring,
    render_mirroring,
)
