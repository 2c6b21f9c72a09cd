"""Shared fixtures: the shipped robot and gains, and freshly built cores."""

from __future__ import annotations

import pytest

from leadthrough.gains import Cores, Gains, load_gains, make_cores
from services.common.robot import PlanarArm, RobotConfig, load_robot


@pytest.fixture(scope="session")
def robot() -> RobotConfig:
    return load_robot()


@pytest.fixture(scope="session")
def gains() -> Gains:
    return load_gains()


@pytest.fixture(scope="session")
def arm(robot: RobotConfig) -> PlanarArm:
    return PlanarArm(robot)


@pytest.fixture
def cores(robot: RobotConfig, gains: Gains) -> Cores:
    return make_cores(robot, gains)
