"""The learned limits at work (the paper's Evaluation): random-torque simulation and inverse kinematics,
each with the learned constraint held at the limb's safety margin and with the box limits only.

C is in radians of distance to the limit (docs/distance.md); the page prints degrees. The runs are cached
in the context, so the oracle's verdict on them (verdicts.py) reuses them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..ik import TARGET_BALL, IKSolution, random_targets, reach, solve_ik
from ..kinematics import forward_kinematics
from ..limbs import LimbSpec
from ..model import LimbModel
from ..sampling import oracle_valid
from .context import EvalContext, Section, every_limb, sim_experiments
from .distance import held_margin, margin_text
from .figures import BOX_COLOUR, LEARNED_COLOUR, FigureWriter, angle, limb_panels, percent, table

if TYPE_CHECKING:
    from ..sim_experiments import Satisfaction  # imports DART, which the report needs only where it simulates

C_BIN_EDGES_DEG = np.linspace(-30.0, 30.0, 61)  # C in degrees, bins of 1°; beyond ±30° in the end bins
SAMPLE_EVERY = 5  # simulation steps between sampled configurations
REACHED = 0.01  # m: a target counts as reached within this distance
# A target behind the body that poses inside the box reach but no valid one does (no oracle-valid pose among
# 400,000 uniform samples came within 12 cm of either), in the left limb's frame (m; x towards the right arm,
# y up, z backwards); right limbs use the mirror image x -> -x. The report measures that distance again.
UNREACHABLE_TARGET = {
    "arm": ("wrist behind the back", (0.30, 0.0, 0.25)),
    "leg": ("heel behind, above the hip", (0.0, 0.3, 0.5)),
}
MODES = (("learned", True), ("box_only", False))  # (key, the learned constraint enforced)
MODE_LABELS = {"learned": "learned constraint", "box_only": "box limits only"}


def value_summary(values: np.ndarray, margin: float) -> dict:
    """The distribution of C (radians): shares at or below 0 and below the margin, extremes and percentiles in
    degrees, and the histogram counts on C_BIN_EDGES_DEG."""
    degrees = np.degrees(values)
    low, high = C_BIN_EDGES_DEG[[0, -1]]
    return {
        "fraction_invalid": float(np.mean(values <= 0.0)),
        "fraction_below_margin": float(np.mean(values < margin)),
        "min_deg": float(degrees.min()),
        "percentile_1_deg": float(np.percentile(degrees, 1)),
        "median_deg": float(np.median(degrees)),
        "histogram": np.histogram(np.clip(degrees, low, high), C_BIN_EDGES_DEG)[0],
    }


def _histogram_panel(axis, numbers: dict, title: str, counted: str) -> None:
    for key, colour in (("box_only", BOX_COLOUR), ("learned", LEARNED_COLOUR)):
        axis.stairs(numbers[key]["histogram"], C_BIN_EDGES_DEG, fill=True, alpha=0.6, color=colour,
                    label=MODE_LABELS[key])  # fmt: skip
    axis.axvline(0.0, color="k", lw=0.8)
    margin = numbers["margin_deg"]
    axis.axvline(margin, color="tab:red", lw=0.9, ls="--", label=f"margin m = {margin:.1f}°")
    axis.set_yscale("log")
    axis.set_xlabel("C(q) (°)")
    axis.set_ylabel(counted)
    axis.set_title(title, fontsize=9)
    axis.legend(fontsize=7, loc="upper center")


# ---------------------------------------------------------------------------------------------------------
# Simulation


def unlocking_numbers(experiments, model: LimbModel) -> dict:
    """The shoulder-unlocking run in degrees, or why it could not start (no valid elbow angle behind the back)."""
    from ..sim import SimulationDiverged

    try:
        unlocking = experiments.shoulder_unlocking(model)
    except (ValueError, SimulationDiverged) as error:  # no valid start pose for the network, or a divergence
        return {"not_run": " ".join(str(error).split())}
    runs = {"learned": unlocking.learned, "box_only": unlocking.box_only}
    return {"start_deg": np.degrees(unlocking.start)} | {
        key: {
            "shoulder_rotation_deg": np.degrees(run.shoulder_rotation),
            "max_elbow_deg": np.degrees(run.max_elbow),
            "min_value_deg": np.degrees(run.min_value),
            "final_value_deg": np.degrees(run.final_value),
        }
        for key, run in runs.items()
    }


def simulated(ctx: EvalContext, model: LimbModel, margin: float, box_only: bool = True, seed: int | None = None):
    """sim_experiments.constraint_satisfaction at the margin, run once per network, margin, mode set and seed
    (default: the report's)."""
    experiments, sizes = sim_experiments(), ctx.sizes
    seed = ctx.seed if seed is None else seed
    return ctx.cached(
        ("simulation", model.name, model.card["weights_sha256"], margin, box_only, seed),
        lambda: experiments.constraint_satisfaction(
            model, seed=seed, samples=sizes.simulated_configurations, sample_every=SAMPLE_EVERY,
            episode_steps=sizes.simulation_episode_steps, margin=margin, box_only=box_only,
        ),
    )  # fmt: skip


def by_seed(ctx: EvalContext, model: LimbModel, margin: float, first: Satisfaction) -> dict:
    """The learned limit's experiment ``first`` (the report's seed) repeated with seeds seed + 1, ... up to
    Sizes.simulation_seeds experiments: one experiment's share swings by a point or more with where its runs
    dwell (docs/simulator.md). The learned mode runs first in an experiment, so ``first`` holds its run."""
    seeds = [ctx.seed + k for k in range(ctx.sizes.simulation_seeds)]
    runs = [first] + [simulated(ctx, model, margin, box_only=False, seed=seed) for seed in seeds[1:]]
    shares = [float(np.mean(oracle_valid_in_box(ctx, model.spec, run.learned_poses))) for run in runs]
    return {"seeds": seeds, "fraction_oracle_valid": shares, "all_fraction_oracle_valid": float(np.mean(shares)),
            "min_deg": [float(np.degrees(run.learned.min())) for run in runs]}  # fmt: skip


def measure_simulation(ctx: EvalContext, model: LimbModel) -> dict:
    experiments = sim_experiments()
    margin = held_margin(model)
    result = simulated(ctx, model, margin)
    numbers: dict = {
        "samples": result.samples,
        "restarts": result.restarts,
        "margin_rad": margin,
        "margin_deg": np.degrees(margin),
        "margin_text": margin_text(model),
    }
    for key, values, poses in (("learned", result.learned, result.learned_poses),
                               ("box_only", result.box_only, result.box_only_poses)):  # fmt: skip
        numbers[key] = value_summary(values, margin) | {
            "fraction_oracle_valid": float(np.mean(oracle_valid_in_box(ctx, model.spec, poses)))
        }
    numbers["learned_by_seed"] = by_seed(ctx, model, margin, result)
    if model.spec.kind == "arm":
        numbers["shoulder_unlocking"] = unlocking_numbers(experiments, model)
    return numbers


def render_simulation(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results))
    rows, unlocking_rows = [], []
    for axis, (limb, numbers) in zip(axes[0], results.items(), strict=True):
        _histogram_panel(axis, numbers, f"{limb}: {numbers['samples']:,} configurations per mode", "configurations")
        learned, box, seeds = numbers["learned"], numbers["box_only"], numbers["learned_by_seed"]
        rows.append(
            [
                limb,
                f"{numbers['samples']:,}",
                numbers["margin_text"],
                f"{percent(learned['fraction_oracle_valid'], 2)} / {percent(box['fraction_oracle_valid'], 2)}",
                f"{percent(seeds['all_fraction_oracle_valid'], 2)} ({percent(min(seeds['fraction_oracle_valid']), 2)}"
                f"–{percent(max(seeds['fraction_oracle_valid']), 2)}); min C {angle(min(seeds['min_deg']), 2)}",
                percent(learned["fraction_below_margin"], 2),
                f"{percent(learned['fraction_invalid'], 2)} / {percent(box['fraction_invalid'], 2)}",
                f"{angle(learned['min_deg'], 2)} / {angle(box['min_deg'], 2)}",
                numbers["restarts"],
            ]
        )
        unlocking = numbers.get("shoulder_unlocking", {})
        if "not_run" in unlocking:
            unlocking_rows.append([limb, "not run", unlocking["not_run"], "", "", ""])
        elif unlocking:
            unlocking_rows += [
                [
                    limb,
                    MODE_LABELS[key],
                    angle(unlocking[key]["shoulder_rotation_deg"]),
                    angle(unlocking[key]["max_elbow_deg"]),
                    angle(unlocking[key]["min_value_deg"], 2),
                    angle(unlocking[key]["final_value_deg"], 2),
                ]
                for key, _ in MODES
            ]
    sizes = ctx.sizes
    last_seed = ctx.seed + sizes.simulation_seeds - 1
    caption = ctx.seed_note(
        f"C (°) over configurations sampled every {SAMPLE_EVERY} steps along random-torque runs "
        f"({sizes.simulated_configurations:,} per limb and mode, runs of {sizes.simulation_episode_steps:,} steps); "
        f"dashed: the margin m the learned constraint holds; beyond ±{C_BIN_EDGES_DEG[-1]:g}° in the end bins"
    )
    text = (
        "The DART limb simulator under random joint torques (the same torques and start poses in both modes), "
        "with the learned constraint enforced as an LCP row holding C ≥ m, the limb's safety margin (its model "
        "card), or with the box limits only, as in the paper's histogram of joint-limit violation. C is the "
        "network's own value at the sampled configurations, in degrees of distance to the limit (dashed: m); "
        "oracle-valid: the oracle's verdict on them. One experiment's share swings by a point or more with where "
        f"its runs dwell, so the learned limit's is repeated with seeds {ctx.seed}–{last_seed} "
        f"({sizes.simulation_seeds} experiments of {sizes.simulated_configurations:,} configurations): the share "
        "over all of them, the lowest and highest experiment's, and the lowest C in any.\n\n"
        + table(
            [
                "limb",
                "configurations",
                "margin m",
                "oracle-valid, learned / box only",
                f"oracle-valid, learned, seeds {ctx.seed}–{last_seed}: all (lowest–highest)",
                "C < m, learned",
                "C ≤ 0, learned / box only",
                "min C, learned / box only",
                "diverged runs restarted",
            ],
            rows,
        )
        + "\n"
        + figures.save(figure, "simulation", caption)
    )
    if unlocking_rows:
        text += (
            "\nShoulder unlocking, as in the paper: a constant elbow torque with the arm behind the back, the shoulder "
            "passive and gravity off. With the learned limit the upper arm should give way (rotate) so the elbow "
            "flexes on; with the box only it stays put and the elbow flexes into invalid poses.\n\n"
            + table(["limb", "mode", "shoulder rotation", "max elbow flexion", "min C", "final C"], unlocking_rows)
        )
    return text


