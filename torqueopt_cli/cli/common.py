"""The `torqueopt` command line: the Typer `app`, the helpers its commands share, and `run`."""

from __future__ import annotations

import errno
import functools
import io
import os
import re
import select
import signal
import sys
import textwrap
import time
import traceback
from pathlib import Path
from typing import Annotated

import typer
from rich import box
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from torqueopt_cli.cli.help import HelpCommand, HelpGroup
from torqueopt_cli.exceptions import ConfigError, TorqueoptError
from torqueopt_cli.report.reports import format_sig
from torqueopt_cli.runtime import interrupts

app = typer.Typer(
    cls=HelpGroup,
    add_completion=False,
    no_args_is_help=True,
    help="Benchmark joint-torque optimization methods for redundant manipulators.",
    pretty_exceptions_enable=False,
)


def _isatty(stream) -> bool:
    """Whether `stream` is a terminal (False for a closed one: ``sys.stdout`` is then None)."""
    try:
        return stream is not None and stream.isatty()
    except (AttributeError, OSError, ValueError):
        return False


class _Console(Console):
    """A rich console that leaves a closed pipe to `main` (rich's own exits 1)."""

    def on_broken_pipe(self) -> None:
        raise BrokenPipeError(errno.EPIPE, os.strerror(errno.EPIPE))


# Rich wraps at 80 columns when not on a terminal; logs and pipes get wide tables instead.
# Both consoles write to whatever sys.stdout / sys.stderr is when they print (None: nowhere).
_WIDTH = None if _isatty(sys.stdout) else 200
out = _Console(width=_WIDTH, soft_wrap=False)
err = _Console(stderr=True, width=None if _isatty(sys.stderr) else 200)
_state = {"debug": False}


def guarded(func):
    """Turn a `TorqueoptError` raised by a command into one line on stderr and exit 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except TorqueoptError as exc:
            signum = interrupts.received()
            if signum is not None:  # a consequence of the signal (a worker it ended, …)
                raise interrupts.Interrupted(signum) from None
            if _state["debug"]:
                traceback.print_exc()
            fail(str(exc))
        except BrokenPipeError:  # typer would exit 1 (before `main` could see why)
            if not _silence_closed_pipes():
                raise
            raise typer.Exit(EXIT_BROKEN_PIPE) from None

    return wrapper


def max_memory_option(what: str):
    """The ``--max-memory GB`` option (`runner.memory_limit`)."""
    return typer.Option(
        "--max-memory",
        min=1e-3,
        metavar="GB",
        help=f"Memory the records of {what} may take, in GB (default: half the RAM or of "
        "the cgroup limit); "
        "larger runs are refused before they start.",
    )


def fail(message: str, code: int = 2) -> None:
    """Print one line on stderr and exit."""
    err.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _print_version(value: bool) -> None:
    """``--version``: the installed distribution's version, then exit 0."""
    if value:
        out.print(f"torqueopt {package_version()}", markup=False, highlight=False)
        raise typer.Exit()


def package_version() -> str:
    """The version of the installed ``torqueopt`` distribution (importlib.metadata)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("torqueopt")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
    _version: Annotated[
        bool,
        typer.Option(
            "--version",
            help="Show the version and exit.",
            callback=_print_version,
            is_eager=True,
            expose_value=False,
        ),
    ] = False,
) -> None:
    _state["debug"] = debug


def progress_bar(quiet: bool) -> Progress:
    """The progress bar of long commands, on stderr, gone when done."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[last]}"),
        console=err,
        disable=quiet,
        transient=True,
    )


