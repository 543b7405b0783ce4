"""Pose-dependent joint ranges: how far the elbow/knee flexes depends on the shoulder/hip pose.

At the paper's two held poses per limb (simulated, and scanned on the network and on the oracle), and as a
map over a grid of shoulder/hip orientations, network beside oracle.
The paper's pose-dependent range: docs/distance.md; the maps: docs/report/report.md.
"""

from __future__ import annotations

import numpy as np

from ..limbs import FLEXION_DOF, LimbSpec
from ..model import LimbModel
from ..sampling import oracle_categories
from .context import EvalContext, Section, every_limb, sim_experiments
from .figures import ORACLE_COLOUR, PAPER_COLOUR, FigureWriter, angle, limb_panels, percent, plt, table

# The paper's figures of the pose-dependent range, by the held poses' labels in sim_experiments.RANGE_POSES.
PAPER_MAX_FLEXION_DEG = {
    "upper arm beside the torso": 180.0,
    "upper arm behind the torso": 35.0,
    "hip abducting": 125.0,
    "hip flexing": 165.0,
}
MAP_DOFS = (0, 1)  # shoulder/hip about z (adduction) and about x (extension); the other parent DOFs held at 0
DISAGREEMENT_DEG = 10.0  # a map cell where network and oracle differ by more than this is marked


