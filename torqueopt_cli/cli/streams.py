"""The streams of the `torqueopt` command line: the rich consoles `out` and `err`, made safe
to write whatever the process was started with (closed streams, narrow encodings), and
the handling of a reader that went away (``torqueopt list | head -1``)."""

from __future__ import annotations

import errno
import os
import select
import signal
import sys

from rich.console import Console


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


#: The exit code when the reader of stdout went away (``torqueopt list | head -1``): 128 +
#: SIGPIPE, what the shell reports for a program that SIGPIPE ended (cat, grep, …), so
#: ``set -o pipefail`` sees the output cut short. Python ignores SIGPIPE: its writes raise
#: BrokenPipeError instead, and the cleanups still run (a run's results are in place).
EXIT_BROKEN_PIPE = 128 + getattr(signal, "SIGPIPE", 13)  # 13 where there is none (Windows)


def _usable_streams() -> None:
    """Make stdout and stderr safe to write, whatever the process was started with.

    A closed stream (``>&-``, ``2>&-``: sys.stdout is then None) becomes os.devnull, on
    its file descriptor too, so that no file opened later takes fd 1 or 2 (worker
    processes inherit them; `methods.qp.highs_` dups fd 1). Characters the stream's encoding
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
