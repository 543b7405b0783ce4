"""How far from the limit (docs/distance.md): precision and recall of C >= m against the oracle per margin,
the shipped networks and the paper's own formulation side by side.

The paper's networks output a classifier's score, C = sigmoid(z) - 1/2, not a distance: for margins in
degrees they are judged by their first-order distance z / |dz/dq| (z: the logit), and where they hand poses
back (projection, IK, simulation) they keep the paper's own margin C >= 0.02, in its units. Shared here: that
distance, the margin each network's outputs are held at, and the networks compared per limb.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..handed_back import handed_back_poses
from ..margins import (
    BALL_DIRECTIONS,
    BALL_FRACTIONS,
    CONFIDENCE_Z,
    INTERIOR_RECALL,
    PERTURBATION_DEG,
    SAFE_PRECISION,
    survey_margins,
)
from ..model import SIGMOID, LimbModel
from .context import EvalContext, Section, every_limb
from .figures import LEARNED_COLOUR, ORACLE_COLOUR, PAPER_COLOUR, FigureWriter, limb_panels, percent, table

HANDED_BACK_KINDS = {  # handed_back.handed_back_poses' kinds, as the margins table heads them
    "projection_uniform_invalid": "projections of uniform oracle-invalid poses",
    "projection_perturbed_valid": "projections of perturbed-valid poses",
    "ik": "IK solutions, random targets",
}
PAPER_MARGIN = 0.02  # the paper's margin on its C = sigmoid(z) - 1/2 (its units, not radians)
NETWORKS = ("shipped", "paper")
NETWORK_LABELS = {"shipped": "shipped", "paper": "paper's formulation"}
NETWORK_COLOURS = {"shipped": LEARNED_COLOUR, "paper": PAPER_COLOUR}
NOT_AVAILABLE = "not available"


def compared(ctx: EvalContext, model: LimbModel) -> dict[str, LimbModel | None]:
    """The limb's networks side by side: the shipped one and the paper's (None where not available)."""
    return {"shipped": model, "paper": ctx.paper_models.get(model.name)}


def not_available(ctx: EvalContext) -> dict:
    return {"not_available": ctx.paper_note or "no paper network for this limb"}


def is_classifier(model: LimbModel) -> bool:
    return model.output == SIGMOID


def held_margin(model: LimbModel) -> float:
    """The margin a network's outputs are held at: its card's safety margin (radians), the paper's own 0.02 for
    a classifier without one, else 0."""
    if model.safety_margin is not None:
        return float(model.safety_margin)
    return PAPER_MARGIN if is_classifier(model) else 0.0


def margin_text(model: LimbModel) -> str:
    """The held margin as printed: degrees for a distance, C >= 0.02 in the paper's units."""
    margin = held_margin(model)
    if is_classifier(model) and model.safety_margin is None:
        return f"C ≥ {margin:g} (sigmoid − ½)"
    return f"C ≥ {np.degrees(margin):.1f}°"


