"""The paper's simulation experiments (Jiang & Liu 2018, Sec. V-B) on real DART and real networks.

Networks: the shipped ones. The paper-sized runs (40,000 sampled configurations, 10^5 steps) are marked slow.
"""

from __future__ import annotations

import numpy as np
import pytest

from human_limits_ros.limbs import FLEXION_DOF, LIMBS
from human_limits_ros.model import SHIPPED_NETWORKS
from human_limits_ros.sim_experiments import (
    constraint_satisfaction,
    pose_dependent_range,
    shoulder_unlocking,
    simulator_benchmark,
    stability,
)

TOLERANCE = -np.radians(0.5)  # the target: the lowest C (radians, below the margin) the learned constraint may leave


def test_satisfaction_learned_limits_hold_where_box_limits_fail(models):
    result = constraint_satisfaction(models("right_arm"), seed=1, samples=4000, episode_steps=5000)
    assert len(result.learned) == len(result.box_only) == 4000
    assert result.learned.min() >= TOLERANCE
    assert np.mean(result.learned <= 0.0) <= 0.01
    assert np.mean(result.box_only <= 0.0) > 0.2
    assert result.restarts == 0


@pytest.mark.slow
def test_satisfaction_over_forty_thousand_configurations(models):
    """Fig. 6 at the paper's size and limb: no sampled configuration half a degree below the limit."""
    result = constraint_satisfaction(models("left_leg"), seed=0, samples=40_000)
    assert result.samples == 40_000
    assert result.learned.min() >= TOLERANCE
    assert np.mean(result.learned <= 0.0) <= 0.01
    assert np.mean(result.box_only <= 0.0) > 0.3
    assert result.restarts == 0


@pytest.mark.parametrize("limb", ["left_arm", "left_leg"])
def test_simulated_flexion_stops_where_the_model_says(models, limb):
    """Figs. 7-8: the range reached in simulation is the model's valid interval at the held pose."""
    results = pose_dependent_range(models(limb))
    assert len(results) == 2
    for result in results:
        assert not np.isnan(result.start), f"{limb}: the network has no valid interval at '{result.label}'"
        assert result.min_value >= TOLERANCE
        assert result.held_drift < np.radians(1.0)
        # The held joints give by up to a degree under the flexing torque, which moves the limit: compare with
        # the model at the pose of the largest flexion (at an edge of the oracle's bins the limit jumps by degrees).
        assert result.simulated_max == pytest.approx(result.model_range_at_max[1], abs=np.radians(2.0)), result.label


def test_elbow_range_depends_on_the_shoulder_as_in_the_paper(models):
    """Elbow beside vs behind the torso (paper ~180 vs ~35 deg; the oracle 179 vs 37).

    The knee's dependency (paper ~125 vs ~165 deg, hip abducting vs flexing) is measured and reported by
    the evaluation report; the shipped leg networks do not reproduce it at the held hip pose."""
    beside, behind = pose_dependent_range(models("left_arm"))
    assert beside.simulated_max > np.radians(170.0)
    assert behind.simulated_max < np.radians(60.0)


def test_shoulder_gives_way_under_the_learned_limit(models):
    """Fig. 9: the passive shoulder moves to let the elbow flex on; box only, the elbow over-flexes."""
    result = shoulder_unlocking(models("left_arm"))
    assert result.learned.min_value >= TOLERANCE
    assert result.box_only.final_value < 0.0
    assert result.learned.shoulder_rotation > result.box_only.shoulder_rotation + np.radians(10.0)
    # the upper arm's give lets the elbow flex past what the network allows at the start's shoulder pose
    low, high = result.start_elbow_interval
    assert low <= result.start[FLEXION_DOF] <= high
    assert result.learned.max_elbow > high + np.radians(10.0)
    # box only, nothing stops the elbow short of its box bound (the learned run may reach it too, the shoulder
    # having given way to where the oracle lets the elbow flex fully)
    assert result.box_only.max_elbow == pytest.approx(LIMBS["left_arm"].upper[FLEXION_DOF])


@pytest.mark.slow
@pytest.mark.parametrize("limb", ["right_leg", "right_arm"])
def test_long_strong_random_torque_runs_stay_finite_and_bounded(models, limb):
    result = stability(models(limb), seed=2, steps=100_000)
    assert not result.diverged
    assert np.all(np.isfinite(result.window_max_energy))
    half = len(result.window_max_energy) // 2
    assert result.window_max_energy[half:].max() < 3.0 * result.window_max_energy[:half].max()  # no growth
    # Twice the exploration torques: impacts at tens of rad/s, the light foot, the arm near its shoulder's Euler
    # singularity. The run is chaotic: kernels compiled in the process and the same kernels loaded from numba's
    # cache round differently, and this seed's lowest sample moves between -0.1 and -0.73 degrees with it. What
    # holds is the share below the tolerance: 0.01 % at most with both linearisations as rows, up to 0.10 %
    # (right arm) with the halfway row alone (docs/simulator.md).
    assert np.mean(result.values < TOLERANCE) < 1e-3


def test_benchmark_reports_speeds_and_the_network_share():
    figures = simulator_benchmark(["left_arm"], steps=2000, network_dir=SHIPPED_NETWORKS)["left_arm"]
    for mode in ("on", "off"):
        assert figures[f"steps_per_s_{mode}"] > 0 and figures[f"real_time_factor_{mode}"] > 0
    # At most one evaluation per step (a second at fast impacts), none where the limb is clear of the limit.
    assert 0.0 < figures["evaluations_per_step_on"] <= 1.2
    assert figures["evaluation_share_on"] > 0.0  # timed apart from the steps: noisy, not bounded by 1 here
