"""What a comparison request selects (scenarios, metrics, a baseline method), checked
against the results: a one-line `CompareError` with the closest name otherwise.
"""

from __future__ import annotations

import difflib

import pandas as pd

from torqueopt_cli.exceptions import CompareError
from torqueopt_cli.report.metrics import METRICS, TEXT_METRICS


def _suggest(name: str, choices: list[str]) -> str:
    close = difflib.get_close_matches(name, choices, n=1)
    hint = f"did you mean '{close[0]}'? " if close else ""
    return f"{hint}choose from: {', '.join(choices)}"


def select_scenarios(frame: pd.DataFrame, scenarios: list[str] | None) -> pd.DataFrame:
    """Keep the rows of the given scenarios (all when None or empty).

    Raises:
        CompareError: A scenario is not in the results.
    """
    if not scenarios:
        return frame
    available = list(dict.fromkeys(frame["scenario"]))
    for name in scenarios:
        if name not in available:
            raise CompareError(
                "--scenario", f"no scenario '{name}' in the results; " + _suggest(name, available)
            )
    return frame[frame["scenario"].isin(scenarios)].reset_index(drop=True)


def check_metrics(metrics: list[str]) -> list[str]:
    """Check metric names against `METRICS`.

    Raises:
        CompareError: Unknown or non-numeric column.
    """
    for name in metrics:
        if name not in METRICS and name not in TEXT_METRICS:
            raise CompareError(
                "--metrics",
                f"'{name}' is not a numeric summary column or "
                f"{', '.join(TEXT_METRICS)}; " + _suggest(name, [*METRICS, *TEXT_METRICS]),
            )
    return list(dict.fromkeys(metrics))


def check_baseline(frame: pd.DataFrame, baseline: str | None) -> None:
    """Raises `CompareError` when `baseline` is given and is not a method of `frame`."""
    methods = list(dict.fromkeys(frame["method"]))
    if baseline is not None and baseline not in methods:
        raise CompareError(
            "--baseline", f"no method '{baseline}' in the results; " + _suggest(baseline, methods)
        )
