"""The `torqueopt` command line: `app` with every command registered, and `main`, the
console script's entry point (exit codes, one-line errors, signals, closed pipes)."""

import signal
import sys
import traceback

import typer

# Each command module registers its commands on `app` when it is imported, in this order:
# the order of `torqueopt --help`.
# isort: off
from torqueopt_cli.cli import run, bench  # noqa: F401
from torqueopt_cli.cli import accuracy, compare, export, listing, paper, sweep  # noqa: F401

# isort: on
from torqueopt_cli.cli.common import _state, app
from torqueopt_cli.cli.streams import (
    EXIT_BROKEN_PIPE,
    _silence_closed_pipes,
    _usable_streams,
    err,
)
from torqueopt_cli.exceptions import TorqueoptError
from torqueopt_cli.runtime import interrupts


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


__all__ = ["app", "main"]
