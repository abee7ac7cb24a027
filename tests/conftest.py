"""Shared fixtures: the PUMA 560 and random states within its limits."""

from __future__ import annotations

import pytest

from torqueopt_cli.robots import load_robot


@pytest.fixture(scope="session")
def puma():
    return load_robot("puma560")


def random_state(robot, rng, speed=1.0):
    q = rng.uniform(0.9 * robot.lower, 0.9 * robot.upper)
    qd = rng.uniform(-speed, speed, robot.n)
    return q, qd


# A `torqueopt` process that stops at a chosen point of its own code, so that a test can
# kill it there: deterministic on any machine, unlike a kill after a sleep.
_PAUSE_HOOK = """
import functools, importlib, sys, time
signal_file, target, when, nth, match = sys.argv[1:6]
del sys.argv[1:6]
module_name, attr = target.split(":")
owner = importlib.import_module(module_name)
for part in attr.split(".")[:-1]:
    owner = getattr(owner, part)
name = attr.split(".")[-1]
real = getattr(owner, name)
calls = [0]

def pause():
    open(signal_file, "w").close()
    time.sleep(600)

@functools.wraps(real)
def hooked(*args, **kwargs):
    counted = match in " ".join(map(str, args)) if match else True
    calls[0] += counted
    hit = counted and calls[0] == int(nth)
    if hit and when == "before":
        pause()
    result = real(*args, **kwargs)
    if hit and when == "after":
        pause()
    return result

setattr(owner, name, hooked)
from torqueopt_cli.cli import main
main()
"""


def _start_paused(tmp_path, args, target, when="after", nth=1, match="", timeout=120.0, **popen):
    """Start ``torqueopt ARGS`` in a subprocess that pauses at a given call.

    Args:
        args: Command-line arguments of `torqueopt`.
        tmp_path: Folder for the signal file.
        target: ``module:attribute`` (e.g. ``torqueopt_cli.runner:write_csv``) to pause at.
        when: ``before`` or ``after`` the call.
        nth: Pause at the nth call (counting only calls whose arguments contain `match`).
        match: Substring of the call's arguments that makes a call count ('' counts all).
        timeout: Seconds to wait for the pause before failing the test, in [s].
        popen: Further `subprocess.Popen` arguments (stdout and stderr default to DEVNULL).

    Returns:
        The process, paused (it sleeps until killed).
    """
    import subprocess
    import sys
    import time

    signal_file = tmp_path / f".paused-{time.monotonic_ns()}"
    popen = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, **popen}
    proc = subprocess.Popen(
        [sys.executable, "-c", _PAUSE_HOOK, str(signal_file), target, when, str(nth), match,
         *map(str, args)],
        **popen,
    )  # fmt: skip
    deadline = time.monotonic() + timeout
    while not signal_file.exists():
        if proc.poll() is not None:
            raise AssertionError(f"torqueopt ended (exit {proc.returncode}) before {target}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"torqueopt did not reach {target} within {timeout} s")
        time.sleep(0.005)
    return proc


@pytest.fixture
def start_paused(tmp_path):
    """`_start_paused` with the test's tmp_path; the process is killed at teardown if alive."""
    procs = []

    def start(args, target, when="after", nth=1, match="", **popen):
        procs.append(_start_paused(tmp_path, args, target, when, nth, match, **popen))
        return procs[-1]

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
