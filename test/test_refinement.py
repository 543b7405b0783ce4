"""Refinement end to end (CI): a quick network refined on what it hands back, real oracle labels, real torch."""

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import load_limb_model, sha256_file
from human_limits_ros.refinement import RefineConfig, hard_poses, mined_margins, refine_limb, torch_modules
from human_limits_ros.training_cli import main


@pytest.fixture(scope="module")
def refined(oracle, tmp_path_factory):
    """A quick left leg as training wrote it (``before``) and the same refined (``after``)."""
    before, after = tmp_path_factory.mktemp("trained"), tmp_path_factory.mktemp("refined")
    assert main(["--limb", "left_leg", "--quick", "--seed", "7", "--output", str(before), "--no-progress"]) == 0
    refine_limb("left_leg", before, oracle, RefineConfig.quick(), output=after, progress=False)
    return before, after


def test_the_card_keeps_the_training_and_records_the_refinement(refined):
    before, after = refined
    trained, card = (json.loads((directory / "left_leg.json").read_text()) for directory in (before, after))
    assert card["training"] == trained["training"]
    record = card["refinement"]
    assert record["from_weights_sha256"] == trained["weights_sha256"] == sha256_file(before / "left_leg.npz")
    assert card["weights_sha256"] == sha256_file(after / "left_leg.npz") != trained["weights_sha256"]
    assert record["epochs"] == RefineConfig.quick().epochs and record["hard_poses"] > 0
    assert card["safety_margin"]["samples"] == trained["safety_margin"]["samples"]  # surveyed again, same sizes
    assert set(card["metrics"]) == {"balanced_test", "uniform_test"}


def test_the_learning_curve_goes_on_where_training_ended(refined):
    before, after = refined
    rows = [list(csv.DictReader((d / "left_leg.curve.csv").open())) for d in (before, after)]
    assert rows[1][: len(rows[0])] == rows[0]
    assert [int(r["epoch"]) for r in rows[1]] == list(range(1, len(rows[0]) + RefineConfig.quick().epochs + 1))


def test_a_refined_network_is_not_refined_again(refined, oracle):
    with pytest.raises(ValueError, match="refined already"):
        refine_limb("left_leg", refined[1], oracle, RefineConfig.quick(), progress=False)


@pytest.mark.parametrize("limb", list(LIMBS))
def test_torch_modules_hold_the_shipped_network(limb, rng):
    """What refinement fine-tunes is the network the card describes: the same C, to float32 round-off."""
    model = load_limb_model(limb)
    features, mlp = torch_modules(model, model.bin_table.shape[0], model.card["training"]["bin_channels"])
    q = model.spec.sample_box(5_000, rng)
    with torch.no_grad():
        value = mlp(features(torch.tensor(q, dtype=torch.float32)))[:, 0].numpy()
    np.testing.assert_allclose(value, model.value(q), atol=1e-5)


def test_the_margins_mined_are_the_safety_margin_and_two_below(refined):
    model = load_limb_model("left_leg", refined[0])
    at = {degrees: dataclasses.replace(model, card={"safety_margin": {"safety_margin_rad": np.radians(degrees)}})
          for degrees in (8.0, 1.0, 0.5)}  # fmt: skip
    assert np.degrees(mined_margins(at[8.0])) == pytest.approx((5.0, 6.0, 8.0))
    assert np.degrees(mined_margins(at[1.0])) == pytest.approx((0.5, 1.0))
    assert np.degrees(mined_margins(at[0.5])) == pytest.approx((0.5,))
    assert np.degrees(mined_margins(dataclasses.replace(model, card={}))) == pytest.approx((6.0, 8.0, 10.0))


def test_hard_poses_lie_near_the_level_sets_inside_the_box(refined, oracle, rng):
    """The poses refined on are what the network hands back and its level sets, 2-10 degrees, jittered, then
    the caller's pressed configurations, as given and jittered."""
    model = load_limb_model("left_leg", refined[0])
    model = dataclasses.replace(model, card={"safety_margin": {"safety_margin_rad": np.radians(6.0)}})
    poses = hard_poses(model, oracle, RefineConfig.quick(), rng)
    assert model.spec.in_box(poses).all()
    value = np.degrees(model.value(poses))
    assert 2.0 < np.median(value) < 10.0 and np.mean(value > -5.0) > 0.9
    pressed = model.spec.sample_box(300, rng)
    with_pressed = hard_poses(model, oracle, RefineConfig.quick(), np.random.default_rng(1), pressed)
    assert model.spec.in_box(with_pressed).all()
    assert any(np.array_equal(with_pressed[-k:][:300], pressed) for k in range(300, 901))  # as given, then moved
