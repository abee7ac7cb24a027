"""Trajectories (`core/trajectories/`): analytic derivatives against finite differences, paper
geometry, degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest

from torqueopt_cli.core.trajectories import TIMING_LAWS, Circle, Line

R0 = np.array([0.4521, -0.15005, 0.68805])
CASES = (
    [Line(R0, 10.0, law, 0.3, (1.0, 1.0, 1.0)) for law in TIMING_LAWS]
    + [Circle(R0, 10.0, law, 0.1, np.pi / 6) for law in TIMING_LAWS]
    + [
        Circle(R0, 4.0, "sin2", 0.2, 0.3, 2.0),
        Line(R0, 3.0, "quintic", 0.5, (0.0, -1.0, 2.0)),
    ]
)


@pytest.mark.parametrize("traj", CASES, ids=lambda t: f"{type(t).__name__}-{t.timing_law}")
def test_derivatives_match_finite_differences(traj):
    t = np.linspace(0.01, traj.duration - 0.01, 97)
    h = 1e-5
    p, v, a = traj.evaluate(t)
    pp, vp, _ = traj.evaluate(t + h)
    pm, vm, _ = traj.evaluate(t - h)
    np.testing.assert_allclose(v, (pp - pm) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(a, (vp - vm) / (2 * h), atol=1e-7)


def test_starts_at_r0_and_rests_at_the_ends():
    for traj in CASES:
        p, v, a = traj.evaluate(np.array([0.0, traj.duration, traj.duration + 1.0]))
        np.testing.assert_allclose(p[0], R0, atol=1e-15)
        rest = [2] if traj.timing_law == "linear" else [0, 2]  # constant speed starts moving
        np.testing.assert_allclose(v[rest], 0.0, atol=1e-15)
        np.testing.assert_allclose(p[1], p[2], atol=1e-15)


def test_paper_geometry():
    line = Line(R0, 10.0, "sin2", 0.3, (1.0, 1.0, 1.0))
    end = line.evaluate(np.array([10.0]))[0][0]
    np.testing.assert_allclose(np.linalg.norm(end - R0), 0.3)
    np.testing.assert_allclose((end - R0) / 0.3, np.ones(3) / np.sqrt(3))
    circle = Circle(R0, 10.0, "sin2", 0.1, np.pi / 6)
    p = circle.evaluate(np.linspace(0, 10, 1001))[0]
    centre = R0 + np.array([-0.1, 0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(p - centre, axis=1), 0.1, atol=1e-14)
    normal = np.array([0.0, -np.sin(np.pi / 6), np.cos(np.pi / 6)])  # x axis tilted by α
    np.testing.assert_allclose((p - centre) @ normal, 0.0, atol=1e-14)
    np.testing.assert_allclose(p[-1], R0, atol=1e-14)  # closes the loop


def test_a_huge_direction_is_still_a_direction():
    # The norm of [1e200, 1e200, 1e200] overflowed: the line became a point, status ok.
    start = np.zeros(3)
    big = Line(start, 10.0, length=0.3, direction=(1e200, 1e200, 1e200))
    unit = Line(start, 10.0, length=0.3, direction=(1.0, 1.0, 1.0))
    t = np.linspace(0.0, 10.0, 11)
    for a, b in zip(big.evaluate(t), unit.evaluate(t), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=0)
