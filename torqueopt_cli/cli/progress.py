"""What `torqueopt run` shows while it runs and when it is done (stderr only).

While running: a bar of the config's runs counted in control steps, so its ETA weighs a
long run as long, and, with one job, a bar of the current run's steps. Both are drawn only
on a terminal and without ``-q``, and vanish when done. At the end: the wall time, the
failed runs, and the commands that come next with the real results paths.
"""

from __future__ import annotations

import shlex
import time
from pathlib import Path

import pandas as pd
from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from torqueopt_cli.exceptions import COMPLETED, Status

#: A run of at least this many control steps gets its own bar (with one job).
LONG_RUN_STEPS = 10_000
#: Failed runs named one by one at the end (the rest counted).
SHOWN_FAILURES = 5


def shown(console: Console, quiet: bool) -> bool:
    """Whether progress is drawn: on a terminal, without ``-q``."""
    return not quiet and console.is_terminal


class RunProgress:
    """The progress bars of one config's runs (`Plan`), fed by `execute_plan`'s callbacks.

    Args:
        console: Where to draw (stderr).
        plan: The plan being run.
        jobs: Worker processes (above 1, whole runs only are reported).
        enabled: Draw at all (`shown`).
    """

    def __init__(self, console: Console, plan, jobs: int, enabled: bool):
        self.steps = {
            (sc.name, spec.label): sc.steps + 1
            for sc in plan.loaded.scenarios
            for spec in plan.methods
        }
        self.count = len(plan.cases)
        self.done_runs, self.done_steps = 0, 0
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.fields[runs]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[last]}", markup=False),
            console=console,
            disable=not enabled,
            transient=True,
        )
        total = sum(self.steps.values())
        self.task: TaskID = self.progress.add_task(
            plan.loaded.name, total=total, runs=self._runs(), last=""
        )
        long = max(self.steps.values(), default=0) >= LONG_RUN_STEPS
        self.step_task: TaskID | None = None
        if long and jobs <= 1:
            self.step_task = self.progress.add_task("steps", total=1, runs="", last="")

    def _runs(self) -> str:
        return f"{self.done_runs}/{self.count} runs"

    def __enter__(self) -> RunProgress:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.progress.__exit__(*exc)

    def on_step(self, scenario: str, method: str, k: int, n: int) -> None:
        """Within a run (one job): its steps, and the config's bar moved along."""
        self.progress.update(self.task, completed=self.done_steps + k)
        if self.step_task is not None:
            where = f"{scenario} / {method}"
            self.progress.update(self.step_task, completed=k, total=n, last=where)

    def on_case(self, res) -> None:
        """A run finished."""
        self.done_runs += 1
        self.done_steps += self.steps.get((res.scenario, res.method), 0)
        self.progress.update(self.task, completed=self.done_steps, runs=self._runs(),
                             last=f"{res.scenario} / {res.method}")  # fmt: skip


def end_report(
    console: Console, summaries: list[pd.DataFrame], targets: list[Path], started: float,
    plots: bool,
) -> None:  # fmt: skip
    """The lines after the runs: wall time, the count of each verdict (ok: the successes;
    violated, inaccurate: ran through, not successes; failed), the failed, violated and
    inaccurate runs by name, and the next commands.

    Args:
        console: Where to write (stderr).
        summaries: The summary of each config run.
        targets: Their results directories.
        started: `time.perf_counter` when the command started.
        plots: Time series were written (else ``torqueopt plot`` has nothing to draw).
    """
    wall = time.perf_counter() - started
    rows = pd.concat(summaries, ignore_index=True) if summaries else pd.DataFrame()
    status = rows["status"] if len(rows) else pd.Series([], dtype=str)
    # Violated and inaccurate runs ran the whole task (no failure time): counted apart.
    violated = rows[status == Status.VIOLATED] if len(rows) else rows
    inaccurate = rows[status == Status.INACCURATE] if len(rows) else rows
    failed = rows[~status.isin(COMPLETED)] if len(rows) else rows
    ok = int((status == Status.OK).sum())
    say = lambda text: console.print(text, markup=False, highlight=False, soft_wrap=True)  # noqa: E731
    apart = ((violated, "violated"), (inaccurate, "inaccurate"))
    extra = "".join(f", {len(f)} {w}" for f, w in apart if len(f))
    say(f"done in {wall:.1f} s: {len(rows)} runs, {ok} ok, {len(failed)} failed{extra}")
    for row in failed.head(SHOWN_FAILURES).to_dict("records"):
        say(f"  failed: {row['scenario']} / {row['method']}: {row['status']} "
            f"at t = {row['failure_time_s']:.3g} s")  # fmt: skip
    if len(failed) > SHOWN_FAILURES:
        say(f"  … and {len(failed) - SHOWN_FAILURES} more (see summary.csv)")
    for kind, frame in (("violated", violated), ("inaccurate", inaccurate)):
        for row in frame.head(SHOWN_FAILURES).to_dict("records"):
            say(f"  {kind}: {row['scenario']} / {row['method']}: {row['message']}")
        if len(frame) > SHOWN_FAILURES:
            say(f"  … and {len(frame) - SHOWN_FAILURES} more {kind} (see summary.csv)")
    paths = " ".join(shlex.quote(str(t)) for t in targets)
    say(f"next: torqueopt compare {paths}")
    if plots:
        for target in targets:
            say(f"      torqueopt plot {shlex.quote(str(target))}")
