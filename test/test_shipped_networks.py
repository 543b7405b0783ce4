"""Regression: the shipped networks still reach their accuracy on fresh oracle labels."""

import numpy as np
import pytest

from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import load_limb_model
from human_limits_ros.oracle import poseprior_hashes
from human_limits_ros.sampling import balanced_poses, uniform_labelled
from human_limits_ros.training import classification_metrics

PAPER_ACCURACY = 0.95  # Jiang & Liu's three tanh layers of 128
# The target: balanced accuracy at least 97 % on the cards' balanced test sets (150k-200k poses; the shipped
# networks' 97.0-97.3 %); a fresh sample of 20,000 a category is held to the card's figure within its noise.
SHIPPED_ACCURACY = 0.97


@pytest.mark.parametrize("name", list(LIMBS))
def test_shipped_network_keeps_its_card_accuracy_and_beats_the_paper(name, oracle):
    """Fresh oracle labels (a seed the training never used): the card's accuracy holds, within sampling noise."""
    model = load_limb_model(name)
    card = model.card["metrics"]
    fresh = classification_metrics(model, balanced_poses(oracle, model.spec, 20_000, np.random.default_rng(2024)))
    assert card["balanced_test"]["accuracy"] >= SHIPPED_ACCURACY
    assert fresh["accuracy"] >= card["balanced_test"]["accuracy"] - 0.005
    assert fresh["accuracy"] > PAPER_ACCURACY
    assert fresh["recall_valid"] >= 0.95 and fresh["recall_invalid"] >= 0.95
    uniform = classification_metrics(model, uniform_labelled(oracle, model.spec, 50_000, np.random.default_rng(7)))
    assert uniform["accuracy"] >= card["uniform_test"]["accuracy"] - 0.01


@pytest.mark.parametrize("name", list(LIMBS))
def test_card_matches_the_tables_here(name, oracle):
    assert load_limb_model(name).card["poseprior_sha256"] == poseprior_hashes(oracle.path)


@pytest.mark.parametrize("name", list(LIMBS))
def test_gradients_are_finite_everywhere(name):
    model = load_limb_model(name)
    spec = model.spec
    q = spec.sample_box(50_000, np.random.default_rng(3))
    edges = np.array(np.meshgrid(*[[lo, hi] for lo, hi in zip(spec.lower, spec.upper, strict=True)])).reshape(
        spec.n_dof, -1
    )
    _, grad = model.evaluate(np.concatenate([q, edges.T]))
    assert np.all(np.isfinite(grad))


@pytest.mark.parametrize("name", list(LIMBS))
def test_every_shipped_network_is_a_distance_with_a_safety_margin(name):
    """The node's `safe` and the services' default margins need the card's survey to have found one."""
    model = load_limb_model(name)
    assert model.output == "distance"
    assert model.safety_margin is not None and 0.0 < model.safety_margin <= np.radians(10.0)
    survey = model.card["safety_margin"]
    assert survey["safety_margin_rad"] == model.safety_margin and survey["samples"]["uniform"] >= 400_000


@pytest.mark.parametrize("name", list(LIMBS))
def test_what_projection_and_ik_hand_back_at_the_card_margin_passed_its_survey(name):
    """The card's safety margin is a candidate at which the survey judged the poses projection and IK hand back
    and found each kind oracle-valid at least 99 % of the time by its lower confidence bound."""
    model = load_limb_model(name)
    judged = model.card["safety_margin"]["handed_back"]
    last = judged[-1]
    assert np.radians(last["margin_deg"]) == pytest.approx(model.safety_margin)
    kinds = {kind: numbers for kind, numbers in last.items() if kind != "margin_deg"}
    assert set(kinds) == {"projection_uniform_invalid", "projection_perturbed_valid", "ik"}
    assert all(numbers["poses"] >= 3_000 and numbers["lower_bound"] >= 0.99 for numbers in kinds.values())
