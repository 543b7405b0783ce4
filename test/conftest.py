"""Shared fixtures: real objects only (the oracle's tables, the shipped networks, a private ROS domain)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import xacro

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
