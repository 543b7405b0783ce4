"""``human-limits-train``'s command line: ``--survey`` measuring trained networks again, and its refusals (real
oracle labels, real torch, the quick networks of conftest's ``trained``)."""

import json
import shutil

import pytest

from human_limits_ros.model import SHIPPED_NETWORKS
from human_limits_ros.training import TrainConfig
from human_limits_ros.training_cli import main


def test_survey_measures_a_trained_network_again(trained, tmp_path, capsys):
    """--survey with unchanged code reproduces the card's survey; a changed one is rewritten, weights untouched."""
    for path in trained.glob("left_arm.*"):
        shutil.copy2(path, tmp_path / path.name)
    card_path = tmp_path / "left_arm.json"
    original = json.loads(card_path.read_text())
    changed = original | {"safety_margin": {"safety_margin_rad": 0.3}, "gradient": {}}  # no candidate of the rule
    card_path.write_text(json.dumps(changed))
    assert main(["--limb", "left_arm", "--survey", "--output", str(tmp_path)]) == 0
    again = json.loads(card_path.read_text())
    assert again["safety_margin"] == original["safety_margin"] and again["gradient"] == original["gradient"]
    assert again["weights_sha256"] == original["weights_sha256"]
    assert "left_arm: safety margin" in capsys.readouterr().out


def test_survey_sizes_replace_the_cards_and_are_recorded(trained, tmp_path):
    for path in trained.glob("left_arm.*"):
        shutil.copy2(path, tmp_path / path.name)
    sizes = ["--survey-sizes", "3000", "800", "200"]
    assert main(["--limb", "left_arm", "--survey", *sizes, "--output", str(tmp_path)]) == 0
    card = json.loads((tmp_path / "left_arm.json").read_text())
    samples, settings = card["safety_margin"]["samples"], card["training"]
    assert (samples["uniform"], samples["perturbed"]) == (3000, 800) and samples["interior_base"] <= 200
    assert (settings["survey_uniform"], settings["survey_perturbed"], settings["survey_interior"]) == (3000, 800, 200)
    assert settings["per_category"] == TrainConfig.quick().per_category  # the rest of the record is kept


def test_survey_refuses_a_classifier(oracle, tmp_path, capsys):  # the tables load first: skipped without them
    for path in (SHIPPED_NETWORKS / "paper").glob("left_arm.*"):
        shutil.copy2(path, tmp_path / path.name)
    assert main(["--limb", "left_arm", "--survey", "--output", str(tmp_path)]) == 2
    assert "no distance" in capsys.readouterr().err


def test_missing_tables_are_one_clear_error(tmp_path, capsys):
    assert main(["--limb", "left_arm", "--quick", "--poseprior", str(tmp_path), "--output", str(tmp_path)]) == 2
    assert "jointAngleModel_v2.mat not found" in capsys.readouterr().err


def test_the_output_directory_must_be_named(capsys):
    """No run writes into the shipped networks by default: without --output it stops at parsing."""
    with pytest.raises(SystemExit) as stopped:
        main(["--limb", "left_arm", "--quick"])
    assert stopped.value.code == 2 and "--output" in capsys.readouterr().err


@pytest.mark.parametrize("option", ["--eikonal-weight", "--slope-floor-weight", "--overshoot-weight"])
@pytest.mark.parametrize("value", ["nan", "inf", "-1", "heavy"])
def test_a_loss_weight_must_be_a_finite_number_at_least_zero(option, value, tmp_path, capsys):
    """Refused at parsing, before the tables load or any pose is drawn (a NaN weight made every loss NaN)."""
    with pytest.raises(SystemExit) as refused:
        main(["--limb", "left_arm", "--output", str(tmp_path), option, value])
    assert refused.value.code == 2 and "is not a finite number >= 0" in capsys.readouterr().err


@pytest.mark.parametrize("option", ["--per-category", "--epochs", "--hidden", "--random-rays", "--bin-subdivision",
                                    "--fourier-features"])
@pytest.mark.parametrize("value", ["0", "-3", "2.5", "many"])
def test_a_count_must_be_a_whole_number_above_zero(option, value, tmp_path, capsys):
    """Refused at parsing, before the tables load."""
    with pytest.raises(SystemExit) as refused:
        main(["--limb", "left_arm", "--output", str(tmp_path), option, value])
    assert refused.value.code == 2 and "is not a whole number > 0" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "wide"])
def test_the_fourier_scale_must_be_a_finite_number_above_zero(value, tmp_path, capsys):
    """Refused at parsing, before the tables load (a scale of 0 gives every pose the same Fourier features)."""
    with pytest.raises(SystemExit) as refused:
        main(["--limb", "left_arm", "--output", str(tmp_path), "--fourier-scale", value])
    assert refused.value.code == 2 and "is not a finite number > 0" in capsys.readouterr().err


def test_a_seed_must_be_a_whole_number_at_least_zero(tmp_path, capsys):
    """numpy's generators refuse a negative seed: it ended a run in a traceback."""
    with pytest.raises(SystemExit) as refused:
        main(["--limb", "left_arm", "--output", str(tmp_path), "--seed", "-1"])
    assert refused.value.code == 2 and "'-1' is not a whole number >= 0" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["a file", "under a file"])
def test_an_output_that_cannot_be_a_folder_is_refused_before_training(oracle, tmp_path, capsys, kind):
    """It was found when the trained network was written, after the whole training."""
    (tmp_path / "afile").write_text("")
    output = tmp_path / "afile" if kind == "a file" else tmp_path / "afile" / "networks"
    assert main(["--limb", "left_arm", "--quick", "--no-progress", "--output", str(output)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--output {output}: not a folder that can be written" in err, err


def test_survey_refuses_the_options_of_a_training(tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:
        main(["--limb", "left_arm", "--survey", "--output", str(tmp_path), "--epochs", "7", "--seed", "99"])
    assert refused.value.code == 2
    assert "--survey trains nothing: --seed, --epochs would not be used" in capsys.readouterr().err
