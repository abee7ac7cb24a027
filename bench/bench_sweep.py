"""Speedup of 2 local jobs over 1, and the per-case overhead of the dask executor.

Runs one 200-case sweep (100 random PUMA 560 tasks × pseudoinverse and qp:daqp,
dt = 2 ms, 1–2 s motions) through `torqueopt_cli.sweep.execute.execute`, with
the case files written as the CLI writes them, and prints:

* serial (in-process) wall time T₁, 2-process pool wall time T₂ (worker
  start-up included) and the speedup T₁/T₂;
* dask LocalCluster (2 workers, 1 thread each): cluster start-up, the sweep on
  the warm cluster T_d and T₁/T_d;
* per-case overhead of an executor with w workers: (w·T − T₁)/N, the worker
  time per case beyond the in-process cost.

Usage: ``python bench/bench_sweep.py [--count 100] [--dt 0.002] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import tempfile
import time
from pathlib import Path

from torqueopt_cli.store.schema import TIMING_COLUMNS
from torqueopt_cli.sweep.execute import dask_client, execute, payload
from torqueopt_cli.sweep.plan import plan_sweep
from torqueopt_cli.sweep.store import SweepStore


def bench_config(count: int, dt: float) -> dict:
    """The benchmark sweep: `count` random tasks × 2 methods (2·count cases)."""
    return {
        "name": "bench_sweep",
        "robot": {"name": "puma560"},
        "simulation": {"dt": dt},
        "methods": [{"name": "pseudoinverse"}, {"name": "qp:daqp"}],
        "sweep": {"random": {"count": count, "seed": 7, "duration": [1.0, 2.0]}},
    }


def _spin(n: int) -> float:
    """A fixed pure-Python workload; returns its wall time [s]."""
    start = time.perf_counter()
    x = 0
    for i in range(n):
        x += i
    return time.perf_counter() - start


def parallel_ceiling(n: int = 10_000_000) -> float:
    """Speedup two processes get on two copies of a fixed workload right now (≤ 2).

    Other processes on the machine lower it; the sweep's speedup is to be read against it.
    """
    from concurrent.futures import ProcessPoolExecutor

    one = _spin(n)
    with ProcessPoolExecutor(2) as pool:
        pool.submit(_spin, 1000).result()  # start-up outside the timing
        start = time.perf_counter()
        list(pool.map(_spin, [n, n]))
        two = time.perf_counter() - start
    return 2 * one / two


def timed_sweep(plan, out: Path, **kwargs) -> tuple[float, object]:
    """Run every case of `plan` into a fresh `out`; (wall time [s], summary frame)."""
    store = SweepStore.prepare(out)
    by_id = {c.case_id: c for c in plan.cases}
    jobs = [payload(c) for c in plan.cases]
    start = time.perf_counter()
    execute(jobs, lambda r: store.write_case(by_id[r["case_id"]], r), **kwargs)
    wall = time.perf_counter() - start
    summary, _ = store.gather(plan)
    return wall, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100, help="random tasks (cases = 2·count)")
    parser.add_argument("--dt", type=float, default=0.002, help="control period [s]")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = parser.parse_args()

    plan = plan_sweep(bench_config(args.count, args.dt), "bench_sweep")
    n = len(plan.cases)
    load0 = os.getloadavg()[0]
    ceiling0 = parallel_ceiling()
    print(f"{n} cases on {os.cpu_count()} CPUs (1-min load average before: {load0:.2f}; "
          f"2-process speedup of a pure-Python loop now: {ceiling0:.2f}x)")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t1, s1 = timed_sweep(plan, tmp / "serial", executor="local", workers=1)
        print(f"serial (in-process)     T1 = {t1:7.2f} s   ({1e3 * t1 / n:.1f} ms/case)")
        t2, s2 = timed_sweep(plan, tmp / "local2", executor="local", workers=2)
        print(f"local, 2 processes      T2 = {t2:7.2f} s   speedup T1/T2 = {t1 / t2:.2f}x")

        start = time.perf_counter()
        client, cluster = dask_client(2)
        client.run(importlib.import_module, "torqueopt_cli.sweep.execute")  # warm the workers
        startup = time.perf_counter() - start
        try:
            td, sd = timed_sweep(plan, tmp / "dask2", executor="dask", client=client)
        finally:
            client.close()
            cluster.close()
        print(f"dask LocalCluster(2)    start-up {startup:.2f} s, Td = {td:7.2f} s   "
              f"speedup T1/Td = {t1 / td:.2f}x")  # fmt: skip

    drop = list(TIMING_COLUMNS)
    same = s1.drop(columns=drop).equals(s2.drop(columns=drop)) and s1.drop(columns=drop).equals(
        sd.drop(columns=drop)
    )
    local_overhead = (2 * t2 - t1) / n
    dask_overhead = (2 * td - t1) / n
    print(f"per-case overhead (w·T − T1)/N: local pool {1e3 * local_overhead:.2f} ms, "
          f"dask {1e3 * dask_overhead:.2f} ms (dask − local: "
          f"{1e3 * (td - t2) / n:.2f} ms of wall time per case)")  # fmt: skip
    print(f"rows identical across executors (timing columns aside): {same}")
    load1 = os.getloadavg()[0]
    ceiling1 = parallel_ceiling()
    print(f"after: 1-min load average {load1:.2f}, pure-Python 2-process speedup {ceiling1:.2f}x "
          "(other processes on the machine lower both)")  # fmt: skip
    figures = {
        "cases": n,
        "cpus": os.cpu_count(),
        "serial_s": t1,
        "local2_s": t2,
        "speedup_local2": t1 / t2,
        "dask_startup_s": startup,
        "dask2_s": td,
        "speedup_dask2": t1 / td,
        "overhead_local_per_case_s": local_overhead,
        "overhead_dask_per_case_s": dask_overhead,
        "rows_identical": bool(same),
        "load_average_before": load0,
        "load_average_after": load1,
        "parallel_ceiling_before": ceiling0,
        "parallel_ceiling_after": ceiling1,
    }
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
