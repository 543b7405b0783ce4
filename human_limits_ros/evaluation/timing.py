"""Speed: the network's query rate against the oracle's, one pose at a time and batched; the simulator's
step rate. Wall-clock figures: they vary between runs and machines, so they live in this section alone.
The benchmark's figures beside them: docs/benchmarks.md.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np

from ..model import LimbModel
from ..timing import timings
from .context import EvalContext, Section, SectionSkipped, every_limb, sim_experiments
from .figures import LEARNED_COLOUR, ORACLE_COLOUR, FigureWriter, limb_panels, number, table

BATCH_REPETITIONS = 3


def median_seconds(work: Callable[[], object], repetitions: int) -> float:
    """Median wall time of one call, after one untimed call."""
    return float(np.median(timings(work, repetitions, warmup=1)))


def measure_timing(ctx: EvalContext, model: LimbModel) -> dict:
    spec, sizes = model.spec, ctx.sizes
    rng = ctx.rng("timing", spec.name)
    one = spec.sample_box(1, rng)
    batch = spec.sample_box(sizes.timing_batch, rng)
    single = {
        "network_us": 1e6 * median_seconds(lambda: model.evaluate(one), sizes.timing_repetitions),
        "oracle_us": 1e6 * median_seconds(lambda: ctx.oracle.limb_validity(spec, one), sizes.timing_repetitions),
    }
    batched = {
        "poses": len(batch),
        "network_poses_per_s": len(batch) / median_seconds(lambda: model.evaluate(batch), BATCH_REPETITIONS),
        "network_value_poses_per_s": len(batch) / median_seconds(lambda: model.value(batch), BATCH_REPETITIONS),
        "oracle_poses_per_s": len(batch)
        / median_seconds(lambda: ctx.oracle.limb_validity(spec, batch), BATCH_REPETITIONS),
    }
    numbers = {"single_pose": single, "batched": batched, "repetitions": sizes.timing_repetitions}
    try:
        benchmark = sim_experiments().simulator_benchmark(
            [spec.name], sizes.simulator_benchmark_steps, network_dir=ctx.network_dir, seed=ctx.seed
        )
        numbers["simulator"] = {"steps": sizes.simulator_benchmark_steps, **benchmark[spec.name]}
    except SectionSkipped as skipped:
        numbers["simulator"] = {"skipped": str(skipped)}
    return numbers


def render_timing(ctx: EvalContext, results: dict[str, dict], figures: FigureWriter) -> str:
    figure, axes = limb_panels(len(results), width=3.2)
    rows, sim_rows = [], []
    for axis, (limb, numbers) in zip(axes[0], results.items(), strict=True):
        single, batched = numbers["single_pose"], numbers["batched"]
        rates = {
            "network, 1 pose": 1e6 / single["network_us"],
            "oracle, 1 pose": 1e6 / single["oracle_us"],
            "network, batch": batched["network_poses_per_s"],
            "network C only, batch": batched["network_value_poses_per_s"],
            "oracle, batch": batched["oracle_poses_per_s"],
        }
        colours = [ORACLE_COLOUR if name.startswith("oracle") else LEARNED_COLOUR for name in rates]
        axis.bar(range(len(rates)), list(rates.values()), color=colours)
        axis.set_xticks(range(len(rates)), list(rates), rotation=30, ha="right", fontsize=7)
        axis.set_yscale("log")
        axis.set_ylabel("poses per second")
        axis.set_title(limb, fontsize=9)
        rows.append(
            [
                limb,
                number(single["network_us"]),
                number(single["oracle_us"]),
                number(batched["network_poses_per_s"]),
                number(batched["network_value_poses_per_s"]),
                number(batched["oracle_poses_per_s"]),
            ]
        )
        simulator = numbers["simulator"]
        sim_rows.append(
            [limb, simulator["skipped"]] + [""] * 3
            if "skipped" in simulator
            else [
                limb,
                f"{simulator['steps']:,}",
                number(simulator["steps_per_s_on"]),
                number(simulator["steps_per_s_off"]),
                number(simulator["evaluation_share_on"], 2),
            ]
        )
    sizes = ctx.sizes
    caption = (
        f"Query rates, wall clock (vary between runs): median of {sizes.timing_repetitions} single-pose calls, "
        f"of {BATCH_REPETITIONS} batches of {sizes.timing_batch:,} poses; poses from seed {ctx.seed}"
    )
    walls = ctx.wall_times
    return (
        "**These figures are wall-clock measurements: they vary from run to run and with the load on the machine "
        "(a rerun with the same seed does not reproduce them).** The network with its exact gradient "
        "(`LimbModel.evaluate`) or C alone (`LimbModel.value`), the oracle's verdict per bone "
        f"(`PosePrior.limb_validity`); BLAS threads: {os.environ.get('OPENBLAS_NUM_THREADS', 'default')}.\n\n"
        + table(
            [
                "limb",
                "network, 1 pose (µs)",
                "oracle, 1 pose (µs)",
                f"network, batch of {sizes.timing_batch:,} (poses/s)",
                "network, C only, batch (poses/s)",
                "oracle, batch (poses/s)",
            ],
            rows,
        )
        + "\nThe simulator (`sim_experiments.simulator_benchmark`): steps per second with the learned limit on and "
        "off, and the share of a step spent evaluating the network.\n\n"
        + table(["limb", "steps", "steps/s, on", "steps/s, off", "network share of a step"], sim_rows)
        + "\n"
        + figures.save(figure, "timing", caption)
        + "\nWall time of each section of this run (s):\n\n"
        + table(["section", "wall time (s)"], [[key, f"{seconds:.1f}"] for key, seconds in walls.items()])
    )


TIMING = Section("timing", "Speed (wall clock, varies)", False, every_limb, measure_timing, render_timing)