def print_summary(summary, console: Console = out) -> None:
    """The end-of-run tables, one per scenario: the `columns.RUN_TABLE` columns in their
    display units.

    Method names are never cut and numbers never wrap: headers wrap instead, the
    ``loop`` column (also in summary.csv) is left out when the table would not fit the
    console's width otherwise (``COLUMNS`` when set: a pipe or a log), then long method
    labels fold, then (below ~90 columns) the last metrics are left out, named in the
    caption.
    """
    from torqueopt_cli.store.columns import RUN_TABLE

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
    from torqueopt_cli.store.columns import RUN_TABLE, SUMMARY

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
        if status != "ok":
            status = (
                f"{status} @ {row['failure_time_s']:.3g}\u00a0s"  # the time and unit stay together
            )
        method = str(row["method"])
        if fold:
            method = "\n".join(fold_label(method, fold))
        first = [escape(method)]
        if loop:
            first.append(escape(str(row.get("loop", "") or "")))
        table.add_row(*first, escape(status), *numbers)
    return table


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
    from torqueopt_cli.cli.progress import RunProgress, end_report, shown
    from torqueopt_cli.core.config import load_config
    from torqueopt_cli.runner.plan import auto_jobs, check_plan_memory, make_plan, run_plan
    from torqueopt_cli.store.outdir import check_target
    from torqueopt_cli.store.timeseries import check_timeseries_format

    started = time.perf_counter()
    if timeseries_format is not None:
        check_timeseries_format(timeseries_format)
        if no_timeseries:
            raise ConfigError("--timeseries", "--no-timeseries writes no time series to give "
                              "a format; give one of the two")  # fmt: skip
    plans = [make_plan(load_config(c)) for c in configs]  # validate all before running any
    keep = False if no_timeseries else None
    fmt = timeseries_format
    workers = [jobs if jobs is not None else auto_jobs(p, keep, max_memory, fmt) for p in plans]
    for plan, n_jobs in zip(plans, workers, strict=True):  # before anything runs
        check_plan_memory(plan, n_jobs, keep, max_memory, fmt)
    targets = []
    for plan in plans:
        if out_dir is None:
            target = Path("results") / plan.loaded.name
        elif len(plans) == 1:
            target = out_dir
        else:
            target = out_dir / plan.loaded.name
        check_target(target, force)  # every target before anything runs
        targets.append(target)
    seen: dict[Path, str] = {}
    for plan, target in zip(plans, targets, strict=True):
        key = target.resolve()
        if key in seen:
            fail(f"{target}: {seen[key]} and {plan.loaded.where} would both write this results "
                 f"directory (both named '{plan.loaded.name}'); give them distinct names, or "
                 "run them one at a time")  # fmt: skip
        seen[key] = plan.loaded.where
    summaries = []
    for plan, target, n_jobs in zip(plans, targets, workers, strict=True):
        with RunProgress(err, plan, n_jobs, shown(err, quiet)) as progress:
            summary, _ = run_plan(
                plan,
                target,
                force=force,
                on_case=progress.on_case,
                timeseries=keep,
                jobs=n_jobs,
                max_memory=max_memory,
                timeseries_format=timeseries_format,
                on_step=progress.on_step,
            )
        summaries.append(summary)
        if not quiet:
            print_summary(summary)
            err.print(f"results written to {target}", markup=False, highlight=False)
    if not quiet:
        plots = keep is not False and any(
            sc.simulation.timeseries for p in plans for sc in p.loaded.scenarios
        )
        end_report(err, summaries, targets, started, plots)
    if strict and any(bool((s["status"] != "ok").any()) for s in summaries):
        raise typer.Exit(1)