SIMULATION = Section(
    "simulation",
    "Simulation: random torques, learned limits vs box limits",
    True,
    every_limb,
    measure_simulation,
    render_simulation,
)

# ---------------------------------------------------------------------------------------------------------
# Inverse kinematics


def oracle_valid_in_box(ctx: EvalContext, spec: LimbSpec, q: np.ndarray) -> np.ndarray:
    """(N,) inside the box and valid by the oracle: the verdict on a pose the package hands back."""
    return spec.in_box(q) & oracle_valid(ctx.oracle, spec, q)


def ik_targets(ctx: EvalContext, spec: LimbSpec) -> np.ndarray:
    """The report's random IK targets of one limb (the same for every network and mode)."""
    return random_targets(spec, ctx.sizes.ik_targets, ctx.rng("ik", spec.name))


def ik_solved(ctx: EvalContext, model: LimbModel, enforce: bool, margin: float) -> IKSolution:
    """solve_ik for the random targets, run once per network, mode and margin."""
    return ctx.cached(
        ("ik", model.name, model.card["weights_sha256"], enforce, margin),
        lambda: solve_ik(model, ik_targets(ctx, model.spec), enforce_limits=enforce, margin=margin,
                         restarts=ctx.sizes.ik_restarts),
    )  # fmt: skip


