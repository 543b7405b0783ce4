"""How much of a distance C is: |dC/dq| over the box and near the limit, its self-consistency, and the exact
gradient checked by finite differences; the shipped networks and the paper's formulation side by side.

A distance has |dC/dq| = 1; the simulator's constraint impulse and the IK step both follow dC/dq, so it
must be bounded and right (docs/distance.md). The paper's C = sigmoid(z) - 1/2 is measured by its own
gradient, and "near the limit" and the self-consistency by its first-order distance z/|dz/dq|.
"""

from __future__ import annotations

import numpy as np

from ..margins import BAND, CONSISTENCY_FRACTIONS, NEAR, gradient_measures
from ..model import LimbModel
from .context import EvalContext, Section, every_limb
from .distance import (
    NETWORK_COLOURS,
    NETWORK_LABELS,
    NETWORKS,
    NOT_AVAILABLE,
    compared,
    distance_and_gradient,
    judged_by,
    not_available,
)
from .figures import FigureWriter, limb_panels, number, percent, table

FD_STEP = 1e-3  # rad: the network runs in float32, so C carries ~1e-7 of round-off; smaller steps measure noise
GRADIENT_FLOOR = 1e-2  # relative mismatch is taken where |dC/dq| is at least this
FLOOR = 0.3  # |dC/dq| at least this over the box (the target: 99 % of box poses)
CONSISTENCY_DIRECTIONS = 16
# Log-spaced bins of |dC/dq| (1/rad), six a decade, with the band's ends and the floor among the edges, so that
# the shares of gradient_measures can be read off the histograms exactly (the figure plots shares per decade).
NORM_BIN_EDGES = np.unique(np.concatenate([np.logspace(-8, 3, 67), [FLOOR, *BAND]]))


