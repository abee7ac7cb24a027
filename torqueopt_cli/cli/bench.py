"""`torqueopt bench`: the per-step cost of each method split into parts, beside the
kernels' floor."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from torqueopt_cli.cli.common import app, guarded, max_memory_option
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import out


@app.command(cls=HelpCommand)
@guarded
def bench(
    config: Annotated[
        Path | None,
        typer.Argument(metavar="CONFIG", help="Config (default: the paper's line with limits)."),
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option(
            "--steps",
            min=1,
            metavar="N",
            help="Control steps per repeat (default: the first scenario's whole run; "
            "--smoke: 300).",
        ),
    ] = None,
    repeat: Annotated[int, typer.Option("--repeat", min=1, metavar="K", help="Repetitions.")] = 1,
    smoke: Annotated[
        bool, typer.Option("--smoke", help="300 steps per method (unless --steps).")
    ] = False,
    csv: Annotated[
        Path | None, typer.Option("--csv", metavar="FILE", help="Also write the table as CSV.")
    ] = None,
    json_out: Annotated[
        Path | None, typer.Option("--json", metavar="FILE", help="Also write JSON.")
    ] = None,
    max_memory: Annotated[float | None, max_memory_option("the run timed")] = None,
) -> None:
    """Per-step cost of each method split into parts, beside the kernels' floor."""
    import platform

    from torqueopt_cli.api import timing  # here, not at the top: CLI start-up time

    result = timing.bench(config, steps, repeat, smoke, csv, json_out, max_memory)
    rows = result.rows
    table = Table(title=f"torqueopt bench: {result.name} ({platform.machine()}, "
                  f"{os.cpu_count()} cores) — medians (p90) in µs")  # fmt: skip
    table.caption = (
        "solve time = assembly + solve (from the robot terms to θ̈, the span of the summary's "
        "solve-time columns, the same in every loop); path 'compiled': the Pinocchio pass from "
        "Python, then one kernel call (its parts stamped inside it); 'hybrid': compiled "
        "assembly and integration around the method's Python solve"
    )
    for col in timing.TABLE_COLUMNS:
        table.add_column(col, justify="left" if col in ("method", "path") else "right")
    for r in rows:
        if "step_median_us" not in r:
            table.add_row(r["method"], r["path"], *["—"] * 7, r["status"])
            continue
        cells = [f"{r[f'{p}_median_us']:.1f} ({r[f'{p}_p90_us']:.1f})" for p in timing.PARTS]
        table.add_row(
            r["method"], r["path"], *cells,
            f"{r['step_median_us']:.1f} ({r['step_p90_us']:.1f})",
            f"{r['floor_median_us']:.1f}", f"{r['step_over_floor']:.2f}",
            f"{r['real_time_factor']:.1f}",
        )  # fmt: skip
    out.print(table)
    timed = [r for r in rows if "step_p99_us" in r]
    if timed:  # a controller's view: the worst full steps and those over the deadline
        tail = Table(title=f"the full step's tail in µs; deadline misses: full steps over "
                           f"{_deadline_text(timed)}")  # fmt: skip
        for col in ("method", "median", "p99", "p99.9", "max", "deadline misses"):
            tail.add_column(col, justify="left" if col == "method" else "right")
        for r in timed:
            tail.add_row(r["method"], f"{r['step_median_us']:.1f}", f"{r['step_p99_us']:.1f}",
                         f"{r['step_p999_us']:.1f}", f"{r['step_max_us']:.1f}",
                         f"{r['deadline_misses']}")  # fmt: skip
        out.print(tail)
    for r in rows:
        if "settling_steps" in r:  # a network's solve time: settled steps vs settling ones
            out.print(settling_text(r), markup=False, highlight=False, soft_wrap=True)
    out.print(f"measured on {result.measured_on()}", markup=False, highlight=False, soft_wrap=True)
    timed_conditions = [r for r in rows if "conditions_us" in r]
    if timed_conditions:  # after the loop, on its records: outside every span above
        out.print(
            "optimality conditions (after the run, per step): "
            + ", ".join(f"{r['method']} {r['conditions_us']:.1f} µs" for r in timed_conditions)
        )
    for r in rows:
        if "plant_median_us" in r:  # the [plant]'s forward dynamics beside one Pinocchio pass
            out.print(
                f"{r['method']}: the plant's forward dynamics (ABA) {r['plant_median_us']:.1f} µs "
                f"= {r['plant_over_pass']:.2f}× the Pinocchio pass ({r['pass_median_us']:.1f} µs)"
            )
    timing.write_bench(rows, csv, json_out)


def _deadline_text(rows: list[dict]) -> str:
    """The deadline(s) of the timed rows, e.g. ``1 ms``."""
    values = sorted({r["deadline_s"] for r in rows})
    return ", ".join(f"{v * 1e3:g} ms" for v in values)


def settling_text(r: dict) -> str:
    """A network's solve time split into its settling work (`runner.bench.settling_split`)."""
    if not r["settling_steps"]:
        return (f"{r['method']}: every timed step on one linear piece (median solve "
                f"{r['settled_median_us']:.1f} µs): no settling")  # fmt: skip
    return (
        f"{r['method']}: {r['settling_steps']} settling steps (more than one linear piece, up to "
        f"{r['max_pieces']}) take {100 * r['settling_share']:.1f} % of the solve time; median "
        f"solve {r['settled_median_us']:.1f} µs on one piece, {r['settling_median_us']:.1f} µs "
        "settling"
    )