def closest_valid_reach(ctx: EvalContext, spec: LimbSpec, target: np.ndarray) -> float:
    """How close the oracle's valid poses among the uniform samples bring the end effector to a target (m)."""
    uniform = ctx.uniform(spec)
    points, _ = ctx.models[spec.name].end_point(uniform.poses[uniform.valid], jacobian=False)
    return float(np.linalg.norm(points - target, axis=1).min())


def measure_ik(ctx: EvalContext, model: LimbModel) -> dict:
    spec, restarts, margin = model.spec, ctx.sizes.ik_restarts, held_margin(model)
    label, target = UNREACHABLE_TARGET[spec.kind]
    target = np.array(target) * np.array([spec.mirror_signs[0], 1.0, 1.0])  # x -> -x on the right
    numbers: dict = {
        "targets": ctx.sizes.ik_targets,
        "restarts": restarts,
        "margin_rad": margin,
        "margin_deg": np.degrees(margin),
        "margin_text": margin_text(model),
        "reach_m": reach(spec),
        "unreachable": {"label": label, "target_m": target, "closest_valid_m": closest_valid_reach(ctx, spec, target)},
    }
    for key, enforce in MODES:
        solved = ik_solved(ctx, model, enforce, margin)
        numbers[key] = value_summary(solved.value, margin) | {
            "fraction_valid": float(np.mean(solved.valid)),  # inside the box with C > 0
            "fraction_at_margin": float(np.mean(solved.value >= margin)),
            "fraction_oracle_valid": float(np.mean(oracle_valid_in_box(ctx, spec, solved.positions))),
            "median_reach_error_m": float(np.median(solved.reach_error)),
            "fraction_reached": float(np.mean(solved.reach_error < REACHED)),
        }
        hard = solve_ik(model, target[None], enforce_limits=enforce, margin=margin, restarts=restarts)
        numbers["unreachable"][key] = {
            "pose_deg": np.degrees(hard.positions[0]),
            "reach_error_m": hard.reach_error[0],
            "value_deg": np.degrees(hard.value[0]),
            "valid": hard.valid[0],
            "oracle_valid": oracle_valid_in_box(ctx, spec, hard.positions)[0],
        }
    return numbers


