"""Shared fixtures: real objects only (the oracle's tables, the shipped networks)."""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import pytest

from human_limits_ros.model import LimbModel, load_limb_model
from human_limits_ros.oracle import POSEPRIOR_ENV, PosePrior, default_poseprior_dir, poseprior_available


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
