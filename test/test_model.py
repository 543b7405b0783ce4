import hashlib
import json
import re
import shutil

import numpy as np
import pytest

from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import DISTANCE, SHIPPED_NETWORKS, SIGMOID, ModelError, load_limb_model


def float64_value(model, q: np.ndarray) -> np.ndarray:
    """C of the stored (float64) weights: a plain reference forward pass, with the card's output."""
    hidden = model.features(q)[0]
    for weight, bias in zip(model.weights[:-1], model.biases[:-1], strict=True):
        hidden = np.tanh(hidden @ weight + bias)
    output = (hidden @ model.weights[-1] + model.biases[-1])[:, 0]
    return output if model.output == DISTANCE else 1.0 / (1.0 + np.exp(-output)) - 0.5


@pytest.fixture(scope="module", params=list(LIMBS))
def model(request):
    return load_limb_model(request.param)


def test_shipped_model_describes_its_limb(model):
    spec = LIMBS[model.name]
    assert model.dof_names == spec.dof_names
    np.testing.assert_array_equal(model.lower, spec.lower)
    np.testing.assert_array_equal(model.upper, spec.upper)
    assert model.card["weights_sha256"] and model.card["poseprior_sha256"]
    for beside in (model.card["rationale"], model.card["learning_curve"]):  # the files the card points to
        assert (SHIPPED_NETWORKS / beside).is_file(), beside


def test_shipped_networks_are_distances_with_a_safety_margin_and_a_gradient_bound(model):
    assert model.output == DISTANCE
    assert 0.0 < model.safety_margin <= np.radians(10.0)
    assert model.default_margin == model.safety_margin
    assert 1.0 <= model.lipschitz <= 5.0


def test_values_are_radians_and_the_gradient_is_exact(model, rng):
    spec = model.spec
    q = spec.sample_box(300, rng)
    value, grad = model.evaluate(q)
    assert value.shape == (300,) and grad.shape == (300, spec.n_dof)
    assert np.all(np.abs(value) < 2 * np.pi) and np.all(np.isfinite(grad))
    # The layers run in float32 (as trained), whose round-off swamps finite differences of a step small
    # enough for the curvature; so difference the same network in float64 (its stored weights) instead.
    step = 1e-6
    for dof in range(spec.n_dof):
        delta = np.zeros(spec.n_dof)
        delta[dof] = step
        numeric = (float64_value(model, q + delta) - float64_value(model, q - delta)) / (2 * step)
        np.testing.assert_allclose(grad[:, dof], numeric, rtol=1e-3, atol=1e-4)


def test_c_and_its_gradient_are_finite_at_any_finite_angle(model):
    """Far outside the box too (the fuzzer's 1.7e19 rad once gave NaN through a reduction meant for small phases)."""
    spec = model.spec
    poses = np.zeros((4 * spec.n_dof, spec.n_dof))
    for row, (dof, angle) in enumerate((d, a) for d in range(spec.n_dof) for a in (1.7e19, -3e10, 1e7, 1e300)):
        poses[row, dof] = angle
    for gradient in (False, True):
        value, grad = model.evaluate(poses, gradient=gradient)
        assert np.all(np.isfinite(value)) and (grad is None or np.all(np.isfinite(grad)))
    one_value, one_grad = model.evaluate_one(poses[0])
    assert np.isfinite(one_value) and np.all(np.isfinite(one_grad))


def test_is_valid_needs_the_box_and_c_beyond_the_margin(model, rng):
    spec = model.spec
    q = spec.sample_box(2000, rng)
    value = model.value(q)
    np.testing.assert_array_equal(model.is_valid(q), value > 0)
    np.testing.assert_array_equal(model.is_valid(q, margin=model.safety_margin), value > model.safety_margin)
    assert model.is_valid(q, margin=model.safety_margin).sum() < model.is_valid(q).sum()
    bounded = int(np.flatnonzero(~spec.periodic)[0])
    outside = q.copy()
    outside[:, bounded] = spec.upper[bounded] + 0.1
    assert not model.is_valid(outside).any()


@pytest.mark.parametrize("margin", [np.nan, np.inf, 0.7, "0.1", True])
def test_is_valid_refuses_a_margin_that_means_nothing(model, margin):
    with pytest.raises(ValueError, match="margin must be a"):
        model.is_valid(model.spec.neutral[None], margin=margin)


def test_the_papers_sigmoid_output_loads_and_evaluates(network_copy, rng):
    """A card saying 'sigmoid(logit) - 0.5' makes C the paper's: sigmoid of the same network, minus a half."""
    card = json.loads((network_copy / "left_arm.json").read_text())
    card["architecture"]["output"] = SIGMOID
    (network_copy / "left_arm.json").write_text(json.dumps(card))
    paper, distance = load_limb_model("left_arm", network_copy), load_limb_model("left_arm")
    q = paper.spec.sample_box(100, rng)
    (c, grad), (z, z_grad) = paper.evaluate(q), distance.evaluate(q)
    sigmoid = 1.0 / (1.0 + np.exp(-z))
    np.testing.assert_allclose(c, sigmoid - 0.5, atol=1e-12)
    np.testing.assert_allclose(grad, (sigmoid * (1 - sigmoid))[:, None] * z_grad, atol=1e-12)
    single = paper.evaluate_one(q[0])
    np.testing.assert_allclose(single[0], c[0], atol=1e-6)
    assert paper.output == SIGMOID


