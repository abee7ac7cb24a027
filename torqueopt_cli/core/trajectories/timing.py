"""Timing laws σ(t): normalised progress from 0 at t = 0 to 1 at t = T, at rest outside."""

from __future__ import annotations

import numpy as np

TIMING_LAWS = ("sin2", "quintic", "linear")


def timing(law: str, t: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluate a timing law and its derivatives.

    Args:
        law: ``"sin2"`` (σ = sin²(πt/(2T)), the paper's), ``"quintic"``
            (10τ³ − 15τ⁴ + 6τ⁵, rest-to-rest with zero acceleration) or
            ``"linear"`` (σ = t/T, constant speed).
        t: Times in [s].
        duration: T in [s]; σ = 1 and its derivatives are 0 for t ≥ T.

    Returns:
        σ, σ̇ in [1/s], σ̈ in [1/s²], each shaped like t.
    """
    t = np.asarray(t, dtype=float)
    T = float(duration)
    tau = np.clip(t / T, 0.0, 1.0)
    inside = (t >= 0.0) & (t <= T)
    if law == "sin2":
        s = np.sin(np.pi * tau / 2.0) ** 2
        sd = np.pi / (2.0 * T) * np.sin(np.pi * tau)
        sdd = np.pi**2 / (2.0 * T**2) * np.cos(np.pi * tau)
    elif law == "quintic":
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        sd = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T
        sdd = (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2
    elif law == "linear":
        s = tau
        sd = np.full_like(tau, 1.0 / T)
        sdd = np.zeros_like(tau)
    else:
        raise ValueError(f"unknown timing law {law!r}; one of {TIMING_LAWS}")
    return s, np.where(inside, sd, 0.0), np.where(inside, sdd, 0.0)