def logit(model: LimbModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The network's output before its sigmoid, z (N,), and dz/dq (N, n_dof): exact, not read back from C,
    whose sigmoid saturates in float precision far from the boundary."""
    z, gradient = model._output(q, True)  # the model's own forward and backward pass, without the transform
    return z, gradient


def distance_and_gradient(model: LimbModel) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """q -> (the distance the network stands for, in radians; dC/dq of its own C).

    A distance network: C itself. A classifier: its first-order distance z / |dz/dq|, beside the gradient of
    its own C = sigmoid(z) - 1/2 (what the simulator and IK follow)."""
    if not is_classifier(model):
        return model.evaluate

    def evaluate(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z, z_gradient = logit(model, q)
        sigmoid = 0.5 * (1.0 + np.tanh(0.5 * z))
        distance = z / np.maximum(np.linalg.norm(z_gradient, axis=1), 1e-12)
        return distance, (sigmoid * (1.0 - sigmoid))[:, None] * z_gradient

    return evaluate


def distance_function(model: LimbModel) -> Callable[[np.ndarray], np.ndarray]:
    """q -> the distance the network stands for (radians): C, or a classifier's first-order distance."""
    if not is_classifier(model):
        return model.value
    evaluate = distance_and_gradient(model)
    return lambda q: evaluate(q)[0]


def judged_by(model: LimbModel) -> str:
    return "first-order distance z/|dz/dq|" if is_classifier(model) else "C"


# ---------------------------------------------------------------------------------------------------------
# Precision and recall against margin


def measure_margins(ctx: EvalContext, model: LimbModel) -> dict:
    spec, sizes = model.spec, ctx.sizes
    numbers: dict = {}
    for key, network in compared(ctx, model).items():
        if network is None:
            numbers[key] = not_available(ctx)
            continue
        # The same stream for both networks: the survey draws its poses without looking at C, so both are
        # judged on the same poses and the oracle's m-interior share is the same. The poses a distance network
        # hands back at a candidate are judged too, as the cards' rule does; the paper's hold its own margin.
        handed_back = None if is_classifier(network) else handed_back_poses(
            network, ctx.oracle, ctx.rng("handed_back", spec.name), sizes.margin_projections,
            sizes.margin_ik_targets, sizes.ik_restarts)  # fmt: skip
        survey = survey_margins(distance_function(network), ctx.oracle, spec, ctx.rng("margins", spec.name),
                                sizes.margin_uniform, sizes.margin_perturbed, sizes.margin_interior,
                                handed_back=handed_back)  # fmt: skip
        card = network.safety_margin
        numbers[key] = survey.as_dict() | {
            "judged_by": judged_by(network),
            "card_safety_margin_deg": None if card is None else float(np.degrees(card)),
        }
    return numbers


def _rows(numbers: dict) -> list[dict]:
    return numbers.get("candidates", [])


def _pair(results: dict, index: int, field: str, format_: Callable) -> str:
    """'shipped / paper' for one candidate row, "not available" where the paper network is absent."""
    cells = []
    for key in NETWORKS:
        rows = _rows(results[key])
        cells.append(format_(rows[index][field]) if rows else NOT_AVAILABLE)
    return " / ".join(cells)


def _margin_panels(axes, limb: str, numbers: dict) -> None:
    precision_axis, recall_axis = axes
    for key in NETWORKS:
        rows = _rows(numbers[key])
        if not rows:
            continue
        margins = [row["margin_deg"] for row in rows]
        colour, label = NETWORK_COLOURS[key], NETWORK_LABELS[key]
        for field, style, what in (("uniform_precision", "-", "uniform"), ("perturbed_precision", "--", "perturbed"),
                                   ("level_precision", ":", "at C = m")):  # fmt: skip
            values = [np.nan if row[field] is None else row[field] for row in rows]
            precision_axis.plot(margins, values, style, marker=".", color=colour, label=f"{label}, {what}")
        recall = [np.nan if row["interior_recall"] is None else row["interior_recall"] for row in rows]
        recall_axis.plot(margins, recall, "-", marker=".", color=colour, label=f"{label}: recall of the m-interior")
        margin = numbers[key]["safety_margin_deg"]
        for axis in axes:
            if margin is not None:
                axis.axvline(margin, color=colour, lw=0.8, ls=":")
    rows = next((_rows(numbers[key]) for key in NETWORKS if _rows(numbers[key])), [])
    share = [np.nan if row["interior_share"] is None else row["interior_share"] for row in rows]
    recall_axis.plot([row["margin_deg"] for row in rows], share, "-", marker=".", color=ORACLE_COLOUR,
                     label="oracle: m-interior share of valid poses")  # fmt: skip
    precision_axis.axhline(SAFE_PRECISION, color="k", lw=0.8)
    recall_axis.axhline(INTERIOR_RECALL, color="k", lw=0.8)
    plotted = [y for line in precision_axis.get_lines() for y in line.get_ydata() if np.isfinite(y)]
    precision_axis.set_ylim(np.floor(20.0 * min([0.95, *plotted])) / 20.0, 1.005)  # down to a multiple of 0.05
    recall_axis.set_ylim(0.0, 1.02)
    precision_axis.set_title(f"{limb}: precision of C ≥ m", fontsize=9)
    recall_axis.set_title(f"{limb}: m-interior", fontsize=9)
    recall_axis.set_xlabel("margin m (°)")
    precision_axis.legend(fontsize=6, loc="lower right")
    recall_axis.legend(fontsize=6, loc="lower left")


def render_margins(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results), rows=2, height=3.0, width=3.6)
    parts = []
    for column, (limb, numbers) in enumerate(results.items()):
        _margin_panels(axes[:, column], limb, numbers)
        shipped = numbers["shipped"]
        rows = [
            [
                f"{row['margin_deg']:g}°",
                _pair(numbers, i, "uniform_precision", percent),
                _pair(numbers, i, "uniform_selected", lambda n: f"{n:,}"),
                _pair(numbers, i, "perturbed_precision", percent),
                _pair(numbers, i, "perturbed_selected", lambda n: f"{n:,}"),
                _pair(numbers, i, "level_precision", percent),
                _pair(numbers, i, "level_selected", lambda n: f"{n:,}"),
                percent(row["interior_share"]),
                _pair(numbers, i, "interior_recall", percent),
            ]
            for i, row in enumerate(shipped["candidates"])
        ]
        summary = "; ".join(_survey_summary(key, numbers[key]) for key in NETWORKS)
        samples = shipped["samples"]
        parts.append(
            f"\n**{limb}** ({samples['uniform']:,} uniform poses, {samples['perturbed']:,} perturbed-valid poses, "
            f"{samples['interior_base']:,} oracle-valid poses probed for the m-interior; seed {ctx.seed}). "
            f"{summary}.\n\n"
            + table(
                [
                    "margin m",
                    "uniform precision (shipped / paper)",
                    "uniform selected",
                    "perturbed precision",
                    "perturbed selected",
                    "at C = m (m ≤ C < m + 0.5°)",
                    "at C = m selected",
                    "oracle m-interior share",
                    "recall of the m-interior",
                ],
                rows,
            )
            + _handed_back_table(shipped)
        )
    sizes = ctx.sizes
    caption = ctx.seed_note(
        f"Precision of C ≥ m against the oracle (top: {sizes.margin_uniform:,} box-uniform poses, solid; "
        f"{sizes.margin_perturbed:,} perturbed-valid poses, dashed; line at {percent(SAFE_PRECISION, 0)}) and the "
        f"m-interior (bottom: {sizes.margin_interior:,} oracle-valid poses, recall line at "
        f"{percent(INTERIOR_RECALL, 0)}); dotted verticals: each network's safety margin by this survey. Blue: "
        "shipped; grey: the paper's formulation, by its first-order distance z/|dz/dq|"
    )
    return (
        "Per candidate margin m, of the poses with C ≥ m, the share the oracle calls valid (precision): on "
        f"uniform poses of the box, and on oracle-valid poses moved by N(0, {PERTURBATION_DEG:g}°) per DOF "
        "(perturbed-valid: a limb moved around real poses). The oracle's m-interior are the oracle-valid poses "
        f"whose m-ball is oracle-valid ({BALL_DIRECTIONS} random directions at "
        f"{', '.join(f'{f:.2g}' for f in BALL_FRACTIONS)} of m); its share of valid poses is the oracle's own "
        "room, and the recall is the share of it with C ≥ m. The safety margin is the smallest m with both "
        f"precisions and that of the poses at C = m at least {percent(SAFE_PRECISION, 0)}, each by its lower "
        f"confidence bound ({CONFIDENCE_Z:g} standard errors, Wilson), and the recall at least "
        f"{percent(INTERIOR_RECALL, 0)} (`margins.survey_margins`, the rule the model cards record). "
        "For the shipped networks the rule also judges what projection and IK hand back at a candidate "
        f"({sizes.margin_projections:,} projections of uniform oracle-invalid and of perturbed-valid poses, "
        f"{sizes.margin_ik_targets:,} random IK targets, {sizes.ik_restarts} starts each), in the order it takes "
        f"the candidates, up to the first at which each kind is oracle-valid at least {percent(SAFE_PRECISION, 0)} "
        "by the same bound. The paper's networks output "
        "C = sigmoid(z) − ½, no distance: here they are judged by their first-order distance z/|dz/dq| (z: the "
        "logit) in its place. Both networks are judged on the same poses; a cell reads shipped / paper.\n"
        + "".join(parts)
        + "\n"
        + figures.save(figure, "margins", caption)
    )


