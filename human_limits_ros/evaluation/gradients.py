"""Smoothness of C: the size of dC/dq over the box, and the exact gradient checked by finite differences.

The simulator's constraint impulse and the IK step both follow dC/dq, so it must be bounded and right.
"""

from __future__ import annotations

import numpy as np

from ..model import LimbModel
from .context import EvalContext, Section, every_limb
from .figures import BOX_COLOUR, LEARNED_COLOUR, FigureWriter, limb_panels, number, table

FD_STEP = 1e-3  # rad: the network runs in float32, so C carries ~1e-7 of round-off; smaller steps measure noise
NEAR_BOUNDARY = 0.05  # |C| below this: where the constraint is active
GRADIENT_FLOOR = 1e-2  # relative mismatch is taken where |dC/dq| is at least this
NORM_BIN_EDGES = np.logspace(-6, 2, 49)


def _norm_summary(norms: np.ndarray) -> dict:
    return {
        "poses": len(norms),
        "median": float(np.median(norms)),
        "percentile_90": float(np.percentile(norms, 90)),
        "percentile_99": float(np.percentile(norms, 99)),
        "max": float(norms.max()),
        "histogram": np.histogram(np.clip(norms, NORM_BIN_EDGES[0], NORM_BIN_EDGES[-1]), NORM_BIN_EDGES)[0],
    }


def finite_difference_mismatch(model: LimbModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|central difference − exact gradient| (N, n_dof) and the exact gradient, all steps in one batch."""
    n_dof = model.spec.n_dof
    steps = FD_STEP * np.eye(n_dof)
    shifted = np.concatenate([q[:, None] + steps, q[:, None] - steps], axis=1).reshape(-1, n_dof)
    values = model.value(shifted).reshape(len(q), 2, n_dof)
    central = (values[:, 0] - values[:, 1]) / (2.0 * FD_STEP)
    _, gradient = model.evaluate(q)
    return np.abs(central - gradient), gradient


def measure_smoothness(ctx: EvalContext, model: LimbModel) -> dict:
    spec = model.spec
    rng = ctx.rng("smoothness", spec.name)
    q = spec.sample_box(ctx.sizes.gradient_samples, rng)
    value, gradient = model.evaluate(q)
    norms = np.linalg.norm(gradient, axis=1)
    mismatch, exact = finite_difference_mismatch(model, q[: ctx.sizes.finite_difference_samples])
    exact_norm = np.linalg.norm(exact, axis=1)
    worst = np.unravel_index(np.argmax(mismatch), mismatch.shape)
    steep = exact_norm >= GRADIENT_FLOOR
    relative = np.linalg.norm(mismatch, axis=1)[steep] / exact_norm[steep]
    return {
        "box": _norm_summary(norms),
        "near_boundary": _norm_summary(norms[np.abs(value) < NEAR_BOUNDARY]),
        "finite_differences": {
            "poses": len(mismatch),
            "step_rad": FD_STEP,
            "worst_abs_mismatch": float(mismatch[worst]),
            "worst_dof": spec.dof_names[worst[1]],
            "gradient_at_worst": float(exact[worst]),
            "percentile_99_abs_mismatch": float(np.percentile(mismatch, 99)),
            "worst_relative_mismatch": float(relative.max()) if steep.any() else None,
            "median_relative_mismatch": float(np.median(relative)) if steep.any() else None,
        },
    }


def render_smoothness(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results))
    rows, fd_rows = [], []
    for axis, (limb, numbers) in zip(axes[0], results.items(), strict=True):
        for key, colour, label in (
            ("box", LEARNED_COLOUR, "uniform in the box"),
            ("near_boundary", BOX_COLOUR, f"|C| < {NEAR_BOUNDARY:g}"),
        ):
            counts = np.asarray(numbers[key]["histogram"], dtype=float)
            axis.stairs(counts / max(counts.sum(), 1.0), NORM_BIN_EDGES, color=colour, label=label, lw=1.5)
        axis.set_xscale("log")
        axis.set_xlabel("|dC/dq| (1/rad)")
        axis.set_ylabel("share of poses")
        axis.set_title(limb, fontsize=9)
        axis.legend(fontsize=7)
        for key, label in (("box", "box"), ("near_boundary", f"|C| < {NEAR_BOUNDARY:g}")):
            summary = numbers[key]
            rows.append(
                [
                    limb,
                    label,
                    f"{summary['poses']:,}",
                    number(summary["median"]),
                    number(summary["percentile_99"]),
                    number(summary["max"]),
                ]
            )
        fd = numbers["finite_differences"]
        fd_rows.append(
            [
                limb,
                f"{fd['poses']:,}",
                f"{fd['step_rad']:g}",
                number(fd["worst_abs_mismatch"], 2),
                f"{fd['worst_dof']} ({number(fd['gradient_at_worst'])})",
                number(fd["percentile_99_abs_mismatch"], 2),
                number(fd["median_relative_mismatch"], 2),
                number(fd["worst_relative_mismatch"], 2),
            ]
        )
    sizes = ctx.sizes
    caption = ctx.seed_note(
        f"Distribution of |dC/dq| over {sizes.gradient_samples:,} uniform poses of the box per limb"
    )
    return (
        "The norm of the exact gradient over uniform samples of the box, and where the constraint acts "
        f"(|C| < {NEAR_BOUNDARY:g}):\n\n"
        + table(["limb", "poses", "count", "median |dC/dq|", "99th percentile", "max"], rows)
        + "\nThe exact gradient against central finite differences of C (float32 network, so a step of "
        f"{FD_STEP:g} rad; relative mismatch |Δ|/|dC/dq| where |dC/dq| ≥ {GRADIENT_FLOOR:g}):\n\n"
        + table(
            [
                "limb",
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
        + "\n"
        + figures.save(figure, "smoothness", caption)
    )


SMOOTHNESS = Section("smoothness", "Smoothness of C", True, every_limb, measure_smoothness, render_smoothness)
