"""Per-call cost of the dual neural network (12) along a PUMA 560 trajectory.

Not a test: a script. It runs the paper's straight-line task (Zhang & Wang, Section V: L = 0.30 m
along (1, 1, 1)/√3, T = 10 s, starting at θ = 0) in a plain closed loop — the
network's θ̈ integrated with the same Euler update as the simulation — with the
joint-limit bounds (8) (μ = 20, η = 0.9), c = 1e-6 s, dt = 1e-3 s, and prints the
distribution of `StepSolution.solve_time_ns` and of the linear pieces per step.

    /work/venv/bin/python bench/bench_dual_network.py [--c 1e-6] [--dt 1e-3]
        [--duration 10] [--unbounded] [--warm-start] [--method dual_network]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.methods.base import StepProblem
from torqueopt_cli.methods.dual_network import DualNetworkSettings, DualNeuralNetwork
from torqueopt_cli.methods.dual_network_discrete import (
    DiscreteDualNetwork,
    DiscreteDualNetworkSettings,
)


def line(t: float, r0: np.ndarray, length=0.30, T=10.0):
    """Position, velocity, acceleration of the paper's line (Section V) at time t."""
    d = np.ones(3) / np.sqrt(3.0)
    w = np.pi / T
    s = length * np.sin(0.5 * w * t) ** 2
    sd = 0.5 * length * w * np.sin(w * t)
    sdd = 0.5 * length * w * w * np.cos(w * t)
    return r0 + s * d, sd * d, sdd * d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--c", type=float, default=1e-6, help="capacitance [s]")
    ap.add_argument("--dt", type=float, default=1e-3, help="control period [s]")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    ap.add_argument("--mu", type=float, default=20.0)
    ap.add_argument("--eta", type=float, default=0.9)
    ap.add_argument("--unbounded", action="store_true", help="joint limits off")
    ap.add_argument("--warm-start", action="store_true", help="start from the first equilibrium")
    ap.add_argument(
        "--method", default="dual_network", choices=["dual_network", "dual_network_discrete"]
    )
    args = ap.parse_args(argv)

    robot = load_robot("puma560")
    n, m = robot.n, robot.m
    if args.method == "dual_network":
        method = DualNeuralNetwork(DualNetworkSettings(c=args.c, warm_start=args.warm_start))
    else:
        method = DiscreteDualNetwork(DiscreteDualNetworkSettings())
    method.reset(n, m)
    q = np.zeros(n)
    qd = np.zeros(n)
    r0 = robot.tip_position(q)
    lo_c, hi_c = args.eta * robot.lower, args.eta * robot.upper
    steps = int(round(args.duration / args.dt))
    times = np.empty(steps + 1, dtype=np.int64)
    cpu = np.empty(steps + 1, dtype=np.int64)
    pieces = np.empty(steps + 1, dtype=np.int64)
    perr = 0.0
    q4min = 0.0
    wall = time.perf_counter()
    for k in range(steps + 1):
        t = k * args.dt
        terms = robot.terms(q, qd)
        pos, _, acc = line(t, r0)
        rdd = acc - terms.jdot_qd
        lo = hi = None
        if not args.unbounded:
            lo, hi = args.mu * (lo_c - q), args.mu * (hi_c - q)
        prob = StepProblem(
            terms.inertia, terms.bias, terms.jacobian, rdd, lo, hi, t, 0.0 if k == 0 else args.dt
        )
        c0 = time.thread_time_ns()
        sol = method.solve(prob, commit=True)
        cpu[k] = time.thread_time_ns() - c0
        times[k] = sol.solve_time_ns
        pieces[k] = sol.iterations
        perr = max(perr, float(np.abs(pos - terms.position).max()))
        q4min = min(q4min, float(q[3]))
        q = q + args.dt * qd + 0.5 * args.dt**2 * sol.qdd
        qd = qd + args.dt * sol.qdd
    wall = time.perf_counter() - wall

    us = times / 1e3
    print(f"method {args.method}: c = {args.c:g} s, dt = {args.dt:g} s, {steps + 1} calls, "
          f"joint limits {'off' if args.unbounded else f'on (mu={args.mu:g}, eta={args.eta:g})'}"
          f"{', warm start' if args.warm_start else ''}")  # fmt: skip
    print(f"per call [us]: median {np.median(us):.1f}, p90 {np.percentile(us, 90):.1f}, "
          f"p99 {np.percentile(us, 99):.1f}, max {us.max():.1f}, mean {us.mean():.1f}")  # fmt: skip
    print(f"  excluding the first 2 calls (start-up transient): median {np.median(us[2:]):.1f}, "
          f"p90 {np.percentile(us[2:], 90):.1f}, max {us[2:].max():.1f}")  # fmt: skip
    cu = cpu / 1e3
    print(
        f"  CPU time of the call (thread_time, insensitive to other processes) [us]: median "
        f"{np.median(cu):.1f}, p90 {np.percentile(cu, 90):.1f}, p99 {np.percentile(cu, 99):.1f}"
    )
    label = "pieces" if args.method == "dual_network" else "iterations"
    hist = Counter(pieces.tolist())
    if args.method == "dual_network":
        print(f"{label} per step: " + ", ".join(f"{k}: {v}" for k, v in sorted(hist.items())))
        if hasattr(method, "path_counts"):
            print(f"path: {dict(method.path_counts)}")
    else:
        print(f"{label} per step: median {np.median(pieces):.0f}, p90 "
              f"{np.percentile(pieces, 90):.0f}, max {pieces.max()}")  # fmt: skip
    print(f"max |position error| {perr * 1e3:.4f} mm, min theta4 {q4min:.4f} rad, "
          f"wall {wall:.1f} s (robot terms included)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