def finite_difference_mismatch(model: LimbModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|central difference − exact gradient| (N, n_dof) and the exact gradient, all steps in one batch."""
    n_dof = model.spec.n_dof
    steps = FD_STEP * np.eye(n_dof)
    shifted = np.concatenate([q[:, None] + steps, q[:, None] - steps], axis=1).reshape(-1, n_dof)
    values = model.value(shifted).reshape(len(q), 2, n_dof)
    central = (values[:, 0] - values[:, 1]) / (2.0 * FD_STEP)
    _, gradient = model.evaluate(q)
    return np.abs(central - gradient), gradient


def finite_difference_check(model: LimbModel, q: np.ndarray) -> dict:
    mismatch, exact = finite_difference_mismatch(model, q)
    exact_norm = np.linalg.norm(exact, axis=1)
    worst = np.unravel_index(np.argmax(mismatch), mismatch.shape)
    steep = exact_norm >= GRADIENT_FLOOR
    relative = np.linalg.norm(mismatch, axis=1)[steep] / exact_norm[steep]
    return {
        "poses": len(mismatch),
        "step_rad": FD_STEP,
        "worst_abs_mismatch": float(mismatch[worst]),
        "worst_dof": model.spec.dof_names[worst[1]],
        "gradient_at_worst": float(exact[worst]),
        "percentile_99_abs_mismatch": float(np.percentile(mismatch, 99)),
        "worst_relative_mismatch": float(relative.max()) if steep.any() else None,
        "median_relative_mismatch": float(np.median(relative)) if steep.any() else None,
    }


def histogram(norms: np.ndarray) -> np.ndarray:
    return np.histogram(np.clip(norms, NORM_BIN_EDGES[0], NORM_BIN_EDGES[-1]), NORM_BIN_EDGES)[0]


def network_measures(ctx: EvalContext, network: LimbModel) -> dict:
    """gradient_measures of one network, with the histograms of the very poses it measured."""
    spec, sizes = network.spec, ctx.sizes
    evaluate = distance_and_gradient(network)
    first: list[tuple[np.ndarray, np.ndarray]] = []

    def recording(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        value, gradient = evaluate(q)
        if not first:  # gradient_measures' first call: its box-uniform poses
            first.append((value, np.linalg.norm(gradient, axis=1)))
        return value, gradient

    # One stream for both networks: the uniform poses are the same.
    measures = gradient_measures(recording, spec, ctx.rng("smoothness", spec.name), sizes.gradient_samples,
                                 sizes.consistency_samples, CONSISTENCY_DIRECTIONS)  # fmt: skip
    value, norms = first[0]
    q = spec.sample_box(sizes.finite_difference_samples, ctx.rng("smoothness", spec.name, "finite differences"))
    return measures | {
        "judged_by": judged_by(network),
        "histogram_box": histogram(norms),
        "histogram_near": histogram(norms[np.abs(value) < NEAR]),
        "finite_differences": finite_difference_check(network, q),
    }


def measure_smoothness(ctx: EvalContext, model: LimbModel) -> dict:
    return {
        key: not_available(ctx) if network is None else network_measures(ctx, network)
        for key, network in compared(ctx, model).items()
    }


def _measure_rows(limb: str, numbers: dict) -> list[list[str]]:
    rows = []
    for key in NETWORKS:
        m = numbers[key]
        if "not_available" in m:
            rows.append([limb, NETWORK_LABELS[key], *[NOT_AVAILABLE] * 7])
            continue
        rows.append(
            [
                limb,
                NETWORK_LABELS[key],
                f"{m['samples']:,} / {m['near_samples']:,}",
                percent(m["near_in_band"]),
                percent(m["box_at_least_0.3"]),
                number(m["median"]),
                number(m["percentiles_1_5_50_95_99"][-1]),
                number(m["max"]),
                f"{percent(m['consistent'])} of {m['consistency_samples']:,}",
            ]
        )
    return rows


def _fd_rows(limb: str, numbers: dict) -> list[list[str]]:
    rows = []
    for key in NETWORKS:
        if "not_available" in numbers[key]:
            continue
        fd = numbers[key]["finite_differences"]
        rows.append(
            [
                limb,
                NETWORK_LABELS[key],
                f"{fd['poses']:,}",
                f"{fd['step_rad']:g}",
                number(fd["worst_abs_mismatch"], 2),
                f"{fd['worst_dof']} ({number(fd['gradient_at_worst'])})",
                number(fd["percentile_99_abs_mismatch"], 2),
                number(fd["median_relative_mismatch"], 2),
                number(fd["worst_relative_mismatch"], 2),
            ]
        )
    return rows


def render_smoothness(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results), rows=2, height=2.8, width=3.6)
    rows, fd_rows = [], []
    near_deg = np.degrees(NEAR)
    for column, (limb, numbers) in enumerate(results.items()):
        for row, (field, where) in enumerate((("histogram_box", "box-uniform"), ("histogram_near", "|C| < 15°"))):
            axis = axes[row, column]
            for key in NETWORKS:
                if "not_available" in numbers[key]:
                    continue
                counts = np.asarray(numbers[key][field], dtype=float)
                density = counts / max(counts.sum(), 1.0) / np.diff(np.log10(NORM_BIN_EDGES))
                axis.stairs(density, NORM_BIN_EDGES, color=NETWORK_COLOURS[key], lw=1.5,
                            label=f"{NETWORK_LABELS[key]} ({int(counts.sum()):,})")  # fmt: skip
            axis.axvspan(*BAND, color="tab:green", alpha=0.15, lw=0)
            axis.axvline(FLOOR, color="k", lw=0.6, ls=":")
            axis.set_xscale("log")
            axis.set_xlabel("|dC/dq| (1/rad)")
            axis.set_ylabel("share of poses per decade")
            axis.set_title(f"{limb}, {where}", fontsize=9)
            axis.legend(fontsize=6)
        rows += _measure_rows(limb, numbers)
        fd_rows += _fd_rows(limb, numbers)
    sizes = ctx.sizes
    caption = ctx.seed_note(
        f"|dC/dq| over {sizes.gradient_samples:,} box-uniform poses per limb (top) and those of them with "
        f"|C| < {near_deg:g}° (bottom; the paper's: first-order distance z/|dz/dq| below {near_deg:g}°; pose counts "
        f"in the legends); green: the band [{BAND[0]:g}, {BAND[1]:g}], dotted: {FLOOR:g}. Blue: shipped; grey: the "
        "paper's formulation, the gradient of its own C = sigmoid(z) − ½"
    )
    fractions = ", ".join(f"{f:g}" for f in CONSISTENCY_FRACTIONS)
    return (
        "A signed distance has |dC/dq| = 1. Per limb and network, on the same box-uniform poses: the share of "
        f"the poses near the limit (|C| < {near_deg:g}°) with |dC/dq| in [{BAND[0]:g}, {BAND[1]:g}], the share of "
        f"all with |dC/dq| ≥ {FLOOR:g}, the distribution of |dC/dq| (1/rad), and the self-consistency of C as a "
        f"distance: the share of poses with C = d > 0 whose 0.8 d-ball holds no C < 0 ({CONSISTENCY_DIRECTIONS} "
        f"random directions at {fractions} of d, inside the box; `margins.gradient_measures`). The paper's "
        "networks are measured by the gradient of their own C = sigmoid(z) − ½; near the limit and the "
        "self-consistency are judged by their first-order distance z/|dz/dq| (z: the logit).\n\n"
        + table(
            [
                "limb",
                "network",
                "poses / near the limit",
                f"near: |dC/dq| in [{BAND[0]:g}, {BAND[1]:g}]",
                f"box: |dC/dq| ≥ {FLOOR:g}",
                "median |dC/dq|",
                "99th percentile",
                "max",
                "self-consistent",
            ],
            rows,
        )
        + "\n"
        + figures.save(figure, "gradients", caption)
        + "\nThe exact gradient against central finite differences of C (float32 networks, so a step of "
        f"{FD_STEP:g} rad; relative mismatch |Δ|/|dC/dq| where |dC/dq| ≥ {GRADIENT_FLOOR:g}; box-uniform "
        f"poses, seed {ctx.seed}):\n\n"
        + table(
            [
                "limb",
                "network",
                "poses",
                "step (rad)",
                "worst |FD − exact|",
                "at DOF (exact value)",
                "99th percentile",
                "median relative",
                "worst relative",
            ],
            fd_rows,
        )
    )


SMOOTHNESS = Section(
    "smoothness",
    "How far from the limit: |dC/dq| and the exact gradient",
    True,
    every_limb,
    measure_smoothness,
    render_smoothness,
)