def _limb_side_view(axis, spec: LimbSpec, case: dict) -> None:
    """The torso line and the limb's two solutions seen from the side (z backwards, y up), root at the origin."""
    spine = np.array([[0.0, 0.0, 0.0], [0.0, -0.4, 0.0]]) - spec.root  # neck to pelvis, in the limb frame
    axis.plot(spine[:, 2], spine[:, 1], color="0.6", lw=4, solid_capstyle="round", label="torso")
    for key, colour in (("learned", LEARNED_COLOUR), ("box_only", BOX_COLOUR)):
        solution = case[key]
        points, _ = forward_kinematics(spec, np.radians(np.array([solution["pose_deg"]])))
        error, value = 100 * solution["reach_error_m"], solution["value_deg"]
        label = f"{MODE_LABELS[key]}: off by {error:.1f} cm, C = {value:.1f}°"
        axis.plot(points[0, :, 2], points[0, :, 1], "o-", color=colour, lw=2, ms=3, label=label)
    target = case["target_m"]
    axis.plot(target[2], target[1], "r*", ms=12, label="target")
    axis.set_aspect("equal", adjustable="datalim")
    axis.set_xlabel("z (m, + behind)")
    axis.set_ylabel("y (m, up)")
    axis.set_title(f"{spec.name}: {case['label']}", fontsize=9)
    axis.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.22))