def test_single_pose_path_equals_the_batch_path(model, rng):
    """One pose runs as compiled loops, batches as matrix products: the same float32 network."""
    spec = model.spec
    q = spec.sample_box(20, rng)
    value, grad = model.evaluate(q)
    for i in range(len(q)):
        single_value, single_grad = model.evaluate(q[i : i + 1])
        one_value, one_grad = model.evaluate_one(q[i])
        np.testing.assert_allclose(single_value, value[i : i + 1], atol=1e-6)
        np.testing.assert_allclose(single_grad, grad[i : i + 1], atol=1e-5 * (1 + np.abs(grad[i]).max()))
        np.testing.assert_allclose(one_value, value[i], atol=1e-6)
        np.testing.assert_allclose(one_grad, grad[i], atol=1e-5 * (1 + np.abs(grad[i]).max()))


def test_one_poses_value_does_not_depend_on_asking_for_its_gradient(model, rng):
    """CheckPose with and without with_gradient, and a projection's answer judged again, see the same C: the
    batched path differed from the one-pose path by up to 1.5e-7, so that a pose at the margin was safe by one
    and not by the other (2026-12-25)."""
    for q in model.spec.sample_box(50, rng):
        with_gradient, _ = model.evaluate(q[None])
        alone, none = model.evaluate(q[None], gradient=False)
        assert alone[0] == with_gradient[0] and none is None
        assert model.value(q[None])[0] == with_gradient[0]


@pytest.mark.parametrize(
    ("poses", "message"),
    [
        (np.zeros((2, 3)), "shape"),
        (np.zeros(4), "shape"),
        (np.array([[0.0, np.nan, 0.0, 0.5]]), "NaN"),
        (np.array([[np.inf, 0.0, 0.0, 0.5]]), "inf"),
    ],
)
def test_bad_input_raises_value_error(poses, message):
    arm = load_limb_model("left_arm")
    with pytest.raises(ValueError, match=message):
        arm.evaluate(poses)


@pytest.fixture
def network_copy(tmp_path):
    for file in SHIPPED_NETWORKS.glob("left_arm.*"):
        shutil.copy(file, tmp_path / file.name)
    return tmp_path


def test_tampered_weights_are_refused(network_copy):
    weights = network_copy / "left_arm.npz"
    data = dict(np.load(weights))
    data["bias_0"] = data["bias_0"] + 1e-3
    np.savez(weights, **data)
    with pytest.raises(ModelError, match=r"sha256 .* does not match its model card"):
        load_limb_model("left_arm", network_copy)


def test_missing_network_is_a_clear_error(tmp_path):
    with pytest.raises(ModelError, match="no network for left_leg"):
        load_limb_model("left_leg", tmp_path)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("safety_margin", "abc", "safety_margin.safety_margin_rad is no margin in radians: 'abc'"),
        ("safety_margin_rad", "abc", "is no margin in radians: 'abc'"),
        ("safety_margin_rad", float("nan"), "is no margin in radians: nan"),
        ("safety_margin_rad", -5.0, "is no margin in radians: -5.0"),
        ("gradient_bound", 0.0, "gradient_bound is no bound > 0: 0.0"),
        ("gradient_bound", "2", "gradient_bound is no bound > 0: '2'"),
    ],
)
def test_card_numbers_that_mean_nothing_are_refused(network_copy, field, value, message):
    """A NaN safety margin made every pose unsafe, -5 rad none, and a string one failed deep in numpy."""
    card = json.loads((network_copy / "left_arm.json").read_text())
    if field == "safety_margin_rad":
        card["safety_margin"][field] = value
    else:
        card[field] = value
    (network_copy / "left_arm.json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match=re.escape(message)):
        load_limb_model("left_arm", network_copy)


@pytest.mark.parametrize("kind", ["the folder a file", "the card a folder", "the card not text"])
def test_unreadable_networks_are_a_clear_error(tmp_path, kind):
    directory = tmp_path / "networks"
    if kind == "the folder a file":
        directory.write_text("")
    else:
        directory.mkdir()
        card = directory / "left_arm.json"
        card.mkdir() if kind == "the card a folder" else card.write_bytes(b"\xff\xfe\x00" * 8)
    with pytest.raises(ModelError, match=re.escape(str(directory / "left_arm.json"))):
        load_limb_model("left_arm", directory)


def test_card_for_another_limb_is_refused(network_copy):
    card = json.loads((network_copy / "left_arm.json").read_text())
    card["limb"] = "right_arm"
    (network_copy / "left_arm.json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="card is for limb 'right_arm'"):
        load_limb_model("left_arm", network_copy)


def test_unknown_output_is_refused(network_copy):
    card = json.loads((network_copy / "left_arm.json").read_text())
    card["architecture"]["output"] = "softmax"
    (network_copy / "left_arm.json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="output 'softmax'"):
        load_limb_model("left_arm", network_copy)


def test_weights_never_unpickled(network_copy):
    weights = network_copy / "left_arm.npz"
    np.savez(weights, weight_0=np.array([object()], dtype=object))
    card = json.loads((network_copy / "left_arm.json").read_text())
    card["weights_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()
    (network_copy / "left_arm.json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="unreadable weights"):
        load_limb_model("left_arm", network_copy)
