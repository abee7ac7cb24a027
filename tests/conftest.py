"""Shared fixtures: the PUMA 560 and random states within its limits."""

from __future__ import annotations

import pytest

from torqueopt_cli.robots import load_robot


@pytest.fixture(scope="session")
def puma():
    return load_robot("puma560")


def random_state(robot, rng, speed=1.0):
    q = rng.uniform(0.9 * robot.lower, 0.9 * robot.upper)
    qd = rng.uniform(-speed, speed, robot.n)
    return q, qd
