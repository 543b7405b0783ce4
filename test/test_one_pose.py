import numpy as np
import pytest

from human_limits_ros.feature_kernels import FeatureLayout
from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import SHIPPED_NETWORKS, load_limb_model
from human_limits_ros.one_pose import FIRST_LAYER, MIRROR, _layout, _matrix, _vector

PAPER_NETWORKS = SHIPPED_NETWORKS / "paper"


@pytest.fixture(scope="module", params=[(limb, folder) for limb in LIMBS for folder in ("shipped", "paper")])
def model(request):
    limb, folder = request.param
    return load_limb_model(limb, SHIPPED_NETWORKS if folder == "shipped" else PAPER_NETWORKS)


def test_the_packed_network_is_three_flat_arrays(model):
    doubles, singles, ints = model.network
    assert (doubles.dtype, singles.dtype, ints.dtype) == (np.float64, np.float32, np.int64)
    assert all(array.ndim == 1 and array.flags.c_contiguous for array in model.network)


def test_unpacking_gives_back_every_field_of_the_layout_and_every_layer(model):
    """The compiled views of the packed arrays hold what was packed, field by field, in shape and value."""
    doubles, singles, ints = model.network
    unpacked, packed = _layout(doubles, ints), model.features.layout
    for name, got, expected in zip(FeatureLayout._fields, unpacked, packed, strict=True):
        if isinstance(expected, np.ndarray):
            assert got.shape == expected.shape and got.dtype == expected.dtype, name
            assert np.array_equal(got, expected), name
        else:
            assert type(got) is type(expected) and got == expected, name
    assert np.array_equal(_vector(doubles, ints, MIRROR), model.spec.mirror_signs)
    assert ints[0] == len(model.weights)
    for k, (weight, bias) in enumerate(zip(model.weights, model.biases, strict=True)):
        assert np.array_equal(_matrix(singles, ints, FIRST_LAYER + 2 * k), weight.astype(np.float32))
        assert np.array_equal(_vector(singles, ints, FIRST_LAYER + 2 * k + 1), bias.astype(np.float32))
