"""Running sweep cases: in-process, on a local process pool, or on a dask cluster.

Workers receive plain data (a case's resolved config and id) and build the
robot and method themselves: Pinocchio models do not pickle. The robot is
cached per worker process, keyed by its config. A worker returns the row,
the events and (optionally) the time series as CSV text; the parent process
writes the files, so workers on other machines need no shared disk.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np

from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.core.robots import Robot, file_sha256, load_robot
from torqueopt_cli.exceptions import Status, SweepError, TorqueoptError
from torqueopt_cli.runner.build import build_methods, initial_state
from torqueopt_cli.runner.case import run_case, state_names
from torqueopt_cli.runner.plan import Plan
from torqueopt_cli.runtime.interrupts import stop_pool, worker_init, workers_starting
from torqueopt_cli.store.schema import SUMMARY_COLUMNS
from torqueopt_cli.store.timeseries import timeseries_bytes, timeseries_frame
from torqueopt_cli.sweep.plan import Case

EXECUTORS = ("local", "dask")

_ROBOTS: dict[str, Robot] = {}


def payload(case: Case, timeseries: bool = False) -> dict[str, Any]:
    """What a worker receives for one case: plain data only.

    Args:
        case: The case.
        timeseries: Also return the run's time series.
    """
    return {
        "case_id": case.case_id,
        "config": case.config,
        "timeseries": timeseries,
        "inputs": case.inputs,
    }


def cached_robot(robot_config: dict[str, Any], inputs: dict[str, str] | None = None) -> Robot:
    """The robot of a case config's ``robot`` table, built once per process.

    Args:
        robot_config: The ``robot`` table.
        inputs: The SHA-256 of the files it is loaded from (`Case.inputs`): part of the
            key, so that a worker that outlives a sweep never reuses an edited URDF's model.
    """
    key = json.dumps([robot_config, inputs or {}], sort_keys=True)
    robot = _ROBOTS.get(key)
    if robot is None:
        robot = load_robot(
            robot_config["name"],
            tip_frame=robot_config.get("tip_frame"),
            task=robot_config.get("task", "position"),
            rotor_inertia=robot_config.get("rotor_inertia", True),
        )
        _ROBOTS[key] = robot
    return robot


def _plain(value: Any) -> Any:
    """JSON-ready scalar: numpy scalars unwrapped, NaN as None."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _error_row(config: dict[str, Any], exc: BaseException, internal: bool = True) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(SUMMARY_COLUMNS)
    entry = config["methods"][0]
    row.update(
        scenario=config["scenarios"][0]["name"],
        method=entry.get("label") or entry["name"],
        status=Status.ERROR,
        message=f"internal error: {type(exc).__name__}: {exc}" if internal else str(exc),
        steps=0,
        dt_s=config["simulation"]["dt"],
    )
    return row


def run_payload(job: dict[str, Any]) -> dict[str, Any]:
    """Run one case in this process (the function workers execute).

    Args:
        job: From `payload`.

    Returns:
        ``case_id``, ``row`` (summary columns), ``events`` (list of event rows)
        and ``timeseries`` (the bytes of a Parquet file, or None). An exception inside the run
        gives a row with status ``error`` and the exception as message.
    """
    case_id, config = job["case_id"], job["config"]
    try:
        for path, sha in (job.get("inputs") or {}).items():  # the files the case id hashes
            if file_sha256(path) != sha:
                raise SweepError(
                    "", f"{path} changed after the sweep was planned; run the sweep again"
                )
        loaded = parse_config(config, f"case {case_id}")
        robot = cached_robot(config["robot"], job.get("inputs"))
        methods = build_methods(loaded)
        sc = loaded.scenarios[0]
        plan = Plan(loaded, robot, methods, {sc.name: initial_state(robot, sc, f"case {case_id}")})
        spec = methods[0]
        res = run_case(plan, sc.name, spec)
        text = None
        if job.get("timeseries"):
            names = state_names(spec, robot.n, robot.m)
            frame = timeseries_frame(res.record, robot.joint_names, names)
            text = timeseries_bytes(frame)  # Parquet (`timeseries.TIMESERIES_FORMATS`)
        row, events = res.row, res.events
    except TorqueoptError as exc:  # a changed or missing input file: said as it is
        row, events, text = _error_row(config, exc, internal=False), [], None
    except Exception as exc:  # a bug must not stop the other cases
        row, events, text = _error_row(config, exc), [], None
    return {
        "case_id": case_id,
        "row": {k: _plain(v) for k, v in row.items()},
        "events": [{k: _plain(v) for k, v in e.items()} for e in events],
        "timeseries": text,
    }


