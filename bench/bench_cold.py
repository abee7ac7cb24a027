"""Cold start vs warm: the quick start's job with an empty kernel cache, then again.

Not a test: a script that prints figures (issue #25). Three parts:

1. **cold vs warm**: ``torqueopt run CONFIG`` (default: the quick start's
   ``configs/paper/line_limits.toml``, its default worker count) in a fresh process with an
   empty numba cache (``NUMBA_CACHE_DIR`` a new folder), then the same run again on the
   cache it filled: wall time, CPU time of the processes (workers included), the ratio and
   the cache's size, with the machine's load average before each.
2. **per kernel**: the same job in one process (``--jobs 1``) on another empty cache, with
   numba's compile events recorded: each entry compiled from Python (the loop's entries
   per method, the formulas the Python paths call) with its compile time, callees
   included, and the functions whose own compile (callees excluded) costs the most.
3. **beside another checkout** (``--base DIR``, a worktree of an earlier commit with its own
   ``DIR/.venv``): part 1 for both, alternately, and ``torqueopt bench --steps N`` for both,
   alternately (min of ``--rounds`` runs each): the full step and its integration span per
   method, side by side.

    python bench/bench_cold.py [CONFIG] [--base DIR] [--steps 3000] [--rounds 2]
        [--skip-kernels]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
QUICK_START = "configs/paper/line_limits.toml"


def _load() -> str:
    """The 1-minute load average (how busy the machine was), as text."""
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:
        return "n/a"


def _tree_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def timed_run(python: Path, cwd: Path, config: str, cache: Path, jobs: int | None) -> dict:
    """One ``torqueopt run`` in a fresh process on the numba cache `cache`: wall and CPU."""
    out = Path(tempfile.mkdtemp(prefix="torqueopt-cold-")) / "results"
    cmd = [str(python.parent / "torqueopt"), "run", config, "--out", str(out), "-q"]
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    load = _load()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    shutil.rmtree(out.parent, ignore_errors=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr[-500:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "load": load}


def cold_and_warm(python: Path, cwd: Path, config: str, jobs: int | None) -> dict:
    """Part 1: a run on an empty cache, then one on the cache it filled."""
    cache = Path(tempfile.mkdtemp(prefix="torqueopt-numba-"))
    try:
        cold = timed_run(python, cwd, config, cache, jobs)
        size = _tree_size(cache)
        warm = timed_run(python, cwd, config, cache, jobs)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return {"cold": cold, "warm": warm, "ratio": cold["wall_s"] / warm["wall_s"],
            "cache_mb": size / 1e6}  # fmt: skip


#: Part 2 runs in a child process: numba's compile events of one in-process run.
_KERNELS = r"""
import collections, json, sys, time, tempfile
from numba.core import event
stack, tops, own = [], [], collections.defaultdict(float)
class Listener(event.Listener):
    def on_start(self, ev):
        stack.append([ev.data["dispatcher"].py_func.__qualname__, time.perf_counter(), 0.0])
    def on_end(self, ev):
        name, t0, inner = stack.pop()
        spent = time.perf_counter() - t0
        own[name] += spent - inner
        if stack:
            stack[-1][2] += spent
        else:
            tops.append((name, spent))
event.register("numba:compile", Listener())
from torqueopt_cli.cli import app
from typer.testing import CliRunner
out = tempfile.mkdtemp() + "/r"
t0 = time.perf_counter()
res = CliRunner().invoke(app, ["run", sys.argv[1], "--out", out, "-q", "--jobs", "1"])
wall = time.perf_counter() - t0
assert res.exit_code == 0, res.output
print(json.dumps({"wall_s": wall, "tops": tops, "own": sorted(own.items(), key=lambda x: -x[1])}))
"""


def kernel_times(python: Path, cwd: Path, config: str) -> dict:
    """Part 2: the compile time of each kernel entry of the job, on an empty cache."""
    cache = Path(tempfile.mkdtemp(prefix="torqueopt-numba-"))
    try:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
        done = subprocess.run([str(python), "-c", _KERNELS, config], cwd=cwd, env=env,
                              capture_output=True, text=True)  # fmt: skip
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    if done.returncode != 0:
        raise SystemExit(f"the per-kernel run failed: {done.stderr[-800:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def bench_steps(python: Path, cwd: Path, steps: int) -> dict[str, dict]:
    """``torqueopt bench --steps N`` of one checkout: its rows by method."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.json"
        cmd = [str(python.parent / "torqueopt"), "bench", "--steps", str(steps), "--json",
               str(out)]  # fmt: skip
        done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} (in {cwd}) failed: {done.stderr[-500:]}")
        return {r["method"]: r for r in json.loads(out.read_text())}


