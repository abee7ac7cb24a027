"""Sweeps run and reported as ``torqueopt sweep`` and ``torqueopt sweep-report`` do them.

`plan_sweep_run` expands a sweep config, chooses its workers and checks its memory and
flags before anything is written; its `PlannedSweep` opens the results folder under the
writer lock (`PlannedSweep.opened`), and the `OpenSweep` runs the pending cases (each
saved as it ends, a callback per case for the command's progress bar) and gathers the
summary. `sweep_report` reads a sweep's summary into its per-method table, with the CSV
and the figure it writes. Errors name the command's options.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from torqueopt_cli.exceptions import ConfigError, ResultsError, SweepError, failed_count
from torqueopt_cli.figures.options import PLOT_FORMATS
from torqueopt_cli.figures.scatter import figure_bytes
from torqueopt_cli.figures.style import look as make_look
from torqueopt_cli.report.method_looks import read_configured, with_defaults
from torqueopt_cli.runner.memory import check_memory, memory_limit
from torqueopt_cli.store.atomic import atomic_write_bytes, atomic_write_text
from torqueopt_cli.store.outdir import check_output_file, writer_lock
from torqueopt_cli.store.provenance import of_metadata
from torqueopt_cli.store.readers import read_metadata
from torqueopt_cli.sweep.execute import execute, payload
from torqueopt_cli.sweep.figure import sweep_figure
from torqueopt_cli.sweep.plan import SweepPlan, load_sweep
from torqueopt_cli.sweep.store import (
    SWEEP_FILES,
    SweepStore,
    check_by,
    read_sweep_summary,
    report_frame,
)


class OpenSweep:
    """A sweep's results folder, prepared under its writer lock (`PlannedSweep.opened`).

    Attributes:
        sweep: The sweep.
        store: Its results folder (`sweep.store.SweepStore`).
        pending: The cases without a file yet, in the plan's order.
        reused: Number of the plan's cases already done (``--resume``).
    """

    def __init__(self, sweep: PlannedSweep, store: SweepStore):
        self.sweep = sweep
        self.store = store
        done = store.done()
        self.pending = [c for c in sweep.plan.cases if c.case_id not in done]
        self.reused = len(sweep.plan.cases) - len(self.pending)
        self._start = 0.0
        self.summary: pd.DataFrame | None = None

    def stale(self) -> int:
        """Number of case files in the folder that belong to no case of the sweep."""
        return self.store.stale(self.sweep.plan)

    def execute(
        self,
        on_case: Callable[[int, int], None] | None = None,
        on_start: Callable[[], None] | None = None,
    ) -> None:
        """Run the pending cases, each saved in ``cases/`` as soon as it ends.

        Args:
            on_case: Called after each case is saved, with the cases done and the cases
                failed so far (this run's).
            on_start: Called once the workers are started (`sweep.execute.execute`).

        Raises:
            SweepError: A worker died or the cluster failed (finished cases are saved).
        """
        sweep, store = self.sweep, self.store
        by_id = {c.case_id: c for c in self.pending}
        counts = {"done": 0, "failed": 0}

        def on_result(result: dict) -> None:
            store.write_case(by_id[result["case_id"]], result)
            counts["done"] += 1
            counts["failed"] += failed_count([result["row"]["status"]])
            if on_case is not None:
                on_case(counts["done"], counts["failed"])

        self._start = time.perf_counter()
        execute(
            [payload(c, sweep.timeseries) for c in self.pending],
            on_result,
            executor=sweep.executor,
            workers=sweep.workers,
            scheduler=sweep.scheduler,
            on_start=on_start,  # its refresh thread only once the workers exist
        )

    def saved(self) -> int:
        """Number of the sweep's cases with a file (what ``--resume`` will find)."""
        on_disk = self.store.done()  # a case may stop mid-count
        return sum(c.case_id in on_disk for c in self.sweep.plan.cases)

    def finish(self) -> pd.DataFrame:
        """Gather the case files into summary.csv, events.csv and metadata.json (the wall
        time counted from the start of `execute`); the summary (kept as `summary`)."""
        sweep, store = self.sweep, self.store
        wall = time.perf_counter() - self._start
        summary, events = store.gather(sweep.plan)
        store.finish(
            sweep.plan,
            summary,
            events,
            {
                "executor": sweep.executor,
                "jobs": None if sweep.scheduler else sweep.workers,
                "scheduler": sweep.scheduler,
                "cases_run": len(self.pending),
                "cases_reused": self.reused,
                "wall_time_s": wall,
            },
        )
        self.summary = summary
        return summary

    def report(self) -> pd.DataFrame:
        """The per-method table of the summary `finish` gathered (`report_frame`)."""
        return report_frame(self.summary)


@dataclass(frozen=True)
class PlannedSweep:
    """A sweep checked before anything is written (`plan_sweep_run`).

    Attributes:
        plan: The expanded sweep (`sweep.plan.SweepPlan`).
        target: Its results folder.
        workers: Worker processes (with a scheduler: the cluster's, not counted here).
        executor: ``local`` or ``dask``.
        scheduler: dask: the address of a running scheduler, or None.
        timeseries: Keep each case's time series.
        resume: Complete an interrupted sweep in `target`.
        force: Delete `target` first if it is a torqueopt results folder.
    """

    plan: SweepPlan
    target: Path
    workers: int
    executor: str
    scheduler: str | None
    timeseries: bool
    resume: bool
    force: bool

    @contextmanager
    def opened(self) -> Iterator[OpenSweep]:
        """Hold the results folder's writer lock, from its check to its summary; the folder
        is checked against the flags, created and given the sweep's config.toml.

        Raises:
            ResultsError: Another process writes the folder, or it may not be written.
        """
        with writer_lock(self.target):  # from the check of OUT to its summary: one writer
            store = SweepStore.prepare(
                self.target, resume=self.resume, force=self.force, name=self.plan.name
            )
            store.write_description(self.plan)
            yield OpenSweep(self, store)


def plan_sweep_run(
    config: Path,
    out_dir: Path | None,
    *,
    jobs: int | None,
    executor: str,
    scheduler: str | None,
    resume: bool,
    force: bool,
    timeseries: bool,
    max_memory: float | None,
    on_planning: Callable[[int, int], None] | None = None,
) -> PlannedSweep:
    """A sweep config expanded, its workers chosen and its memory and flags checked
    (``torqueopt sweep``).

    Args:
        config: A TOML config with a ``[sweep]`` table.
        out_dir: The results folder; None: ``results/<name>-sweep``.
        jobs: Worker processes (``-j``); None: the CPU count, fewer if that many cases at
            once would not fit in memory.
        executor: ``local`` (process pool) or ``dask`` (``--executor``).
        scheduler: dask: a running scheduler's address (``--scheduler``), or None.
        resume: Complete an interrupted sweep (``--resume``).
        force: Delete the folder first if torqueopt wrote it (``--force``).
        timeseries: Keep each case's time series (``--timeseries``).
        max_memory: Memory limit in [GB] (``--max-memory``), or None.
        on_planning: Called with (grid points planned, grid points) while planning.

    Raises:
        SweepError: ``--scheduler`` without dask, or with ``--jobs``.
        ConfigError: An invalid config, cases that would not fit in memory.
        ResultsError: ``--resume`` with ``--force``.
    """
    if scheduler and executor != "dask":
        raise SweepError("", "--scheduler needs --executor dask")
    if scheduler and jobs is not None:
        raise SweepError(
            "", "--jobs has no effect with --scheduler (the cluster's workers run cases)"
        )
    plan = load_sweep(config, on_planning)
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
    return PlannedSweep(plan, target, workers, executor, scheduler, timeseries, resume, force)


@dataclass(frozen=True)
class SweepReport:
    """A sweep's per-method table (`sweep_report`), with what it writes.

    Attributes:
        frame: One row per method (and `keys` value): `sweep.store.report_frame`.
        keys: The columns it is split by (``--by``).
        summary: The sweep's summary.
        folder: The sweep's results folder.
        csv: Where `write` writes the table as CSV, or None.
        plot: Where `write` writes the figure, or None.
        figure: The figure's bytes (drawn before anything is written), or None.
    """

    frame: pd.DataFrame
    keys: list[str]
    summary: pd.DataFrame
    folder: Path
    csv: Path | None
    plot: Path | None
    figure: bytes | None

    def measured_on(self) -> str:
        """The machine the sweep ran on, in one line (its metadata.json, if any).

        Raises:
            ResultsError: A malformed metadata.json.
        """
        meta_path = self.folder / "metadata.json"
        meta = read_metadata(meta_path) if meta_path.is_file() else {}
        return of_metadata(meta, self.summary).line()

    def write(self) -> None:
        """Write the CSV (SI units, full precision) and the figure, each atomically."""
        if self.csv is not None:
            atomic_write_text(self.csv, self.frame.to_csv(index=False, float_format="%.17g"))
        if self.figure is not None:
            atomic_write_bytes(self.plot, self.figure)  # type: ignore[arg-type]


def sweep_report(
    results: Path,
    by: list[str] | None,
    csv: Path | None,
    plot: Path | None,
    style: str,
    colours: dict[str, str],
    labels: dict[str, str],
) -> SweepReport:
    """A sweep's per-method table and figure, checked before anything is written
    (``torqueopt sweep-report``).

    Args:
        results: A sweep's results folder, or its summary.csv.
        by: ``--by`` values (repeated and/or comma-separated columns), or None.
        csv: The table's CSV file (``--csv``), or None.
        plot: The figure's file (``--plot``: ``.png``, ``.pdf``, ``.svg``), or None.
        style: The figure style (checked: `options.figure_settings`).
        colours: ``--color`` values, over the configs' ``color``.
        labels: ``--method-label`` values, over the configs' ``display_label``.

    Raises:
        ConfigError: An unsupported ``--plot`` type, an unknown ``--by`` column.
        ResultsError: Not a sweep's results, an output over one of its files.
    """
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
    return SweepReport(frame, keys, summary, folder, csv, plot, figure)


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
    methods = list(dict.fromkeys(summary["method"]))
    colours, labels = with_defaults(methods, read_configured([results]), colours, labels)
    look = make_look(methods, style, colours, labels)
    with look.style.context():
        fig = sweep_figure(summary, keys[0] if keys else None, look)
        return figure_bytes(fig, kind or "png", look.style.dpi)


__all__ = ["OpenSweep", "PlannedSweep", "SweepReport", "plan_sweep_run", "sweep_report"]