def render_ik(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results))
    hard_figure, hard_axes = limb_panels(len(results), height=4.2)
    rows, hard_rows = [], []
    for axis, hard_axis, (limb, numbers) in zip(axes[0], hard_axes[0], results.items(), strict=True):
        _histogram_panel(axis, numbers, f"{limb}: {numbers['targets']:,} IK solutions per mode", "IK solutions")
        learned, box = numbers["learned"], numbers["box_only"]
        rows.append(
            [
                limb,
                numbers["targets"],
                numbers["margin_text"],
                f"{percent(learned['fraction_at_margin'])} / {percent(learned['fraction_oracle_valid'])}",
                f"{percent(box['fraction_at_margin'])} / {percent(box['fraction_oracle_valid'])}",
                f"{100 * learned['median_reach_error_m']:.2f} / {100 * box['median_reach_error_m']:.2f}",
                f"{percent(learned['fraction_reached'])} / {percent(box['fraction_reached'])}",
            ]
        )
        case = numbers["unreachable"]
        _limb_side_view(hard_axis, ctx.models[limb].spec, case)
        target = ", ".join(f"{x:.2f}" for x in case["target_m"])
        hard_rows += [
            [
                limb,
                f"{case['label']} ({target})",
                MODE_LABELS[key],
                f"{100 * case[key]['reach_error_m']:.1f}",
                angle(case[key]["value_deg"], 2),
                yes_no(case[key]["valid"]),
                yes_no(case[key]["oracle_valid"]),
                f"{100 * case['closest_valid_m']:.1f}",
            ]
            for key, _ in MODES
        ]
    sizes = ctx.sizes
    caption = ctx.seed_note(
        f"C (°) over IK solutions for {sizes.ik_targets} random targets per limb (uniform in a ball of "
        f"{percent(TARGET_BALL, 0)} of the limb's reach), {sizes.ik_restarts} starts each; dashed: the margin m; "
        f"beyond ±{C_BIN_EDGES_DEG[-1]:g}° in the end bins"
    )
    hard_caption = ctx.seed_note(
        f"A target no valid pose reaches, side view: IK with the learned constraint (blue) and with the box limits "
        f"only (orange); one target per limb, {sizes.ik_restarts} starts each"
    )
    return (
        "Reaching the wrist (arm) or heel (leg) to random targets with `solve_ik`, with the learned limits as a "
        "hard constraint (C ≥ m, the limb's safety margin from its model card) or with the box limits only: the "
        "share of solutions with C ≥ m / the share the oracle calls valid. C in degrees of distance to the limit "
        f"(dashed: m). Reach error in cm; reached: within {100 * REACHED:.0f} cm.\n\n"
        + table(
            [
                "limb",
                "targets",
                "margin m",
                "learned: C ≥ m / oracle-valid",
                "box only: C ≥ m / oracle-valid",
                "median reach error, learned / box only (cm)",
                "reached, learned / box only",
            ],
            rows,
        )
        + "\n"
        + figures.save(figure, "ik", caption)
        + "\nA target behind the body (as in the paper): with the constraint the limb should stay valid and fall "
        "short; without it, it reaches by an invalid pose. Targets in the limb frame (x, y, z in m; x towards the "
        "right arm, y up, z backwards; root at the shoulder/hip). The last column is the closest approach among the "
        f"oracle-valid poses of the {sizes.uniform_samples:,} uniform samples of the classification section: an "
        "upper bound on how far short the best valid pose falls.\n\n"
        + table(
            [
                "limb",
                "target",
                "mode",
                "reach error (cm)",
                "C",
                "valid (net)",
                "valid (oracle)",
                "closest oracle-valid pose (cm)",
            ],
            hard_rows,
        )
        + "\n"
        + figures.save(hard_figure, "ik_unreachable", hard_caption)
    )


def yes_no(flag: bool) -> str:
    return "yes" if flag else "no"


IK = Section("ik", "Inverse kinematics", True, every_limb, measure_ik, render_ik)