def _python_of(checkout: Path) -> Path:
    python = checkout / ".venv" / "bin" / "python"
    if not python.exists():
        raise SystemExit(f"--base {checkout}: no {python} (a worktree with its own venv)")
    return python


def print_cold(label: str, r: dict) -> None:
    c, w = r["cold"], r["warm"]
    print(f"{label}: cold {c['wall_s']:.1f} s wall, {c['cpu_s']:.1f} CPU-s (load {c['load']}); "
          f"warm {w['wall_s']:.1f} s wall, {w['cpu_s']:.1f} CPU-s (load {w['load']}); "
          f"cold/warm {r['ratio']:.2f}×; cache {r['cache_mb']:.1f} MB")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=QUICK_START)
    ap.add_argument("--jobs", type=int, default=None, help="--jobs of the runs (default: run's)")
    ap.add_argument("--base", type=Path, help="Another checkout (with .venv) to compare with.")
    ap.add_argument("--steps", type=int, default=3000, help="Steps of the bench (with --base).")
    ap.add_argument("--rounds", type=int, default=2, help="Alternating rounds (with --base).")
    ap.add_argument("--skip-kernels", action="store_true", help="Leave out part 2.")
    args = ap.parse_args(argv)
    here = (HERE, Path(sys.executable))  # this checkout's venv (its `torqueopt` beside python)
    sides = [("HEAD", *here)]
    if args.base is not None:
        base = args.base.resolve()
        sides.append((f"base {base.name}", base, _python_of(base)))
    print(f"machine: {os.cpu_count()} cores, load {_load()}; config {args.config}")
    rounds = args.rounds if args.base is not None else 1
    cold: dict[str, list[dict]] = {label: [] for label, *_ in sides}
    for _ in range(rounds):
        for label, cwd, python in sides:
            cold[label].append(cold_and_warm(python, cwd, args.config, args.jobs))
            print_cold(label, cold[label][-1])
    if not args.skip_kernels:
        k = kernel_times(Path(sys.executable), HERE, args.config)
        total = sum(t for _, t in k["tops"])
        print(
            f"\nper kernel (HEAD, one process, empty cache): {total:.1f} s of compile in a "
            f"{k['wall_s']:.1f} s run; entries compiled from Python, callees included:"
        )
        for name, t in sorted(k["tops"], key=lambda x: -x[1]):
            if t >= 0.1:
                print(f"  {t:7.2f} s  {name}")
        print("own compile time (callees excluded), the costliest:")
        for name, t in k["own"][:15]:
            print(f"  {t:7.2f} s  {name}")
    if args.base is not None:
        runs: dict[str, list[dict]] = {label: [] for label, *_ in sides}
        for _ in range(args.rounds):
            for label, cwd, python in sides:
                runs[label].append(bench_steps(python, cwd, args.steps))
        head, base_label = sides[0][0], sides[1][0]
        print(f"\nbench --steps {args.steps}, min of {args.rounds} alternating runs, µs "
              f"(load now {_load()}):")  # fmt: skip
        print(f"  {'method':26} {'full step':>22} {'ratio':>6}   {'integration':>18}")
        for method in runs[head][0]:

            def best(label, key, m=method):
                vals = [r[m][key] for r in runs[label] if key in r.get(m, {})]
                return min(vals) if vals else float("nan")

            h, b = best(head, "step_median_us"), best(base_label, "step_median_us")
            hi, bi = best(head, "integration_median_us"), best(base_label, "integration_median_us")
            print(f"  {method:26} {b:9.1f} → {h:9.1f} {h / b:6.2f}   {bi:7.1f} → {hi:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
