"""`torqueopt run` and `torqueopt validate`: config files run into results folders, or
checked without running (the work is `api.batch`'s)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from torqueopt_cli.cli.common import app, guarded, max_memory_option
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import err, out
from torqueopt_cli.cli.summary import print_summary


@app.command(cls=HelpCommand)
@guarded
def run(
    configs: Annotated[list[Path], typer.Argument(metavar="CONFIG", help="TOML config files.")],
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", metavar="DIR", help="Results directory (default results/<config name>)."
        ),
    ] = None,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace OUT if it is a torqueopt results directory."),
    ] = False,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 1 if any run failed.")] = False,
    no_timeseries: Annotated[
        bool, typer.Option("--no-timeseries", help="Do not write per-run time series.")
    ] = False,
    timeseries_format: Annotated[
        str | None,
        typer.Option(
            "--timeseries",
            metavar="parquet|csv",
            help="Format of the time series (default: the config's "
            "simulation.timeseries_format, else parquet).",
        ),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress, no table.")] = False,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs",
            "-j",
            min=1,
            metavar="N",
            help="Worker processes for the cases, same results (default: the CPU count when "
            "the config has 50 000 steps or more in all, else 1; fewer if memory is short).",
        ),
    ] = None,
    max_memory: Annotated[float | None, max_memory_option("the runs in flight")] = None,
) -> None:
    """Run every scenario × method of each CONFIG and write the results."""
    from torqueopt_cli.api import batch  # here, not at the top: CLI start-up time
    from torqueopt_cli.cli.progress import RunProgress, end_report, shown  # start-up too

    started = time.perf_counter()
    planned = batch.plan_runs(
        configs,
        out_dir,
        force=force,
        timeseries=False if no_timeseries else None,
        timeseries_format=timeseries_format,
        jobs=jobs,
        max_memory=max_memory,
    )
    summaries = []
    for item in planned.runs:
        with RunProgress(err, item.plan, item.jobs, shown(err, quiet)) as progress:
            summary = planned.run(item, on_case=progress.on_case, on_step=progress.on_step)
        summaries.append(summary)
        if not quiet:
            print_summary(summary)
            err.print(f"results written to {item.target}", markup=False, highlight=False)
    if not quiet:
        end_report(err, summaries, planned.targets, started, planned.plots)
    if strict and any(bool((s["status"] != "ok").any()) for s in summaries):
        raise typer.Exit(1)


@app.command(cls=HelpCommand)
@guarded
def validate(
    configs: Annotated[list[Path], typer.Argument(metavar="CONFIG", help="TOML config files.")],
    max_memory: Annotated[float | None, max_memory_option("one run")] = None,
) -> None:
    """Check CONFIG files without running them (a run too large for memory is an error)."""
    from torqueopt_cli.api import batch  # here, not at the top: CLI start-up time

    for line in batch.validated(configs, max_memory):
        out.print(line, markup=False, highlight=False, soft_wrap=True)
