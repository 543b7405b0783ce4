"""The features in torch, which training fits through, against features.py's, which the model evaluates."""

import numpy as np
import pytest
import torch

from human_limits_ros.features import FEATURE_SETS
from human_limits_ros.limbs import LIMBS
from human_limits_ros.torch_features import TorchFeatures

# Every limb with every feature set it has the bones for (planes2 reads a third bone: legs only), as test_features.
LIMB_FEATURE_SETS = [(name, feature_set) for name in LIMBS for feature_set in FEATURE_SETS
                     if "planes2" not in feature_set or len(LIMBS[name].segment_directions) >= 3]  # fmt: skip


@pytest.mark.parametrize(("name", "feature_set"), LIMB_FEATURE_SETS)
def test_training_computes_the_features_the_model_ships(name, feature_set, rng, feature_map):
    """Training fits through torch_features, the model evaluates features.py: the same values and pullbacks."""
    shipped = feature_map(name, feature_set, rng)
    trained = TorchFeatures(shipped.spec, feature_set, shipped.projection if "fourier" in feature_set else None,
                            shipped.reference, shipped.softening, shipped.bin_frame).double()  # fmt: skip
    with torch.no_grad():
        for table, values in ((trained.table, shipped.bin_table), (trained.table2, shipped.bin_table2)):
            if table is not None:
                table.copy_(torch.from_numpy(values))
    q = shipped.spec.sample_box(500, rng)
    values, pullback = shipped(q, pullback=True)
    poses = torch.tensor(q, requires_grad=True)
    torch_values = trained(poses)
    weights = rng.normal(size=values.shape)
    (torch_pullback,) = torch.autograd.grad((torch_values * torch.from_numpy(weights)).sum(), poses)
    np.testing.assert_allclose(torch_values.detach().numpy(), values, atol=1e-9)
    np.testing.assert_allclose(torch_pullback.numpy(), pullback(weights), atol=1e-7 * (1 + np.abs(values).max()))