def _pool_context():
    """How the local pool starts its workers.

    ``fork`` on Linux when this process runs a single thread (instant start-up,
    the modules already imported; safe without other threads, which is why the
    progress bar starts only after the workers: see `execute`), else
    ``forkserver`` preloading this module, else ``spawn``.
    """
    methods = multiprocessing.get_all_start_methods()
    if sys.platform == "linux" and "fork" in methods and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([__name__])
        return ctx
    return multiprocessing.get_context("spawn")


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Child processes started inside ignore SIGINT (inherited), so Ctrl-C is the parent's."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: nothing to do
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_serial(
    jobs: Iterable[dict], on_result: Callable[[dict], None], on_start: Callable[[], None]
) -> None:
    on_start()
    for job in jobs:
        on_result(run_payload(job))


def _run_local(
    jobs: list[dict],
    workers: int,
    on_result: Callable[[dict], None],
    on_start: Callable[[], None],
) -> None:
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=_pool_context(),
        initializer=worker_init,
        initargs=(os.getpid(),),
    )
    try:
        with workers_starting():
            futures = [pool.submit(run_payload, job) for job in jobs]  # workers start here
        on_start()
        for fut in as_completed(futures):
            on_result(fut.result())
    except BrokenProcessPool:
        stop_pool(pool)
        raise SweepError(
            "",
            "a worker process died (killed or out of memory); finished cases are saved, "
            "run again with --resume",
        ) from None
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def dask_client(jobs: int, scheduler: str | None = None):
    """A dask.distributed Client: to `scheduler`, or to a new LocalCluster.

    Args:
        jobs: Workers of the LocalCluster (one process, one thread each).
        scheduler: Address of a running scheduler (``tcp://host:8786``).

    Returns:
        (client, cluster or None): close both when done.

    Raises:
        SweepError: dask.distributed is missing or the scheduler cannot be reached.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise SweepError(
            "--executor dask needs dask.distributed", "pip install 'dask[distributed]'"
        ) from None
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"--scheduler {scheduler}", f"cannot connect ({exc})") from None
    with _sigint_ignored():
        cluster = LocalCluster(
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
    return Client(cluster), cluster


def _run_dask(
    jobs: list[dict], client, on_result: Callable[[dict], None], on_start: Callable[[], None]
) -> None:
    from dask.distributed import as_completed as dask_completed

    futures = client.map(run_payload, jobs, pure=False)
    try:
        on_start()
        for fut in dask_completed(futures):
            on_result(fut.result())
    except TorqueoptError:
        client.cancel(futures)
        raise
    except (KeyboardInterrupt, SystemExit):
        client.cancel(futures)
        raise
    except Exception as exc:  # KilledWorker, lost scheduler, …
        client.cancel(futures)
        raise SweepError(
            "dask",
            f"{type(exc).__name__}: {exc}; finished cases are saved, run again with --resume",
        ) from None


def execute(
    jobs: list[dict[str, Any]],
    on_result: Callable[[dict[str, Any]], None],
    *,
    executor: str = "local",
    workers: int = 1,
    scheduler: str | None = None,
    client=None,
    on_start: Callable[[], None] | None = None,
) -> None:
    """Run cases, handing each result to `on_result` (in the calling process) as it finishes.

    Args:
        jobs: From `payload`.
        on_result: Called with each `run_payload` result, in completion order.
        executor: ``local`` (in-process when `workers` is 1, else a process pool)
            or ``dask``.
        workers: Worker processes (local pool or LocalCluster).
        scheduler: dask only: address of an existing scheduler.
        client: dask only: an existing Client to use (not closed here).
        on_start: Called once the workers are started, before the first result
            (start threads such as a progress bar here, not before: the local
            pool may fork its workers).

    Raises:
        SweepError: A worker died or the cluster failed (finished cases were handed over).
    """
    start = on_start or (lambda: None)
    if not jobs:
        start()
        return
    if executor == "local":
        if workers <= 1:
            _run_serial(jobs, on_result, start)
        else:
            _run_local(jobs, min(workers, len(jobs)), on_result, start)
        return
    if executor != "dask":
        raise SweepError("", f"unknown executor {executor!r} (use {' or '.join(EXECUTORS)})")
    if client is not None:
        _run_dask(jobs, client, on_result, start)
        return
    client, cluster = dask_client(workers, scheduler)
    try:
        _run_dask(jobs, client, on_result, start)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
