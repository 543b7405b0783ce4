"""A small training end to end (CI): real oracle labels, real torch, a loadable network and card."""

import csv
import json

import numpy as np
import pytest

from human_limits_ros.features import BIN_CHANNELS, FeatureMap
from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import load_limb_model, sha256_file
from human_limits_ros.oracle import poseprior_hashes
from human_limits_ros.training import DEFAULT_FEATURES, TrainConfig, _bin_table_module, main


@pytest.fixture(scope="module")
def trained(oracle, tmp_path_factory):
    output = tmp_path_factory.mktemp("networks")
    for limb in ("left_arm", "right_arm", "left_leg"):
        assert main(["--limb", limb, "--quick", "--seed", "7", "--output", str(output), "--no-progress"]) == 0
    return output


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


def test_learning_curve_is_saved_beside(trained):
    with (trained / "left_arm.curve.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert all(0 < float(r["test_loss"]) < 1 for r in rows)


def test_same_seed_same_weights(trained, tmp_path):
    assert main(["--limb", "left_arm", "--quick", "--seed", "7", "--output", str(tmp_path), "--no-progress"]) == 0
    first, second = load_limb_model("left_arm", trained), load_limb_model("left_arm", tmp_path)
    for a, b in zip(first.weights, second.weights, strict=True):
        np.testing.assert_array_equal(a, b)


def test_missing_tables_are_one_clear_error(tmp_path, capsys):
    assert main(["--limb", "left_arm", "--quick", "--poseprior", str(tmp_path), "--output", str(tmp_path)]) == 2
    assert "jointAngleModel_v2.mat not found" in capsys.readouterr().err


def test_calibration_moves_the_output_bias_only(trained, tmp_path):
    assert main(["--limb", "left_arm", "--quick", "--seed", "7", "--output", str(tmp_path), "--no-progress",
                 "--no-calibration"]) == 0  # fmt: skip
    calibrated, raw = load_limb_model("left_arm", trained), load_limb_model("left_arm", tmp_path)
    shift = calibrated.card["training"]["output_bias_shift"]
    assert raw.card["training"]["output_bias_shift"] == 0.0 and not raw.card["training"]["calibrate"]
    np.testing.assert_array_equal(calibrated.biases[-1], raw.biases[-1] + shift)
    for a, b in zip(calibrated.weights, raw.weights, strict=True):
        np.testing.assert_array_equal(a, b)
    metrics = calibrated.card["metrics"]["balanced_test"]
    assert min(metrics["recall_valid"], metrics["recall_invalid"]) > 0.5


def test_calibrating_a_trained_network_equals_a_calibrating_run(trained, tmp_path):
    """The replay of a run's draws: the card and the weights come out as if the run had calibrated."""
    arguments = ["--limb", "left_arm", "--quick", "--seed", "7", "--output", str(tmp_path), "--no-progress"]
    assert main([*arguments, "--no-calibration"]) == 0
    assert main([*arguments, "--calibrate-trained"]) == 0
    replayed, calibrated = load_limb_model("left_arm", tmp_path), load_limb_model("left_arm", trained)
    np.testing.assert_array_equal(replayed.biases[-1], calibrated.biases[-1])
    without_time = [{k: v for k, v in m.card["training"].items() if k != "wall_time_s"} for m in (replayed, calibrated)]
    assert without_time[0] == without_time[1]
    assert replayed.card["metrics"] == calibrated.card["metrics"]
    assert main([*arguments, "--calibrate-trained"]) == 2  # once only


@pytest.mark.parametrize("name", ["left_arm", "right_arm"])
def test_the_trained_bin_table_computes_what_the_shipped_features_compute(name, oracle, rng):
    """Training reads the bins table in torch, the model in compiled numpy: the same features of a table."""
    import torch

    spec = LIMBS[name]
    bin_frame = oracle.bin_frame(spec)
    module = _bin_table_module(60, BIN_CHANNELS)
    module.table.data = torch.from_numpy(rng.normal(size=(60, 120, BIN_CHANNELS)))
    q = spec.sample_box(2000, rng)
    bone = FeatureMap(spec, "directions")(q)[0][:, :3] @ bin_frame.T
    with torch.no_grad():
        trained = module(torch.from_numpy(bone)).numpy()
    table = module.table.detach().double().numpy()
    shipped = FeatureMap(spec, "angles+directions+fourier+bins", np.zeros((6, 1)), bin_frame=bin_frame,
                         bin_table=table)(q)[0][:, -BIN_CHANNELS:]  # fmt: skip
    np.testing.assert_allclose(trained, shipped, atol=1e-9)
