"""Signals and workers (`runtime/interrupts.py`): a run or a sweep stopped part-way."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
from pathlib import Path

import pytest
from conftest import LONG, _tree, _write_args, runner

from torqueopt_cli.cli import app
from torqueopt_cli.runtime import interrupts
from torqueopt_cli.store.outdir import lock_path

# A process that makes a pool the way torqueopt does (spawned workers, `worker_init` told
# the main pid), gives a worker a 10-minute task, prints the worker's pid and waits.
_POOL_OWNER = """
import multiprocessing, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from torqueopt_cli.runtime.interrupts import worker_init

if __name__ == "__main__":
    main_pid = int(sys.argv[1]) if sys.argv[1] != "self" else os.getpid()
    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=worker_init, initargs=(main_pid,))
    pool.submit(time.sleep, 600)
    while not pool._processes:
        time.sleep(0.01)
    time.sleep(0.5)  # the initializer has run (a spawned worker imports first)
    print(*pool._processes, flush=True)
    time.sleep(600)
"""


def _gone(pid: int, within: float) -> bool:
    import time

    import psutil

    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("main", ["parent", "other", "zombie"])
def test_workers_end_when_the_main_process_is_killed(tmp_path, main):
    # A SIGKILLed run cannot stop its pool: its workers computed on for minutes, unread.
    # 'parent': the pool's maker is killed (its workers are re-parented); 'other': the main
    # process is not the pool's parent (a forkserver's workers); 'zombie': that process is
    # killed and not yet reaped (its pid still answers a signal).
    import subprocess
    import sys

    script = tmp_path / "owner.py"
    script.write_text(_POOL_OWNER)
    other = subprocess.Popen(["sleep", "600"]) if main != "parent" else None
    owner = subprocess.Popen(
        [sys.executable, str(script), str(other.pid) if other else "self"],
        stdout=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    worker = None
    try:
        worker = int(owner.stdout.readline().split()[0])
        assert not _gone(worker, within=1.5)  # alive while its main process is
        victim = other or owner
        victim.kill()
        if main != "zombie":
            victim.wait()
        assert _gone(worker, within=30.0)
    finally:
        for proc in (owner, other):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        if worker is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker, signal.SIGKILL)


SIGNALS = {"SIGINT": (signal.SIGINT, 130, "interrupted"),
           "SIGTERM": (signal.SIGTERM, 143, "terminated")}  # fmt: skip


#: Ctrl-C reaches the whole process group (workers included), `kill` the parent only.
SENT = {"SIGINT-to-group": ("SIGINT", True), "SIGTERM-to-parent": ("SIGTERM", False)}


def _alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie does not)."""
    try:
        stat_line = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat_line.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _workers(pid: int) -> list[int]:
    """The pool worker processes among `pid`'s children (Linux /proc)."""
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    out = []
    for child in map(int, children):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except FileNotFoundError:
            continue
        if b"resource_tracker" not in cmdline:  # the tracker ends by itself after the parent
            out.append(child)
    return out


def _stop(proc, signum: int, group: bool = False) -> str:
    """Send `signum` to the paused process (or its process group, as Ctrl-C does); its
    stderr once it has ended."""
    (os.killpg if group else os.kill)(proc.pid, signum)
    _, stderr = proc.communicate(timeout=120)  # a hang guard, not a timing assertion
    return stderr.decode()


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith(".paused-"))


# Paused before the first case (stage and marker written), and after the first time series.
RUN_PAUSES = {
    "simulating": ("torqueopt_cli.runner.case:simulate_scenario", "before", ""),
    "timeseries": ("torqueopt_cli.runner.execute:write_timeseries", "after", "timeseries"),
}


PARALLEL = {  # (command, where the parent pauses once its workers are started)
    "run": "torqueopt_cli.runner.execute:as_completed",
    "reproduce": "torqueopt_cli.paper.reproduce:as_completed",
}


@pytest.fixture
def handlers():
    """`interrupts.install` in this process, the previous handlers restored afterwards."""
    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    interrupts.install()
    yield
    for s, handler in previous.items():
        signal.signal(s, handler)
    interrupts._state.update(signum=None, deferring=0, note="")


