"""How a table compares values: which tie with the best (set in bold; ties within a
relative tolerance or below a noise floor), and a value relative to a baseline's.
"""

from __future__ import annotations

import math

from torqueopt_cli.report.metrics import TIE_RTOL
from torqueopt_cli.report.numbers import SIGNIFICANT, round_sig
from torqueopt_cli.store.columns import Better, Relative


def _tied(v: float, best: float, rtol: float, floor: float) -> bool:
    """Whether `v` ties with `best`: equal as shown, within `rtol` of it, or both below `floor`."""
    if round_sig(v) == round_sig(best):
        return True
    if abs(v) <= floor and abs(best) <= floor:
        return True
    return abs(v - best) <= rtol * abs(best)


def _best_flags(
    values: list[float | None], better: Better, rtol: float = TIE_RTOL, floor: float = 0.0
) -> list[bool]:
    """Which values tie with the best (`_tied`; None: failed or missing).

    Args:
        values: The values, in the unit shown.
        better: Which way is better (None: not ranked, nothing bold).
        rtol: Relative tolerance of a tie.
        floor: Noise floor in the unit shown (values below it are all equal).
    """
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if better is None or not finite:
        return [False] * len(values)
    best = min(finite) if better == "lower" else max(finite)
    return [v is not None and math.isfinite(v) and _tied(v, best, rtol, floor) for v in values]


def _relative(
    value: float, base: float, kind: Relative, displayed: bool = False, floor: float = 0.0
) -> float:
    """value / base or value − base (NaN when undefined).

    With `displayed`, a difference below half the last shown digit of the
    larger operand (at `SIGNIFICANT` figures) is returned as 0: it is noise
    at the precision the table shows the values with. Two values below the
    column's noise `floor` are equal (ratio 1, difference 0); a ratio to a
    baseline below the floor is noise over noise, NaN (shown as —).
    """
    if not (math.isfinite(value) and math.isfinite(base)):
        return float("nan")
    if displayed and abs(base) <= floor:
        if abs(value) <= floor:
            return 0.0 if kind == "difference" else 1.0
        if kind == "ratio":
            return float("nan")
    if kind == "difference":
        diff = value - base
        ref = max(abs(value), abs(base))
        if displayed and ref > 0:
            quantum = 10.0 ** (math.floor(math.log10(ref)) - (SIGNIFICANT - 1))
            if abs(diff) < 0.5 * quantum:
                return 0.0
        return diff
    if base == 0:
        return 1.0 if value == 0 else float("nan")
    return value / base
