"""Desired tool-tip paths (Zhang & Wang's Section V: circles, a line), with analytic derivatives.

Each trajectory starts from the robot's tool-tip position r0 at t = 0 and is
evaluated on a whole time grid at once (the simulation precomputes it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torqueopt_cli.core.trajectories.timing import TIMING_LAWS, timing

__all__ = ["TIMING_LAWS", "Circle", "Line", "Trajectory", "timing"]


@dataclass(frozen=True)
class Trajectory:
    """Base class: a path of the tool tip in the base frame.

    Attributes:
        start: Tool-tip position r0 at t = 0 in [m], shape (3,).
        duration: Motion time T in [s]; the tip rests at the end point after T.
        timing_law: Name of the timing law σ(t) (see `timing`).
    """

    start: np.ndarray
    duration: float
    timing_law: str = "sin2"

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position [m], velocity [m/s] and acceleration [m/s²], each (len(t), 3)."""
        raise NotImplementedError


@dataclass(frozen=True)
class Line(Trajectory):
    """Straight line r(t) = r0 + L·σ(t)·d̂.

    Attributes:
        length: L in [m].
        direction: Direction d (normalised here), shape (3,).
    """

    length: float = 0.30
    direction: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def evaluate(self, t):
        d = np.asarray(self.direction, dtype=float)
        d = d / np.abs(d).max()  # first to O(1): the norm of [1e200, 1e200, 1e200] overflows
        d = d / np.linalg.norm(d)
        s, sd, sdd = timing(self.timing_law, t, self.duration)
        L = self.length
        return (
            self.start + L * s[:, None] * d,
            L * sd[:, None] * d,
            L * sdd[:, None] * d,
        )


@dataclass(frozen=True)
class Circle(Trajectory):
    """Circle of radius R through r0, in a plane tilted by α about the x axis.

    r(t) = r0 + R·[cos φ − 1, sin φ cos α, sin φ sin α], φ(t) = 2π·turns·σ(t).

    Attributes:
        radius: R in [m].
        tilt: α in [rad].
        turns: Number of revolutions (1 in the paper).
    """

    radius: float = 0.10
    tilt: float = np.pi / 6
    turns: float = 1.0

    def evaluate(self, t):
        s, sd, sdd = timing(self.timing_law, t, self.duration)
        k = 2.0 * np.pi * self.turns
        phi, phid, phidd = k * s, k * sd, k * sdd
        ca, sa = np.cos(self.tilt), np.sin(self.tilt)
        c, sn = np.cos(phi), np.sin(phi)
        R = self.radius
        u = np.stack([c - 1.0, sn * ca, sn * sa], axis=1)  # position shape
        du = np.stack([-sn, c * ca, c * sa], axis=1)  # d/dφ
        ddu = np.stack([-c, -sn * ca, -sn * sa], axis=1)  # d²/dφ²
        pos = self.start + R * u
        vel = R * phid[:, None] * du
        acc = R * (phidd[:, None] * du + (phid**2)[:, None] * ddu)
        return pos, vel, acc