@app.command(cls=HelpCommand)
@guarded
def validate(
    configs: Annotated[list[Path], typer.Argument(metavar="CONFIG", help="TOML config files.")],
    max_memory: Annotated[float | None, max_memory_option("one run")] = None,
) -> None:
    """Check CONFIG files without running them (a run too large for memory is an error)."""
    from torqueopt_cli.core.config import parse_config, read_toml
    from torqueopt_cli.runner.plan import check_memory, check_plan_memory, make_plan

    for c in configs:
        raw = read_toml(c)
        if "sweep" in raw:
            from torqueopt_cli.sweep.spec import plan_sweep

            sweep = plan_sweep(raw, str(c), Path(c))
            check_memory(sweep.case_bytes(False), str(c), 1, max_memory)
            out.print(
                f"{c}: ok (sweep: {sweep.grid_points} grid points, {len(sweep.cases)} cases "
                f"on {sweep.robot})",
                markup=False,
                highlight=False,
                soft_wrap=True,
            )
            continue
        plan = make_plan(parse_config(raw, str(c), Path(c)))
        check_plan_memory(plan, 1, None, max_memory)
        out.print(
            f"{c}: ok ({len(plan.loaded.scenarios)} scenarios × {len(plan.methods)} methods "
            f"= {len(plan.cases)} runs on {plan.robot.name})",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )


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
    import dataclasses
    import json
    import platform

    import pandas as pd

    from torqueopt_cli.core.config import load_config
    from torqueopt_cli.paper.reproduce import CONFIG_DIR
    from torqueopt_cli.runner.bench import PARTS, TABLE_COLUMNS, WARMUP_STEPS, bench_plan
    from torqueopt_cli.runner.plan import check_memory, make_plan, run_size
    from torqueopt_cli.store.atomic import atomic_write_text
    from torqueopt_cli.store.outdir import check_output_file
    from torqueopt_cli.store.provenance import current

    path = config or CONFIG_DIR / "line_limits.toml"
    # Before the benchmark runs (a bad path fails at once): never over the config being
    # timed, nor --json over --csv.
    avoid = {Path(path): "the config being benchmarked"}
    if csv is not None:
        check_output_file(csv, avoid)
        avoid[Path(csv)] = "the --csv file too (--csv and --json name the same file)"
    if json_out is not None:
        check_output_file(json_out, avoid)
    plan = make_plan(load_config(path))
    if smoke:
        steps = steps or 300
    sc = plan.loaded.scenarios[0]  # the task bench times, for at most `steps` steps
    timed = sc.steps if steps is None else min(sc.steps, steps)
    if timed <= WARMUP_STEPS:  # every step would be warm-up: a table of dashes
        field = "--steps" if steps is not None and steps < sc.steps else f"scenarios.{sc.name}"
        raise ConfigError(
            field,
            f"{timed} control steps leave none timed after the {WARMUP_STEPS}-step warm-up; "
            f"give more than {WARMUP_STEPS}",
        )
    profile = 40 * (timed + 1)  # its 5 int64 stamps per step
    sizes = [
        (
            f"scenarios.{sc.name} × {spec.label}",
            dataclasses.replace(run_size(plan, sc, spec), steps=timed).bytes() + profile,
        )
        for spec in plan.methods
    ]
    check_memory(sizes, plan.loaded.where, 1, max_memory)
    rows = bench_plan(plan, steps, repeat)
    table = Table(title=f"torqueopt bench: {plan.loaded.name} ({platform.machine()}, "
                  f"{os.cpu_count()} cores) — medians (p90) in µs")  # fmt: skip
    table.caption = (
        "solve time = assembly + solve (from the robot terms to θ̈, the span of the summary's "
        "solve-time columns, the same in every loop); path 'compiled': the Pinocchio pass from "
        "Python, then one kernel call (its parts stamped inside it); 'hybrid': compiled "
        "assembly and integration around the method's Python solve"
    )
    for col in TABLE_COLUMNS:
        table.add_column(col, justify="left" if col in ("method", "path") else "right")
    for r in rows:
        if "step_median_us" not in r:
            table.add_row(r["method"], r["path"], *["—"] * 7, r["status"])
            continue
        cells = [f"{r[f'{p}_median_us']:.1f} ({r[f'{p}_p90_us']:.1f})" for p in PARTS]
        table.add_row(
            r["method"], r["path"], *cells,
            f"{r['step_median_us']:.1f} ({r['step_p90_us']:.1f})",
            f"{r['floor_median_us']:.1f}", f"{r['step_over_floor']:.2f}",
            f"{r['real_time_factor']:.1f}",
        )  # fmt: skip
    out.print(table)
    out.print(f"measured on {current().line()}", markup=False, highlight=False, soft_wrap=True)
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
    if csv:
        atomic_write_text(csv, pd.DataFrame(rows).to_csv(index=False))
    if json_out:
        atomic_write_text(json_out, json.dumps(rows, indent=2) + "\n")


def _click_exceptions():
    """Click's exception classes as typer raises them.

    typer ≥ 0.26 vendors click as ``typer._click`` (a standalone ``click`` that
    another package installs is then a different class hierarchy).
    """
    try:
        from typer._click.exceptions import ClickException

        return ClickException, typer.Abort
    except ImportError:  # older typer: plain click
        from click.exceptions import Abort, ClickException

        return ClickException, Abort


