"""`torqueopt sweep` and `torqueopt sweep-report`: parameter grids and random tasks (the work
is `api.sweeps`'s; the progress bar and the tables are here)."""

from __future__ import annotations

import shlex
import time
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from torqueopt_cli.cli.common import app, guarded, max_memory_option
from torqueopt_cli.cli.figure_options import color_option, method_label_option, style_option
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import err, out
from torqueopt_cli.exceptions import SweepError
from torqueopt_cli.report.numbers import format_sig
from torqueopt_cli.runtime import interrupts
from torqueopt_cli.store.columns import REPORT


class Executor(StrEnum):
    local = "local"
    dask = "dask"


def _report_cell(name: str, value) -> str:
    """One cell of the sweep report in its column's display unit."""
    if name == "success_rate":
        return f"{100 * value:.1f} %"
    if REPORT[name].kind == "int":
        return str(value)
    return format_sig(value, REPORT[name].display[1])


def print_report(frame, by: list[str], console: Console = out, title: str = "") -> None:
    """The per-method aggregate table of a sweep (errors in mm, times in µs)."""
    table = Table(title=title or "torqueopt sweep report (error and time statistics: ok cases)")
    table.add_column("method")
    for col in by:
        table.add_column(escape(col))
    shown = [name for name in REPORT if name not in ("ok", "failures")]
    for name in shown:
        table.add_column(escape(REPORT[name].header(name)), justify="right")
    table.add_column("failures")
    for row in frame.to_dict("records"):
        table.add_row(
            escape(str(row["method"])),
            *[escape(str(row[c])) for c in by],
            *[_report_cell(name, row[name]) for name in shown],
            escape(row["failures"]),
        )
    console.print(table)


def planning_progress(quiet: bool, console: Console = err):
    """A `plan_sweep` progress callback: "planning i/N grid points" on stderr, if it takes long.

    Shown after one second, refreshed at most ten times a second and cleared at the end;
    no refresh thread (the local pool may fork its workers afterwards).
    """
    if quiet or not console.is_terminal:
        return None
    state = {"start": time.perf_counter(), "shown": 0.0}

    def tick(done: int, total: int) -> None:
        now = time.perf_counter()
        if done + 1 >= total:  # the last point: clear the line if one was shown
            if state["shown"]:
                console.file.write("\r" + " " * 60 + "\r")
                console.file.flush()
            return
        if now - state["start"] < 1.0 or now - state["shown"] < 0.1:
            return
        state["shown"] = now
        console.file.write(f"\rplanning the sweep: {done + 1}/{total} grid points")
        console.file.flush()

    return tick


