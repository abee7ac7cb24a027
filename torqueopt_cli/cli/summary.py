"""The end-of-run summary tables of `torqueopt run` (`print_summary`): one per scenario,
fitted to the console's width."""

from __future__ import annotations

import io
import math
import os
import re
import textwrap

from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from torqueopt_cli.cli.streams import out
from torqueopt_cli.report.numbers import format_sig
from torqueopt_cli.store.columns import RUN_TABLE, SUMMARY


def print_summary(summary, console: Console = out) -> None:
    """The end-of-run tables, one per scenario: the `columns.RUN_TABLE` columns in their
    display units.

    Method names are never cut and numbers never wrap: headers wrap instead, the
    ``loop`` column (also in summary.csv) is left out when the table would not fit the
    console's width otherwise (``COLUMNS`` when set: a pipe or a log), then long method
    labels fold, then (below ~90 columns) the last metrics are left out, named in the
    caption.
    """
    width = _columns() or console.width
    for scenario, rows in summary.groupby("scenario", sort=False):
        table = _summary_table(str(scenario), rows, loop=True)
        shown = list(RUN_TABLE)
        if _natural_width(table) > width:
            table = _fitted(str(scenario), rows, shown, width)
        while _natural_width(table) > width and len(shown) > 1:
            # Narrower still (80 columns): the last metrics go, named in the caption, rather
            # than let the table squeeze the status column away.
            shown.pop()
            table = _fitted(str(scenario), rows, shown, width)
        console.print(table, width=width)


def _fitted(scenario: str, rows, metrics: list[str], width: int) -> Table:
    """The table without the loop column, its long method labels folded if it is wider
    than `width` (never shorter than 12 characters a line)."""
    table = _summary_table(scenario, rows, loop=False, metrics=metrics)
    over = _natural_width(table) - width
    if over <= 0:
        return table
    longest = max(len(str(m)) for m in rows["method"])
    return _summary_table(scenario, rows, loop=False, fold=max(12, longest - over),
                          metrics=metrics)  # fmt: skip


def _natural_width(table: Table) -> int:
    """The width `table` takes with room enough (its rendered lines, edges included)."""
    probe = Console(file=io.StringIO(), width=10_000, color_system=None)
    with probe.capture() as captured:
        probe.print(table)
    return max((len(line) for line in captured.get().splitlines()), default=0)


def _columns() -> int | None:
    """``COLUMNS`` from the environment, when it is a positive number."""
    try:
        value = int(os.environ.get("COLUMNS", ""))
    except ValueError:
        return None
    return value if value > 0 else None


def fold_label(label: str, width: int) -> list[str]:
    """`label` in lines of at most `width` characters, broken after ``_:.-,]`` where it can
    (``simplified_dual_`` / ``network``), inside a word only when a part is longer."""
    lines: list[str] = []
    line = ""
    for part in re.findall(r"[^_:.\-,\]]*[_:.\-,\]]?", label):
        if not part:
            continue
        if line and len(line) + len(part) > width:
            lines.append(line)
            line = ""
        line += part
        while len(line) > width:
            lines.append(line[:width])
            line = line[width:]
    return [*lines, line] if line else lines


def _summary_table(
    scenario: str, rows, loop: bool, fold: int | None = None, metrics: list[str] | None = None
) -> Table:
    """One scenario's rows of the end-of-run summary (`print_summary`): with the ``loop``
    column or not, method labels folded at `fold` characters (None: never), the `metrics`
    of `columns.RUN_TABLE` (None: all; any left out are named in the caption)."""
    shown = list(RUN_TABLE) if metrics is None else metrics

    table = Table(title=f"torqueopt summary: {escape(scenario)}", box=box.SIMPLE_HEAD,
                  pad_edge=False, collapse_padding=True)  # fmt: skip
    records = rows.to_dict("records")
    table.add_column("method", justify="left", no_wrap=True)
    if loop:
        table.add_column("loop", justify="left", no_wrap=True)
    else:
        dropped = ["loop", *(SUMMARY[n].header(n) for n in RUN_TABLE if n not in shown)]
        what = "the loop column is" if len(dropped) == 1 else f"columns {', '.join(dropped)} are"
        table.caption = f"{escape(what)} left out to fit the width: see summary.csv"
    # Wide enough for its longest word ("infeasible"), not more: every column counts at 100.
    words = [w for r in records for w in str(r["status"]).split()]
    table.add_column("status", justify="left", min_width=max(len(w) for w in ["status", *words]))
    cells = [[format_sig(r[name], SUMMARY[name].display[1]) for name in shown] for r in records]
    for i, name in enumerate(shown):
        # The header wraps to the width of the numbers (no_wrap holds for it too).
        header = SUMMARY[name].header(name)
        fit = max([len(w) for w in header.split()] + [len(row[i]) for row in cells])
        table.add_column(escape("\n".join(textwrap.wrap(header, fit))), justify="right",
                         no_wrap=True)  # fmt: skip
    for row, numbers in zip(records, cells, strict=True):
        status = str(row["status"])
        t = row.get("failure_time_s", float("nan"))
        if status != "ok" and t is not None and math.isfinite(float(t)):  # a stopped run
            status = f"{status} @ {float(t):.3g}\u00a0s"  # the time and unit stay together
        method = str(row["method"])
        if fold:
            method = "\n".join(fold_label(method, fold))
        first = [escape(method)]
        if loop:
            first.append(escape(str(row.get("loop", "") or "")))
        table.add_row(*first, escape(status), *numbers)
    return table