@pytest.mark.parametrize("pause", list(RUN_PAUSES))
@pytest.mark.parametrize("name", list(SIGNALS))
def test_signal_removes_the_partial_run(tmp_path, start_paused, name, pause):
    # SIGTERM left .res.partial-* behind; SIGINT exited 130 without a word.
    signum, code, word = SIGNALS[name]
    config = tmp_path / "long.toml"
    config.write_text(LONG)
    out = tmp_path / "res"
    target, when, match = RUN_PAUSES[pause]
    args = ["run", config, "--out", out, "-q", "-j", "1"]
    proc = start_paused(args, target, when, match=match, stderr=subprocess.PIPE)
    assert any(p.name.startswith(".res.partial-") for p in tmp_path.iterdir())
    stderr = _stop(proc, signum)
    assert proc.returncode == code
    assert stderr.splitlines() == [f"{word}: {out} not written"]
    assert _leftovers(tmp_path) == ["long.toml"]  # no results, no stage, no lock file


@pytest.mark.parametrize("name", list(SIGNALS))
def test_signal_keeps_the_results_it_would_replace(tmp_path, start_paused, name):
    signum, code, word = SIGNALS[name]
    config = tmp_path / "long.toml"
    config.write_text(LONG)
    out = tmp_path / "res"
    args = ["run", config, "--out", out, "-q", "-j", "1"]
    assert runner.invoke(app, list(map(str, args))).exit_code == 0
    before = _tree(out)
    proc = start_paused([*args, "--force"], "torqueopt_cli.runner.case:simulate_scenario", "before",
                        stderr=subprocess.PIPE)  # fmt: skip
    assert _stop(proc, signum).splitlines() == [f"{word}: {out} not replaced"]
    assert proc.returncode == code
    assert _tree(out) == before and _leftovers(tmp_path) == ["long.toml", "res"]


@pytest.mark.parametrize("sent", list(SENT))
@pytest.mark.parametrize("command", list(PARALLEL))
def test_signal_stops_the_workers(tmp_path, configs, start_paused, command, sent):
    # The workers may still be starting: one that saw Ctrl-C first would print a traceback.
    name, group = SENT[sent]
    signum, code, word = SIGNALS[name]
    config = tmp_path / "long.toml"
    config.write_text(LONG)
    out = tmp_path / "res"
    if command == "run":
        args = ["run", config, "--out", out, "-q", "-j", "2"]
    else:
        args = _write_args("reproduce", configs, out)
        args[args.index("--jobs") + 1] = "2"
    proc = start_paused(args, PARALLEL[command], "after", stderr=subprocess.PIPE,
                        start_new_session=True)  # fmt: skip
    workers = _workers(proc.pid)
    assert len(workers) == 2 and all(map(_alive, workers))
    assert _stop(proc, signum, group).splitlines() == [f"{word}: {out} not written"]
    assert proc.returncode == code
    assert not any(map(_alive, workers))
    assert not any(p.name.startswith(".res") for p in tmp_path.iterdir()) and not out.exists()


@pytest.mark.parametrize("sent", list(SENT))
def test_signal_stops_a_sweep_and_keeps_its_cases(tmp_path, configs, start_paused, sent):
    name, group = SENT[sent]
    signum, code, word = SIGNALS[name]
    out = tmp_path / "sw"
    args = _write_args("sweep", configs, out)
    args[args.index("-j") + 1] = "2"
    proc = start_paused(args, "torqueopt_cli.sweep.store:SweepStore.write_case", "after",
                        stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
    workers = _workers(proc.pid)
    assert workers and all(map(_alive, workers))
    assert _stop(proc, signum, group).splitlines() == [
        f"{word}: 1 of 2 cases saved in {out}; run the same command with --resume to finish"
    ]
    assert proc.returncode == code
    assert not any(map(_alive, workers))
    assert len(list((out / "cases").glob("*.json"))) == 1 and not (out / "summary.csv").exists()
    assert not lock_path(out).exists()
    result = runner.invoke(app, _write_args("sweep", configs, out, "--resume"))
    assert result.exit_code == 0, result.output


def test_signal_during_the_final_renames_waits_for_them(handlers):
    with pytest.raises(interrupts.Interrupted) as info:
        with interrupts.deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            done = True  # reached: the handler held the signal back
    assert done and info.value.signum == signal.SIGTERM
    os.kill(os.getpid(), signal.SIGINT)  # a second signal while cleaning up: ignored
    assert interrupts.received() == signal.SIGTERM
