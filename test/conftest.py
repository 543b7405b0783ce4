"""Shared fixtures: real objects only (the oracle's tables, the shipped networks, a private ROS domain)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy

from human_limits_ros.model import LimbModel, load_limb_model
from human_limits_ros.oracle import POSEPRIOR_ENV, PosePrior, default_poseprior_dir, poseprior_available
from human_limits_ros.testing import copy_networks, private_domain_id


@pytest.fixture(scope="session")
def oracle() -> PosePrior:
    """Akhter & Black's oracle; tests that need it skip where the tables are absent (a user's machine)."""
    if not poseprior_available():
        pytest.skip(f"pose prior tables not found at {default_poseprior_dir()} (set {POSEPRIOR_ENV})")
    return PosePrior()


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


@pytest.fixture(scope="module")
def domain() -> Iterator[int]:
    """A private ROS_DOMAIN_ID, loopback only, for this process while the module's tests run."""
    domain = private_domain_id()
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("ROS_DOMAIN_ID", str(domain))
        patch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield domain


@pytest.fixture(scope="module")
def ros(domain) -> Iterator[None]:
    """rclpy in this process, on the module's private domain."""
    rclpy.init(domain_id=domain)
    yield
    rclpy.try_shutdown()
