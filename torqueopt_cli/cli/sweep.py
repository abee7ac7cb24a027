"""`torqueopt sweep` and `torqueopt sweep-report`: parameter grids and random tasks."""

from __future__ import annotations

import os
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
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import err, out
from torqueopt_cli.exceptions import ConfigError, failed_count
from torqueopt_cli.figures.options import (
    PLOT_FORMATS,
    color_option,
    figure_settings,
    method_label_option,
    style_option,
)
from torqueopt_cli.report.numbers import format_sig
from torqueopt_cli.runtime import interrupts
from torqueopt_cli.store.atomic import atomic_write_bytes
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
    from torqueopt_cli.exceptions import ResultsError, SweepError
    from torqueopt_cli.runner.memory import check_memory, memory_limit
    from torqueopt_cli.store.outdir import writer_lock
    from torqueopt_cli.sweep.execute import execute, payload
    from torqueopt_cli.sweep.plan import load_sweep
    from torqueopt_cli.sweep.store import SweepStore, report_frame

    if scheduler and executor != Executor.dask:
        raise SweepError("--scheduler needs --executor dask")
    if scheduler and jobs is not None:
        raise SweepError("--jobs has no effect with --scheduler (the cluster's workers run cases)")
    plan = load_sweep(config, planning_progress(quiet))
    sizes = plan.case_bytes(timeseries)
    if jobs is None:  # the CPU count, fewer if that many cases at once would not fit
        workers = os.cpu_count() or 1
        ranked = sorted((b for _, b in sizes), reverse=True)
        limit, _ = memory_limit(max_memory)
        while workers > 1 and sum(ranked[:workers]) > limit:
            workers -= 1
    else:
        workers = jobs
    # With --scheduler each case runs on a worker of the cluster (its memory is not ours).
    check_memory(sizes, str(config), 1 if scheduler else workers, max_memory,
                 drop="leave out --timeseries" if timeseries else "")  # fmt: skip
    target = out_dir if out_dir is not None else Path("results") / f"{plan.name}-sweep"
    if resume and force:
        raise ResultsError(str(target), "--resume and --force exclude each other")
    with writer_lock(target):  # from the check of OUT to its summary: one writer at a time
        store = SweepStore.prepare(target, resume=resume, force=force, name=plan.name)
        store.write_description(plan)
        done = store.done()
        pending = [c for c in plan.cases if c.case_id not in done]
        reused = len(plan.cases) - len(pending)
        by_id = {c.case_id: c for c in pending}
        if not quiet:
            note = f", {reused} already done" if reused else ""
            dup = f", {plan.duplicates} duplicate cases run once" if plan.duplicates else ""
            err.print(
                f"{plan.name}: {len(plan.cases)} cases ({plan.grid_points} grid points{dup}{note})",
                markup=False,
                highlight=False,
            )
            stale = store.stale(plan)
            if stale:
                err.print(
                    f"note: {stale} case files in {store.cases_dir} are not in this sweep",
                    markup=False,
                )
        counts = {"done": 0, "failed": 0}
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

        def on_result(result: dict) -> None:
            store.write_case(by_id[result["case_id"]], result)
            counts["done"] += 1
            counts["failed"] += failed_count([result["row"]["status"]])
            progress.update(
                task,
                advance=1,
                failed=counts["failed"],
                remaining=len(pending) - counts["done"],
            )

        task = progress.add_task(plan.name, total=len(pending), failed=0, remaining=len(pending))
        start = time.perf_counter()
        try:
            execute(
                [payload(c, timeseries) for c in pending],
                on_result,
                executor=executor.value,
                workers=workers,
                scheduler=scheduler,
                on_start=progress.start,  # its refresh thread only once the workers exist
            )
        except (KeyboardInterrupt, SweepError):
            progress.stop()
            on_disk = store.done()  # what --resume will find (a case may stop mid-count)
            saved = (
                f"{sum(c.case_id in on_disk for c in plan.cases)} of {len(plan.cases)} cases "
                f"saved in {target}; run the same command with --resume to finish"
            )
            if interrupts.received() is not None:
                interrupts.note(saved)  # part of the one "interrupted" line
            else:
                err.print(saved, markup=False, highlight=False)
            raise
        finally:
            progress.stop()
        wall = time.perf_counter() - start
        summary, events = store.gather(plan)
        store.finish(
            plan,
            summary,
            events,
            {
                "executor": executor.value,
                "jobs": None if scheduler else workers,
                "scheduler": scheduler,
                "cases_run": len(pending),
                "cases_reused": reused,
                "wall_time_s": wall,
            },
        )
        if not quiet:
            print_report(report_frame(summary), [])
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
    from torqueopt_cli.store.atomic import atomic_write_text
    from torqueopt_cli.store.outdir import check_output_file
    from torqueopt_cli.store.provenance import of_metadata
    from torqueopt_cli.store.readers import read_metadata
    from torqueopt_cli.sweep.store import check_by, read_sweep_summary, report_frame

    style, colours, labels = figure_settings(style, color, method_label)
    plot_format = _plot_format(plot)
    folder = results if results.is_dir() else results.parent
    avoid = {folder / f: "a file of the sweep's results" for f in SWEEP_FILES}
    for target in (csv, plot):
        if target is not None:
            check_output_file(target, avoid)
    summary = read_sweep_summary(results)
    keys = check_by(summary, [p.strip() for b in by or [] for p in b.split(",") if p.strip()])
    frame = report_frame(summary, keys)
    figure = None
    if plot is not None:  # drawn before anything is written: a bad --color writes nothing
        figure = _sweep_plot(results, summary, keys, plot_format, style, colours, labels)
    print_report(frame, keys)
    meta_path = (results if results.is_dir() else results.parent) / "metadata.json"
    meta = read_metadata(meta_path) if meta_path.is_file() else {}
    out.print(f"measured on {of_metadata(meta, summary).line()}", markup=False,
              highlight=False, soft_wrap=True)  # fmt: skip
    if csv is not None:
        atomic_write_text(csv, frame.to_csv(index=False, float_format="%.17g"))
    if figure is not None:
        atomic_write_bytes(plot, figure)  # type: ignore[arg-type]


