"""Test-wide set-up: MAVLink 2 + dialect before pymavlink is imported, seeded RNGs."""

from __future__ import annotations

from flightcore import mavlink_env

mavlink_env.configure()

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from flightcore.config import Scenario, load_scenario  # noqa: E402


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def paper() -> Scenario:
    return load_scenario("paper")