def _handed_back_table(numbers: dict) -> str:
    """The shipped network's handed-back poses at the candidates the rule judged: oracle-valid share (lower
    confidence bound) of each kind."""
    judged = numbers.get("handed_back") or []
    if not judged:
        return ""
    rows = [
        [f"{row['margin_deg']:g}°"]
        + [f"{percent(row[kind]['oracle_valid'], 2)} ({percent(row[kind]['lower_bound'], 2)}) of {row[kind]['poses']:,}"
           for kind in HANDED_BACK_KINDS]
        + ["yes" if all(row[kind]["lower_bound"] >= SAFE_PRECISION for kind in HANDED_BACK_KINDS) else "no"]
        for row in judged
    ]  # fmt: skip
    heading = "What the shipped network hands back at the candidates the rule judged, oracle-valid (lower bound):"
    return f"\n{heading}\n\n" + table(["margin m", *HANDED_BACK_KINDS.values(), "passes"], rows)


def _degrees(value: float | None) -> str:
    return "none" if value is None else f"{value:g}°"


def _survey_summary(key: str, numbers: dict) -> str:
    if "candidates" not in numbers:
        return f"{NETWORK_LABELS[key]}: {NOT_AVAILABLE} ({numbers['not_available']})"
    return (
        f"{NETWORK_LABELS[key]} (judged by {numbers['judged_by']}): safety margin by this survey "
        f"{_degrees(numbers['safety_margin_deg'])}, in its card {_degrees(numbers['card_safety_margin_deg'])}"
        + ("" if numbers["meets_interior_recall"] or numbers["safety_margin_deg"] is None
           else " (precise there, but below the recall target of the m-interior)")
    )


MARGINS = Section(
    "margins",
    "How far from the limit: precision and recall against margin",
    True,
    every_limb,
    measure_margins,
    render_margins,
)
