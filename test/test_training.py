"""A small training end to end (CI): real oracle labels, real torch, a loadable network and card."""

import csv
import dataclasses
import json

import numpy as np
import pytest

from human_limits_ros.features import PLANES
from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import DISTANCE, SIGMOID, load_limb_model, sha256_file
from human_limits_ros.oracle import poseprior_hashes
from human_limits_ros.sampling import LabelledPoses
from human_limits_ros.training import (
    DEFAULT_FEATURES,
    PAPER_SAMPLES,
    TrainConfig,
    calibrated_shift,
    train_limb,
)
from human_limits_ros.training_cli import main


def test_network_and_card_are_written(trained, oracle):
    card = json.loads((trained / "right_arm.json").read_text())
    assert card["limb"] == "right_arm"
    assert card["weights_sha256"] == sha256_file(trained / "right_arm.npz")
    assert card["poseprior_sha256"] == poseprior_hashes(oracle.path)
    assert card["training"]["seed"] == 7 and card["training"]["samples"] == 3 * 2_000
    assert card["training"]["oracle_side_bones"] == [6, 7]
    assert set(card["metrics"]) == {"balanced_test", "uniform_test", "mirrored_left_network"}
    assert card["architecture"]["layer_sizes"][-1] == 1
    assert (trained / card["rationale"]).read_text().startswith("# Why the shipped networks")


def test_quick_network_learns_something(trained):
    model = load_limb_model("left_arm", trained)
    metrics = model.card["metrics"]["balanced_test"]
    assert metrics["accuracy"] > 0.7
    counts = np.array(metrics["confusion_matrix"]["counts"])
    assert counts.sum() == metrics["samples"] == 3 * 2_000


def test_each_kind_gets_its_default_features(trained, oracle):
    arm, leg = load_limb_model("left_arm", trained), load_limb_model("left_leg", trained)
    assert (arm.feature_set, leg.feature_set) == (DEFAULT_FEATURES["arm"], DEFAULT_FEATURES["leg"])
    # The leg's frames features load with what they were trained with: the oracle's vector, the softening.
    np.testing.assert_array_equal(leg.reference, oracle.frame_reference(leg.spec))
    assert leg.frame_softening == TrainConfig().frame_softening
    assert leg.card["training"]["features"] == DEFAULT_FEATURES["leg"]
    # both tables carry the planes' coefficients after their own channels (planes, planes2)
    assert leg.bin_table.shape == leg.bin_table2.shape == (60, 120, TrainConfig().bin_channels + 4 * PLANES)


def test_learning_curve_is_saved_beside(trained):
    with (trained / "left_arm.curve.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert all(0.5 < float(r["test_accuracy"]) <= 1 for r in rows)
    assert all(float(r["train_distance"]) > 0 and float(r["train_eikonal"]) >= 0 for r in rows)


def test_same_seed_same_weights(trained, tmp_path):
    assert main(["--limb", "left_arm", "--quick", "--seed", "7", "--output", str(tmp_path), "--no-progress"]) == 0
    first, second = load_limb_model("left_arm", trained), load_limb_model("left_arm", tmp_path)
    for a, b in zip(first.weights, second.weights, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_quick_distance_network_has_the_cards_distance_sections(trained):
    """The card of a distance network: the gradient measures, its bound and the margin survey (a quick run
    is too small to be safe at any margin; the survey says so rather than inventing one)."""
    model = load_limb_model("left_arm", trained)
    card = model.card
    assert model.output == DISTANCE and card["architecture"]["output"] == DISTANCE
    assert card["gradient_bound"] >= card["gradient"]["percentiles_1_5_50_95_99"][-1]
    survey = card["safety_margin"]
    assert [row["margin_deg"] for row in survey["candidates"]] == [0.5, 1, 2, 3, 4, 5, 6, 8, 10]
    assert survey["samples"]["uniform"] == TrainConfig.quick().survey_uniform
    assert model.safety_margin == survey["safety_margin_rad"]


def test_the_calibration_rule_on_values_with_a_known_answer(oracle, rng):
    """C = (distance to the plane q2 = 1 rad) - 0.02 rad, on labels valid where q2 < 1: the best shift is the
    0.02 rad back (within the grid's step)."""
    spec = LIMBS["left_arm"]
    poses = spec.sample_box(20_000, rng)
    truth = poses[:, 1] < 1.0
    labelled = LabelledPoses(poses, np.where(truth, 0, 1))

    class Plane:
        def value(self, q):
            return 1.0 - q[:, 1] - 0.02

    assert calibrated_shift(Plane(), labelled) == pytest.approx(0.02, abs=np.radians(0.05))
    assert calibrated_shift(Plane(), labelled, min_recall=1.01) == 0.0  # no shift keeps both: none


def test_paper_formulation_is_the_papers(oracle, tmp_path):
    """--paper: 3x128 tanh on the angle encoding, a sigmoid output, 400k samples, no distance terms."""
    config = TrainConfig.paper(LIMBS["left_arm"])
    assert (config.hidden, config.features, config.output, config.epochs) == ((128, 128, 128), "angles", SIGMOID, 30)
    assert 3 * config.per_category >= PAPER_SAMPLES and config.distance_weight == config.eikonal_weight == 0.0
    quick_paper = dataclasses.replace(config, per_category=2_000, epochs=2, test_per_category=2_000, uniform_test=5_000)
    model = train_limb(LIMBS["left_arm"], oracle, quick_paper, tmp_path, progress=False)
    assert model.output == SIGMOID and model.safety_margin is None
    value = model.value(model.spec.sample_box(100, np.random.default_rng(0)))
    assert np.all(np.abs(value) < 0.5)


def test_loss_and_table_options_reach_the_network_and_its_card(trained, tmp_path):
    """--bin-subdivision 2 puts two knots per oracle bin on each axis of both leg tables; with --overshoot-weight
    both are recorded in the card, and the network differs from the same seed's without them."""
    arguments = ["--limb", "left_leg", "--quick", "--seed", "7", "--output", str(tmp_path), "--no-progress"]
    assert main([*arguments, "--bin-subdivision", "2", "--overshoot-weight", "1"]) == 0
    model, plain = load_limb_model("left_leg", tmp_path), load_limb_model("left_leg", trained)
    assert model.bin_table.shape[:2] == model.bin_table2.shape[:2] == (120, 240)
    assert plain.bin_table.shape[:2] == (60, 120)
    training = model.card["training"]
    assert (training["bin_subdivision"], training["overshoot_weight"]) == (2, 1.0)
    assert (plain.card["training"]["bin_subdivision"], plain.card["training"]["overshoot_weight"]) == (1, 0.0)
    q = model.spec.sample_box(200, np.random.default_rng(1))
    values, gradients = model.evaluate(q)
    assert np.all(np.isfinite(values)) and not np.allclose(values, plain.value(q))
    one = np.array([model.evaluate_one(x)[1] for x in q])
    np.testing.assert_allclose(one, gradients, rtol=1e-4, atol=1e-5)


def test_a_bin_subdivision_below_one_is_refused(oracle, tmp_path):
    config = dataclasses.replace(TrainConfig.quick(), bin_subdivision=0)
    with pytest.raises(ValueError, match="bin_subdivision must be a positive"):
        train_limb(LIMBS["left_leg"], oracle, config, tmp_path, progress=False)
