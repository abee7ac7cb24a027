"""The `torqueopt` command line's Typer `app` and the helpers its commands share: errors as
one line (`guarded`, `fail`), ``--version`` and ``--debug``, the ``--max-memory`` option,
the progress bar."""

from __future__ import annotations

import functools
import traceback
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from torqueopt_cli.cli.help import HelpGroup
from torqueopt_cli.cli.streams import EXIT_BROKEN_PIPE, _silence_closed_pipes, err, out
from torqueopt_cli.exceptions import TorqueoptError
from torqueopt_cli.runtime import interrupts

app = typer.Typer(
    cls=HelpGroup,
    add_completion=False,
    no_args_is_help=True,
    help="Benchmark joint-torque optimization methods for redundant manipulators.",
    pretty_exceptions_enable=False,
)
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
    """The ``--max-memory GB`` option (`runner.memory.memory_limit`)."""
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