#: The files of a sweep's results folder that its report must not overwrite.
SWEEP_FILES = ("summary.csv", "events.csv", "config.toml", "metadata.json")


def _plot_format(plot: Path | None) -> str | None:
    """The file type of ``--plot`` (None without it).

    Raises:
        ConfigError: A type matplotlib is not asked to write here.
    """
    if plot is None:
        return None
    kind = plot.suffix.lower().lstrip(".")
    if kind not in PLOT_FORMATS:
        kinds = ", ".join("." + f for f in PLOT_FORMATS)
        raise ConfigError(f"--plot: {plot}", f"unsupported file type '{plot.suffix}' (use {kinds})")
    return kind


def _sweep_plot(results: Path, summary, keys: list[str], kind: str | None, style: str,
                colours: dict[str, str], labels: dict[str, str]) -> bytes:  # fmt: skip
    """The sweep figure as bytes, in the configs' colours under the options' (`method_looks`)."""
    from torqueopt_cli.figures.scatter import figure_bytes
    from torqueopt_cli.figures.style import look as make_look
    from torqueopt_cli.report.method_looks import read_configured, with_defaults
    from torqueopt_cli.sweep.figure import sweep_figure

    methods = list(dict.fromkeys(summary["method"]))
    colours, labels = with_defaults(methods, read_configured([results]), colours, labels)
    look = make_look(methods, style, colours, labels)
    with look.style.context():
        fig = sweep_figure(summary, keys[0] if keys else None, look)
        return figure_bytes(fig, kind or "png", look.style.dpi)
