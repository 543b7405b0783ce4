"""Refinement with the simulator's pressed configurations: the mining, and the command end to end on a quick
network (real oracle labels, real torch, real DART)."""

import csv
import dataclasses
import json
import shutil

import numpy as np
import pytest

from human_limits_ros.model import SHIPPED_NETWORKS
from human_limits_ros.refinement import RefineConfig
from human_limits_ros.simulated_refinement import (
    PRESSED_BAND_DEG,
    command_line,
    main,
    pressed_configurations,
    refine_config,
    refine_with_simulator,
)
from human_limits_ros.training_cli import main as train


def test_pressed_configurations_lie_against_the_level_set_inside_the_box(models):
    model = models("left_leg")
    margin = np.radians(6.0)
    pressed = pressed_configurations(model, [margin], [100], 4_000, 1_000, np.random.default_rng(0))
    assert pressed.shape == (1_000, model.spec.n_dof) and model.spec.in_box(pressed).all()
    offset = np.degrees(model.value(pressed) - margin)
    assert offset.min() >= PRESSED_BAND_DEG[0] and offset.max() < PRESSED_BAND_DEG[1]


def test_a_quick_network_is_refined_on_what_the_simulator_pressed(oracle, tmp_path):
    """... with loss weights of its own (the eikonal term left out: its column of the curve is 0 in the
    refinement's epochs, not in the training's; the slope floor's the other way round), a learning rate of its
    own and the simulator pressed against the safety margin's level set too, all recorded in the card. The
    network's curve has no slope-floor column, as those trained before the term: the training's rows keep
    it empty."""
    before, after = tmp_path / "trained", tmp_path / "refined"
    assert train(["--limb", "left_leg", "--quick", "--seed", "7", "--output", str(before), "--no-progress"]) == 0
    curve = before / "left_leg.curve.csv"
    with curve.open() as file:
        rows = [{k: v for k, v in row.items() if k != "train_slope_floor"} for row in csv.DictReader(file)]
    with curve.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    config = dataclasses.replace(RefineConfig.quick(), eikonal_weight=0.0, slope_floor_weight=10.0,
                                 learning_rate=3e-4, press_at_margin=True)  # fmt: skip
    refine_with_simulator("left_leg", before, oracle, config, output=after, progress=False)
    card = json.loads((after / "left_leg.json").read_text())
    record = card["refinement"]
    assert record["pressed_configurations"] == config.pressed_poses and record["pressed_seeds"] == [100]
    assert record["hard_poses"] > 3 * config.pressed_poses  # the pressed ones jittered, beside the handed-back
    assert record["eikonal_weight"] == 0.0 and card["training"]["eikonal_weight"] > 0.0
    assert record["slope_floor_weight"] == 10.0 and card["training"]["slope_floor_weight"] == 0.0
    assert record["learning_rate"] == 3e-4 and record["press_at_margin"] is True
    with (after / "left_leg.curve.csv").open() as file:
        rows = list(csv.DictReader(file))
    eikonal = [float(row["train_eikonal"]) for row in rows]
    assert all(term > 0.0 for term in eikonal[: -config.epochs]) and eikonal[-config.epochs :] == [0.0] * config.epochs
    floor = [row["train_slope_floor"] for row in rows]
    assert floor[: -config.epochs] == [""] * (len(rows) - config.epochs)
    assert all(float(term) > 0.0 for term in floor[-config.epochs :])


def test_the_command_refuses_a_classifier(oracle, tmp_path, capsys):  # the tables load first: skipped without them
    for path in (SHIPPED_NETWORKS / "paper").glob("left_arm.*"):
        shutil.copy2(path, tmp_path / path.name)
    assert main(["--limb", "left_arm", "--output", str(tmp_path)]) == 2
    assert "no distance" in capsys.readouterr().err


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--eikonal-weight", "nan", "is not a finite number >= 0"),
    ("--eikonal-weight", "-0.5", "is not a finite number >= 0"),
    ("--slope-floor-weight", "inf", "is not a finite number >= 0"),
    ("--learning-rate", "0", "is not a finite number > 0"),
    ("--learning-rate", "inf", "is not a finite number > 0"),
    ("--per-category", "0", "is not a whole number > 0"),
    ("--per-category", "1.5e5", "is not a whole number > 0"),
    ("--pressed-runs", "0", "is not a whole number > 0"),
    ("--pressed-poses", "2.5", "is not a whole number > 0"),
])  # fmt: skip
def test_the_command_refuses_settings_that_mean_nothing(option, value, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:
        main(["--limb", "left_leg", "--output", str(tmp_path), option, value])
    assert refused.value.code == 2 and message in capsys.readouterr().err


def test_the_command_line_sets_the_refinement(tmp_path):
    """The options reach RefineConfig; without them it is RefineConfig()'s (the card records what ran)."""
    parser = command_line()
    assert refine_config(parser.parse_args(["--output", str(tmp_path)])) == RefineConfig()
    config = refine_config(parser.parse_args(["--output", str(tmp_path), "--learning-rate", "3e-4", "--per-category",
                                              "450000", "--press-at-margin", "--pressed-runs", "12",
                                              "--pressed-poses", "120000", "--eikonal-weight", "0.5",
                                              "--slope-floor-weight", "30"]))  # fmt: skip
    assert config == dataclasses.replace(RefineConfig(), learning_rate=3e-4, per_category=450_000,
                                         press_at_margin=True, pressed_seeds=tuple(range(100, 112)),
                                         pressed_poses=120_000, eikonal_weight=0.5,
                                         slope_floor_weight=30.0)  # fmt: skip


def test_the_command_takes_no_training_options(tmp_path, capsys):
    for options in (["--epochs", "3"], ["--seed", "1"], ["--survey-sizes", "1", "1", "1"]):
        with pytest.raises(SystemExit) as refused:
            main(["--limb", "left_leg", "--output", str(tmp_path), *options])
        assert refused.value.code == 2 and "unrecognized arguments" in capsys.readouterr().err


def test_the_directory_to_refine_must_be_named(capsys):
    """No run refines the shipped networks by default: without --output it stops at parsing."""
    with pytest.raises(SystemExit) as stopped:
        main(["--limb", "left_arm"])
    assert stopped.value.code == 2 and "--output" in capsys.readouterr().err