@app.command(cls=HelpCommand)
@guarded
def sweep(
    config: Annotated[
        Path, typer.Argument(metavar="CONFIG", help="TOML config with a \\[sweep] table.")
    ],
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs", "-j", min=1, metavar="N", help="Worker processes (default: CPU count)."
        ),
    ] = None,
    executor: Annotated[
        Executor,
        typer.Option(
            "--executor",
            metavar="[local|dask]",
            help="local: process pool; dask: dask.distributed.",
        ),
    ] = Executor.local,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            metavar="ADDRESS",
            help="dask: address of a running scheduler (tcp://host:8786).",
        ),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Complete an interrupted sweep in OUT.")
    ] = False,
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", metavar="DIR", help="Results directory (default results/<name>-sweep)."
        ),
    ] = None,
    force: Annotated[
        bool,
        typer.Option("--force", help="Delete OUT first if it is a torqueopt results directory."),
    ] = False,
    timeseries: Annotated[
        bool, typer.Option("--timeseries", help="Keep each case's time series in OUT/timeseries/.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress, no report.")] = False,
    max_memory: Annotated[float | None, max_memory_option("the cases in flight")] = None,
) -> None:
    """Run every case of CONFIG's \\[sweep] (grid × random tasks × methods), in parallel.

    Each finished case is saved at once in OUT/cases/, so an interrupted sweep
    loses only the cases in flight; --resume runs the rest.
    """
    from torqueopt_cli.api import sweeps  # here, not at the top: CLI start-up time

    planned = sweeps.plan_sweep_run(
        config,
        out_dir,
        jobs=jobs,
        executor=executor.value,
        scheduler=scheduler,
        resume=resume,
        force=force,
        timeseries=timeseries,
        max_memory=max_memory,
        on_planning=planning_progress(quiet),
    )
    plan, target = planned.plan, planned.target
    with planned.opened() as run:  # from the check of OUT to its summary: one writer at a time
        pending, reused = run.pending, run.reused
        if not quiet:
            note = f", {reused} already done" if reused else ""
            dup = f", {plan.duplicates} duplicate cases run once" if plan.duplicates else ""
            err.print(
                f"{plan.name}: {len(plan.cases)} cases ({plan.grid_points} grid points{dup}{note})",
                markup=False,
                highlight=False,
            )
            stale = run.stale()
            if stale:
                err.print(
                    f"note: {stale} case files in {run.store.cases_dir} are not in this sweep",
                    markup=False,
                )
        progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("failed {task.fields[failed]}"),
            TextColumn("remaining {task.fields[remaining]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=err,
            disable=quiet,
            transient=True,
        )

        def on_case(done: int, failed: int) -> None:
            progress.update(task, advance=1, failed=failed, remaining=len(pending) - done)

        task = progress.add_task(plan.name, total=len(pending), failed=0, remaining=len(pending))
        try:
            run.execute(on_case, on_start=progress.start)  # its refresh thread: once started
        except (KeyboardInterrupt, SweepError):
            progress.stop()
            saved = (
                f"{run.saved()} of {len(plan.cases)} cases "
                f"saved in {target}; run the same command with --resume to finish"
            )
            if interrupts.received() is not None:
                interrupts.note(saved)  # part of the one "interrupted" line
            else:
                err.print(saved, markup=False, highlight=False)
            raise
        finally:
            progress.stop()
        run.finish()
        if not quiet:
            print_report(run.report(), [])
            err.print(f"results written to {target}", markup=False, highlight=False)
            quoted = shlex.quote(str(target))
            err.print(f"next: torqueopt sweep-report {quoted} --plot FILE  (its figure)\n"
                      f"      torqueopt compare {quoted}", markup=False, highlight=False,
                      soft_wrap=True)  # fmt: skip


@app.command("sweep-report", cls=HelpCommand)
@guarded
def sweep_report(
    results: Annotated[
        Path, typer.Argument(metavar="OUT", help="A sweep's results directory (or summary.csv).")
    ],
    by: Annotated[
        list[str] | None,
        typer.Option(
            "--by",
            metavar="COLUMN",
            help="Also split by these columns (a grid path, task_kind, …); repeatable.",
        ),
    ] = None,
    csv: Annotated[
        Path | None,
        typer.Option("--csv", metavar="FILE", help="Also write the table as CSV (SI units)."),
    ] = None,
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            metavar="FILE",
            help="Also draw success rate and max position error per method (.png, .pdf, "
            ".svg), against the first --by column if given.",
        ),
    ] = None,
    style: Annotated[str, style_option()] = "default",
    color: Annotated[list[str] | None, color_option()] = None,
    method_label: Annotated[list[str] | None, method_label_option()] = None,
) -> None:
    """Per method: success rate, max position error and solve-time distribution of a sweep."""
    from torqueopt_cli.api import sweeps  # here, not at the top: CLI start-up time
    from torqueopt_cli.figures.options import figure_settings  # (start-up)

    style, colours, labels = figure_settings(style, color, method_label)
    report = sweeps.sweep_report(results, by, csv, plot, style, colours, labels)
    print_report(report.frame, report.keys)
    out.print(f"measured on {report.measured_on()}", markup=False, highlight=False,
              soft_wrap=True)  # fmt: skip
    report.write()