def first_valid_run(valid: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Low and high end of the first contiguous valid run along the last axis (NaN where none is valid).

    The range a joint flexes through from its low end: starting where flexing first becomes valid, up to
    the first invalid angle after that."""
    index = np.arange(valid.shape[-1])
    first = np.argmax(valid, axis=-1)
    stops = ~valid & (index > first[..., None])
    last = np.where(stops.any(axis=-1), np.argmax(stops, axis=-1) - 1, valid.shape[-1] - 1)
    found = valid.any(axis=-1)
    return np.where(found, angles[first], np.nan), np.where(found, angles[last], np.nan)


def flexion_scan(spec: LimbSpec, held: np.ndarray, points: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses (..., points, n_dof) sweeping the flexion DOF over its box at each held pose (..., n_dof)."""
    angles = np.linspace(spec.lower[FLEXION_DOF], spec.upper[FLEXION_DOF], points)
    poses = np.repeat(held[..., None, :], points, axis=-2)
    poses[..., FLEXION_DOF] = angles
    return poses, angles


def verdicts(ctx: EvalContext, model: LimbModel, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(network valid, oracle valid) at poses (..., n_dof) inside the box: C > 0, and category 0."""
    flat = poses.reshape(-1, model.spec.n_dof)
    network = model.value(flat) > 0.0
    oracle = oracle_categories(ctx.oracle, model.spec, flat) == 0
    return network.reshape(poses.shape[:-1]), oracle.reshape(poses.shape[:-1])


def wrapped_degrees(radians: float) -> float:
    """An angle in degrees within [-180, 180): a full-circle DOF at 315° reads as -45°."""
    return float((np.degrees(radians) + 180.0) % 360.0 - 180.0)


# ---------------------------------------------------------------------------------------------------------
# The paper's held poses


def held_poses(experiments, spec: LimbSpec) -> dict[str, np.ndarray]:
    """The simulator's held parent poses, mirrored onto this limb, full-circle DOFs in [0, 2π)."""
    mirrored = {
        label: np.asarray(pose, dtype=float) * spec.mirror_signs
        for label, pose in experiments.RANGE_POSES[spec.kind].items()
    }
    return {label: np.where(spec.periodic, pose % (2.0 * np.pi), pose) for label, pose in mirrored.items()}


def simulated_runs(experiments, model: LimbModel) -> tuple[dict, str | None]:
    """The simulator's flexion runs by label, or none and the reason if the simulation diverged."""
    from ..sim import SimulationDiverged

    try:
        return {run.label: run for run in experiments.pose_dependent_range(model)}, None
    except SimulationDiverged as error:
        return {}, "the simulation diverged: " + " ".join(str(error).split())


def measure_pose_ranges(ctx: EvalContext, model: LimbModel) -> dict:
    spec = model.spec
    experiments = sim_experiments()
    runs, failure = simulated_runs(experiments, model)
    entries = []
    for label, pose in held_poses(experiments, spec).items():
        poses, angles = flexion_scan(spec, pose, ctx.sizes.range_scan_points)
        network, oracle = verdicts(ctx, model, poses)
        run = runs.get(label)
        entries.append(
            {
                "label": label,
                "held_pose_deg": {
                    spec.dof_names[dof]: wrapped_degrees(pose[dof]) for dof in range(spec.n_dof) if dof != FLEXION_DOF
                },
                "network_range_deg": np.degrees(first_valid_run(network, angles)),
                "oracle_range_deg": np.degrees(first_valid_run(oracle, angles)),
                "paper_max_deg": PAPER_MAX_FLEXION_DEG.get(label),
                "simulated_max_deg": None if run is None else np.degrees(run.simulated_max),
                "simulation_start_deg": None if run is None else np.degrees(run.start),
                "held_drift_deg": None if run is None else np.degrees(run.held_drift),
                "simulated_min_value": None if run is None else run.min_value,
                "network_largest_interval_deg": None if run is None else np.degrees(run.model_range),
                "network_largest_interval_at_max_deg": None if run is None else np.degrees(run.model_range_at_max),
            }
        )
    return {
        "flexion_dof": spec.dof_names[FLEXION_DOF],
        "scan_points": ctx.sizes.range_scan_points,
        "simulation_failure": failure,
        "poses": entries,
    }


def render_pose_ranges(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results), width=3.8)
    colours = {
        "simulator": "tab:blue",
        "network scan": "tab:purple",
        "oracle scan": ORACLE_COLOUR,
        "paper": PAPER_COLOUR,
    }
    rows = []
    for axis, (limb, numbers) in zip(axes[0], results.items(), strict=True):
        for position, entry in enumerate(numbers["poses"]):
            maxima = {
                "simulator": entry["simulated_max_deg"],
                "network scan": entry["network_range_deg"][1],
                "oracle scan": entry["oracle_range_deg"][1],
                "paper": entry["paper_max_deg"],
            }
            for offset, (label, value) in enumerate(maxima.items()):
                axis.bar(
                    position + 0.2 * offset - 0.3,
                    value or 0.0,
                    0.2,
                    color=colours[label],
                    label=label if position == 0 else None,
                )
            held = ", ".join(f"{name} {value:.0f}°" for name, value in entry["held_pose_deg"].items())
            rows.append(
                [
                    limb,
                    entry["label"],
                    held,
                    angle(entry["simulated_max_deg"]),
                    angle(entry["network_range_deg"][1]),
                    angle(entry["oracle_range_deg"][1]),
                    angle(entry["oracle_range_deg"][0]),
                    angle(entry["paper_max_deg"], 0),
                ]
            )
        axis.set_xticks(range(len(numbers["poses"])), [entry["label"] for entry in numbers["poses"]], fontsize=7)
        axis.set_ylabel(f"max {numbers['flexion_dof']} flexion (°)")
        axis.set_ylim(0.0, 190.0)
        axis.set_title(limb, fontsize=9)
        axis.legend(fontsize=6)
    points = ctx.sizes.range_scan_points
    caption = ctx.seed_note(
        f"Maximum elbow/knee flexion at two held shoulder/hip poses: simulated (DART, constant flexing torque, "
        f"parent joints held), scanned on the network and on the oracle ({points} angles over the box), and the "
        f"paper's figure; one run per pose, no random sampling"
    )
    return (
        "The parent joints are held (angles in the limb's own coordinates, degrees; the remaining DOFs at 0) and the "
        "elbow/knee flexes. The simulator drives it with a constant torque until the learned limit stops it. The "
        "scans give the first contiguous valid range from the low end of the box: where it starts and how far it "
        "goes (for the network C > 0, for the oracle all bones valid). A right limb holds the left limb's poses "
        "mirrored; the oracle's tables are not mirror-symmetric (\"Right limbs\" below), and n/a means that no "
        "flexion is valid at that held pose (the simulator then has no valid start).\n\n"
        + table(
            [
                "limb",
                "held pose",
                "parent joint angles",
                "simulator max",
                "network max",
                "oracle max",
                "oracle range starts at",
                "paper max",
            ],
            rows,
        )
        + "".join(
            f"\n{limb}: {numbers['simulation_failure']}\n"
            for limb, numbers in results.items()
            if numbers["simulation_failure"]
        )
        + "\n"
        + figures.save(figure, "pose_ranges", caption)
    )


POSE_RANGES = Section("pose_ranges", "Pose-dependent ranges", True, every_limb, measure_pose_ranges, render_pose_ranges)

# ---------------------------------------------------------------------------------------------------------
# Maps over shoulder/hip orientations


def measure_range_map(ctx: EvalContext, model: LimbModel) -> dict:
    spec = model.spec
    size = ctx.sizes.map_grid
    centres = -180.0 + (np.arange(size) + 0.5) * 360.0 / size
    rows, cols = np.meshgrid(centres, centres, indexing="ij")  # rows: MAP_DOFS[1], columns: MAP_DOFS[0]
    held = np.zeros((size, size, spec.n_dof))
    held[..., MAP_DOFS[0]] = np.radians(cols) % (2.0 * np.pi)
    held[..., MAP_DOFS[1]] = np.radians(rows) % (2.0 * np.pi)
    poses, angles = flexion_scan(spec, held, ctx.sizes.map_scan_points)
    network, oracle = verdicts(ctx, model, poses)
    network_max = np.degrees(first_valid_run(network, angles)[1])
    oracle_max = np.degrees(first_valid_run(oracle, angles)[1])
    both = ~np.isnan(network_max) & ~np.isnan(oracle_max)
    return {
        "x_dof": spec.dof_names[MAP_DOFS[0]],
        "y_dof": spec.dof_names[MAP_DOFS[1]],
        "held_deg": {name: 0.0 for dof, name in enumerate(spec.dof_names) if dof not in (*MAP_DOFS, FLEXION_DOF)},
        "cell_centres_deg": centres,
        "scan_points": len(angles),
        "tolerance_deg": DISAGREEMENT_DEG,
        "network_max_deg": network_max,
        "oracle_max_deg": oracle_max,
        "disagreeing_cells": float(np.mean(disagreement(network_max, oracle_max))),
        "cells_with_valid_flexion": {
            "network": float(np.mean(~np.isnan(network_max))),
            "oracle": float(np.mean(~np.isnan(oracle_max))),
        },
        "mean_abs_difference_deg": float(np.mean(np.abs(network_max[both] - oracle_max[both]))) if both.any() else None,
    }


def disagreement(network_max: np.ndarray, oracle_max: np.ndarray) -> np.ndarray:
    """Cells where the two maxima differ by more than DISAGREEMENT_DEG, or only one finds a valid flexion."""
    return (np.isnan(network_max) != np.isnan(oracle_max)) | (np.abs(network_max - oracle_max) > DISAGREEMENT_DEG)


def _map_grid(values: list) -> np.ndarray:
    return np.array([[np.nan if v is None else v for v in row] for row in values], dtype=float)


def render_range_map(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    rows, images = [], []
    for limb, numbers in results.items():
        network, oracle = _map_grid(numbers["network_max_deg"]), _map_grid(numbers["oracle_max_deg"])
        disagree = disagreement(network, oracle)
        extent = (-180.0, 180.0, -180.0, 180.0)
        figure, axes = plt.subplots(1, 3, figsize=(13.0, 4.8), layout="constrained")
        for axis, values, title in ((axes[0], network, "network"), (axes[1], oracle, "oracle")):
            image = axis.imshow(values, origin="lower", extent=extent, cmap="viridis", vmin=0.0, vmax=180.0)
            axis.set_title(f"{limb}: max flexion, {title}", fontsize=9)
        figure.colorbar(image, ax=axes[:2], label="max flexion (°); blank: never valid", shrink=0.85)
        difference = axes[2].imshow(
            network - oracle, origin="lower", extent=extent, cmap="RdBu_r", vmin=-90.0, vmax=90.0
        )
        figure.colorbar(difference, ax=axes[2], label="network − oracle (°)", shrink=0.85)
        centres = np.asarray(numbers["cell_centres_deg"])
        y, x = np.nonzero(disagree)
        axes[2].plot(centres[x], centres[y], "kx", ms=3, label=f"differ by > {DISAGREEMENT_DEG:g}°")
        axes[2].legend(fontsize=7, loc="upper right")
        axes[2].set_title(f"{limb}: difference", fontsize=9)
        for axis in axes:
            axis.set_xlabel(f"{numbers['x_dof']} (°)")
            axis.set_ylabel(f"{numbers['y_dof']} (°)")
        held = ", ".join(f"{name} = {value:g}°" for name, value in numbers["held_deg"].items())
        size = len(centres)
        caption = ctx.seed_note(
            f"{limb}: maximum flexion (first valid run from the low end) over a {size}×{size} grid of "
            f"{numbers['x_dof']} × {numbers['y_dof']} ({held}), {numbers['scan_points']} flexion angles per cell; "
            "a grid, no random sampling"
        )
        images.append(figures.save(figure, f"range_map_{limb}", caption))
        rows.append(
            [
                limb,
                f"{size}×{size}",
                held,
                percent(numbers["cells_with_valid_flexion"]["network"]),
                percent(numbers["cells_with_valid_flexion"]["oracle"]),
                angle(numbers["mean_abs_difference_deg"]),
                percent(numbers["disagreeing_cells"]),
            ]
        )
    return (
        "The maximum elbow/knee flexion (as in the scans above) at every cell of a grid over two shoulder/hip DOFs, "
        "the others held, from the network and from the oracle. Angles in the limb's own coordinates (README, "
        '"Joint conventions"; 0 is the limb hanging down; on the left limbs +z is adduction, +x extension). '
        f"Marked cells: the two differ by more than {DISAGREEMENT_DEG:g}°, or only one of them finds a valid "
        "flexion there.\n\n"
        + table(
            [
                "limb",
                "grid",
                "held",
                "cells with a valid flexion (network)",
                "(oracle)",
                "mean |network − oracle| where both",
                f"cells differing by > {DISAGREEMENT_DEG:g}°",
            ],
            rows,
        )
        + "\n"
        + "\n".join(images)
    )


RANGE_MAPS = Section(
    "range_maps",
    "Maps of the range over shoulder/hip orientations",
    True,
    every_limb,
    measure_range_map,
    render_range_map,
)