def _run_app() -> int:
    """Run the app; print what went wrong in one line (unless a signal is the reason).

    Returns:
        The exit code: 0, 1 (--strict failures, or a bug), 2 (errors), 130 when
        typer saw a KeyboardInterrupt (it turns one into exit code 130; older
        versions raise Abort).
    """
    click_exception, abort = _click_exceptions()
    try:
        code = app(standalone_mode=False)
    except (KeyboardInterrupt, abort):
        return 130
    except SystemExit as exc:  # typer's or rich's exit 1 on EPIPE (the help into `head`)
        if not isinstance(exc.__context__, BrokenPipeError):
            raise
        _silence_closed_pipes()  # (rich's exit has already sent stdout to os.devnull)
        return EXIT_BROKEN_PIPE
    except typer.Exit as exc:
        return exc.exit_code
    except TorqueoptError as exc:
        if interrupts.received() is None:
            if _state["debug"]:
                traceback.print_exc()
            err.print(f"error: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 2
    except click_exception as exc:  # usage errors: bad option, missing argument
        message = exc.format_message()
        if message:  # empty when help was shown for a bare `torqueopt`
            err.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
        return exc.exit_code
    except Exception as exc:  # a bug: say so in one line; --debug shows where
        if isinstance(exc, BrokenPipeError) and _silence_closed_pipes():
            return EXIT_BROKEN_PIPE  # the reader of our output went away (`| head`): no bug
        if interrupts.received() is None:
            if _state["debug"]:
                traceback.print_exc()
            err.print(f"error: internal error: {type(exc).__name__}: {exc}", markup=False)
        return 1
    return code if isinstance(code, int) else 0


#: The exit code when the reader of stdout went away (``torqueopt list | head -1``): 128 +
#: SIGPIPE, what the shell reports for a program that SIGPIPE ended (cat, grep, …), so
#: ``set -o pipefail`` sees the output cut short. Python ignores SIGPIPE: its writes raise
#: BrokenPipeError instead, and the cleanups still run (a run's results are in place).
EXIT_BROKEN_PIPE = 128 + getattr(signal, "SIGPIPE", 13)  # 13 where there is none (Windows)


def _usable_streams() -> None:
    """Make stdout and stderr safe to write, whatever the process was started with.

    A closed stream (``>&-``, ``2>&-``: sys.stdout is then None) becomes os.devnull, on
    its file descriptor too, so that no file opened later takes fd 1 or 2 (worker
    processes inherit them; `methods.qp` dups fd 1). Characters the stream's encoding
    cannot represent (``PYTHONIOENCODING=ascii``, a latin-1 pipe) are written as
    backslash escapes instead of failing the command.
    """
    for fd, name in ((1, "stdout"), (2, "stderr")):
        stream = getattr(sys, name)
        if stream is None:
            try:
                os.fstat(fd)  # taken by a file Python opened at startup: leave it alone
                stream = open(os.devnull, "w")
            except OSError:
                null = os.open(os.devnull, os.O_WRONLY)
                if null != fd:
                    os.dup2(null, fd)
                    os.close(null)
                stream = open(fd, "w", closefd=False)
            setattr(sys, name, stream)
        if getattr(stream, "errors", None) == "strict" and hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")


def _pipe_closed(stream) -> bool:
    """Whether the reader of `stream` (a pipe or socket) went away."""
    try:
        poller = select.poll()
        poller.register(stream.fileno(), select.POLLOUT)  # POLLERR is always reported
        gone = select.POLLERR | select.POLLHUP
        return any(events & gone for _, events in poller.poll(0))
    except (AttributeError, OSError, ValueError):  # no fd (a test's StringIO), no poll
        return False


def _silence_closed_pipes() -> bool:
    """Send stdout and stderr to os.devnull where their reader went away.

    Without this, the interpreter's final flush of what is still buffered raises again
    (``Exception ignored … BrokenPipeError``). Returns whether either one was closed.
    """
    closed = False
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if not _pipe_closed(stream):
            continue
        closed = True
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, stream.fileno())  # the buffered rest goes there, not to an error
        os.close(null)
    return closed


def main() -> None:
    """Console entry point: one-line errors, exit code 2, no tracebacks.

    SIGINT and SIGTERM stop the command (its partial results removed, its worker
    processes ended: `interrupts`), print one line, ``interrupted`` or
    ``terminated``, and exit 130 or 143 (128 + the signal number), whatever the
    command was doing when the signal came. Output cut short by its reader
    (``| head``) exits `EXIT_BROKEN_PIPE` without a message.
    """
    _usable_streams()
    interrupts.install()
    try:
        code = _run_app()
        signum = interrupts.received()
        if signum is None and code == 130:  # a KeyboardInterrupt that no signal raised
            signum = signal.SIGINT
        if signum is not None:
            err.print(interrupts.message(signum), markup=False, highlight=False, soft_wrap=True)
            code = 128 + signum
        sys.stdout.flush()  # here, not in the interpreter's exit: a closed pipe is seen
    except BrokenPipeError:  # writing the last line or flushing: our own output's reader
        _silence_closed_pipes()
        code = EXIT_BROKEN_PIPE
    sys.exit(code)
