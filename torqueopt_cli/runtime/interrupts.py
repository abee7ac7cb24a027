"""SIGINT and SIGTERM: partial results removed, workers stopped, one line, exit 130 or 143.

`install` (called by the console entry point, `cli.main`) makes both signals
raise `Interrupted`, a `KeyboardInterrupt` subclass, in the main thread. What is
running unwinds through its cleanup: `outdir.staging_dir` removes its hidden
stage, the worker pools of ``run -j N``, ``reproduce`` and ``sweep`` are stopped
by `stop_pool`, a sweep keeps its finished cases for ``--resume``. `cli.main`
then prints one line (``interrupted`` for SIGINT, ``terminated`` for SIGTERM,
with a `note` when a command left one) and exits 128 + the signal number.

A second signal while that cleanup runs is ignored, so the cleanup completes
(SIGKILL still ends the process). `deferred` holds a signal back until a short
critical section (the renames that put a results directory in place) is over.
Worker processes leave both signals to the parent (`worker_init`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor

#: The signals handled, and the word printed for each.
SIGNALS: dict[int, str] = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}
#: Seconds to wait for a terminated worker process to end, in [s].
WORKER_JOIN_TIMEOUT_S = 10.0

_state: dict = {"signum": None, "deferring": 0, "note": ""}


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM was received.

    Attributes:
        signum: The signal number.
    """

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


def _handle(signum: int, _frame) -> None:
    if _state["signum"] is not None:
        return  # already stopping: let the cleanup of the first signal finish
    _state["signum"] = signum
    if not _state["deferring"]:
        raise Interrupted(signum)


def install() -> None:
    """Make SIGINT and SIGTERM raise `Interrupted` in the main thread (forgetting any earlier)."""
    _state.update(signum=None, deferring=0, note="")
    for signum in SIGNALS:
        signal.signal(signum, _handle)


def received() -> int | None:
    """The signal received since `install`, or None."""
    return _state["signum"]


def note(text: str) -> None:
    """What the interruption line should add (e.g. what was kept); the last note wins."""
    _state["note"] = text


def message(signum: int) -> str:
    """The one line printed for `signum` (``interrupted`` or ``terminated``, and the note)."""
    word = SIGNALS.get(signum, signal.Signals(signum).name)
    return f"{word}: {_state['note']}" if _state["note"] else word


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM back inside the block; `Interrupted` is raised when it ends.

    For short sections that must not stop half-way (renaming results into place).
    """
    _state["deferring"] += 1
    try:
        yield
    finally:
        _state["deferring"] -= 1
    if not _state["deferring"] and _state["signum"] is not None:
        raise Interrupted(_state["signum"])


@contextlib.contextmanager
def workers_starting() -> Iterator[None]:
    """Start worker processes inside this block, so that neither signal reaches them first.

    Ctrl-C goes to the whole process group, and a worker that has not yet run
    `worker_init` would print a traceback. Inside the block SIGINT is ignored
    (a spawned worker starts with it ignored) and both signals are held back
    (a forked worker starts with them held until `worker_init`); a signal that
    arrives meanwhile is handled when the block ends.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # held, so not discarded meanwhile
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def worker_init(main_pid: int | None = None) -> None:
    """Pool initializer: SIGINT ignored (Ctrl-C reaches the whole process group; the
    parent stops the workers), SIGTERM back to its default (a forked worker inherits
    the parent's handler), so that `stop_pool` ends a worker at once; then both
    signals are let through (`workers_starting` held them). With `main_pid` (the
    process that made the pool, ``initargs=(os.getpid(),)``) the worker ends once that
    process is gone (`_watch_parent`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)
    if main_pid is not None:
        _watch_parent(main_pid)


#: How often a worker checks that the process that started it is alive [s].
PARENT_POLL_S = 1.0


def _watch_parent(main_pid: int) -> None:
    """End this worker once the main process is gone (a SIGKILLed main process cannot
    stop its pool: its workers ran on for minutes, computing results nobody reads). The
    main process, not the parent: a forkserver's workers are its children."""

    child = os.getppid() == main_pid  # spawned by it (a forkserver's are not)
    started = _start_time(main_pid)

    def gone() -> bool:
        if child and os.getppid() != main_pid:  # re-parented: dead, even if not yet reaped
            return True
        if started is not None:  # Linux: a zombie, or its pid reused, is gone too
            now = _start_time(main_pid)
            return now is None or now != started or _process_state(main_pid) == "Z"
        try:
            os.kill(main_pid, 0)
        except ProcessLookupError:
            return True
        except OSError:  # alive (another user's pid would be EPERM: not ours to judge)
            return False
        return False

    def watch() -> None:
        while not gone():
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="torqueopt-parent-watch", daemon=True).start()


def _stat_fields(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command name, or None (no such
    process, or no /proc)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            text = f.read().decode(errors="replace")
    except OSError:
        return None
    return text[text.rfind(")") + 2 :].split()  # the name may hold spaces and ')'


def _process_state(pid: int) -> str | None:
    """The process state letter (``Z``: a zombie), or None."""
    fields = _stat_fields(pid)
    return fields[0] if fields else None


def _start_time(pid: int) -> str | None:
    """When the process started (clock ticks since boot; with the pid, its identity)."""
    fields = _stat_fields(pid)
    return fields[19] if fields and len(fields) > 19 else None


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel the queued work and end the worker processes now (in-flight work is lost).

    Waits for the workers to end, so that none writes into a folder the caller removes.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())  # shutdown() drops it
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(OSError, ValueError):
            proc.terminate()
    for proc in procs:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            proc.join(WORKER_JOIN_TIMEOUT_S)
            if proc.is_alive():
                proc.kill()
                proc.join(WORKER_JOIN_TIMEOUT_S)
