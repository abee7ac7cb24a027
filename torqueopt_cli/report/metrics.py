"""The summary columns a comparison reports: label, which way is better, how a value is
compared with a baseline's, its noise floor, and the unit it is shown in.

Metric units come from `store.schema.SUMMARY_COLUMNS`; tables show them scaled by
`columns.DISPLAY_UNITS` (m → mm, m/s² → mm/s²; µs, N·m, J·s, rad kept). Which way is
better is declared once per metric (`columns.SUMMARY`), read here into `METRICS`.
"""

from __future__ import annotations

from dataclasses import dataclass

from torqueopt_cli.store import columns
from torqueopt_cli.store.columns import DISPLAY_UNITS, Better, Relative
from torqueopt_cli.store.schema import SUMMARY_COLUMNS


@dataclass(frozen=True)
class MetricSpec:
    """How a summary column is shown and compared.

    Attributes:
        label: Short column header (unit appended from `SUMMARY_COLUMNS`).
        better: ``"lower"`` or ``"higher"`` is better, or None (not ranked).
        relative: How `--baseline` compares a value with the baseline's:
            ``"ratio"`` (value / baseline) or ``"difference"`` (value − baseline).
        floor: Noise floor in the SI unit: two values below it count as equal.
    """

    label: str
    better: Better
    relative: Relative
    floor: float = 0.0


#: Every numeric summary column that can be reported (declared in `columns.SUMMARY`).
METRICS: dict[str, MetricSpec] = {
    name: MetricSpec(c.label, c.better, c.relative, c.floor)
    for name, c in columns.SUMMARY.items()
    if c.label is not None and c.kind != "text"
}
#: Text columns a table may show (never ranked, not in the tidy CSV, which holds numbers).
TEXT_METRICS = ("loop",)

#: Default relative tolerance of ties: values within 1 % of the best are bold too.
TIE_RTOL = 0.01


DEFAULT_SCENARIO_METRIC = "max_position_error_m"
DEFAULT_METHOD_METRICS = (
    "max_position_error_m",
    "max_acceleration_error_m_s2",
    "torque_cost",
    "limit_violation_rad",
    "min_limit_margin_rad",
    "solve_time_median_us",
)


def display_unit(metric: str) -> tuple[str, float]:
    """Unit shown for `metric` and the factor from its SI value, e.g. ``("mm", 1e3)``."""
    unit = SUMMARY_COLUMNS[metric][0]
    return DISPLAY_UNITS.get(unit, (unit, 1.0))
