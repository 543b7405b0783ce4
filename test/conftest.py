"""Shared fixtures: real objects only (the oracle's tables, the shipped networks, a private ROS domain, quick
networks trained once, feature maps)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import xacro

from human_limits_ros.features import BIN_CHANNELS, PLANES, FeatureMap, fourier_projection, uses_frame_reference
from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import LimbModel, load_limb_model
from human_limits_ros.oracle import POSEPRIOR_ENV, PosePrior, default_poseprior_dir, poseprior_available
from human_limits_ros.precompile import remove_stale_caches
from human_limits_ros.testing import MODELS_ENV, copy_networks, models_dir, reserved_domain


def pytest_sessionstart(session: pytest.Session) -> None:
    """No test runs stale kernels: a pytest run straight after an edit, without ``make setup``, first removes the
    numba caches older than the sources, as precompile does (docs/packaging.md); they compile again on first use."""
    removed = remove_stale_caches()
    if removed:
        print(f"\nremoved {removed} numba cache files older than the sources (precompile.remove_stale_caches)")


@pytest.fixture(scope="session")
def oracle() -> PosePrior:
    """Akhter & Black's oracle; tests that need it skip where the tables are absent (a user's machine)."""
    if not poseprior_available():
        pytest.skip(f"pose prior tables not found at {default_poseprior_dir()} (set {POSEPRIOR_ENV})")
    return PosePrior()


@pytest.fixture(scope="session")
def ros4hri_urdf() -> str:
    """The ROS4HRI human model (human-tpl.xacro, BSD) expanded by xacro for body id b1; tests skip without it."""
    xacro_file = models_dir() / "ros4hri_human_description" / "human-tpl.xacro"
    if not xacro_file.is_file():
        pytest.skip(f"ROS4HRI human model not found at {xacro_file} (set {MODELS_ENV})")
    return xacro.process_file(str(xacro_file), mappings={"id": "b1", "height": "1.75"}).toxml()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def models() -> Callable[[str], LimbModel]:
    """limb name -> its shipped network, each loaded once per session."""
    return functools.cache(load_limb_model)


@pytest.fixture(scope="session")
def networks(tmp_path_factory) -> Path:
    """A private copy of the shipped networks for the nodes the tests start (testing.copy_networks)."""
    return copy_networks(tmp_path_factory.mktemp("node") / "networks")


@pytest.fixture(scope="session")
def trained(oracle, tmp_path_factory) -> Path:
    """Quick networks of three limbs (seed 7) as human-limits-train writes them, trained once for test_training
    and test_training_cli; tests copy them before changing them."""
    from human_limits_ros.training_cli import main as train  # torch: imported by the sessions that train only

    output = tmp_path_factory.mktemp("networks")
    for limb in ("left_arm", "right_arm", "left_leg"):
        assert train(["--limb", limb, "--quick", "--seed", "7", "--output", str(output), "--no-progress"]) == 0
    return output


def random_feature_map(name: str, feature_set: str, rng: np.random.Generator) -> FeatureMap:
    """The feature map of ``feature_set`` for limb ``name`` with random projection, reference, frame and tables."""
    spec = LIMBS[name]
    projection = fourier_projection(spec, 16, 3.0, rng) if "fourier" in feature_set else None
    parts = feature_set.split("+")
    reference = rng.normal(size=3) if uses_frame_reference(feature_set) else None
    bins = "bins" in parts
    bin_frame = np.linalg.qr(rng.normal(size=(3, 3)))[0] if bins else None
    channels = BIN_CHANNELS + 4 * PLANES * ("planes" in parts)
    bin_table = rng.normal(size=(60, 120, channels)) if bins else None
    channels2 = BIN_CHANNELS + 4 * PLANES * ("planes2" in parts)
    bin_table2 = rng.normal(size=(60, 120, channels2)) if "bins2" in parts else None
    return FeatureMap(spec, feature_set, projection, reference, bin_frame=bin_frame, bin_table=bin_table,
                      bin_table2=bin_table2)  # fmt: skip


@pytest.fixture(scope="session")
def feature_map() -> Callable[[str, str, np.random.Generator], FeatureMap]:
    """(limb, feature set, rng) -> a random FeatureMap (random_feature_map), for test_features and
    test_torch_features."""
    return random_feature_map


@pytest.fixture(scope="module")
def domain() -> Iterator[int]:
    """A ROS_DOMAIN_ID reserved on this machine (testing.reserved_domain), loopback only, for this process while
    the module's tests run."""
    with reserved_domain() as domain, pytest.MonkeyPatch.context() as patch:
        patch.setenv("ROS_DOMAIN_ID", str(domain))
        patch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield domain


@pytest.fixture(scope="module")
def ros(domain) -> Iterator[None]:
    """rclpy in this process, on the module's private domain."""
    rclpy.init(domain_id=domain)
    yield
    rclpy.try_shutdown()
