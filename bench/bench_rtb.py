"""The paper's line task written the obvious way on Robotics Toolbox for Python + quadprog.

A reference point for `torqueopt bench` (issue 6): the same control loop
(robot terms, QP (9) with the joint-limit bounds, θ̈ held over dt: ZOH) on RTB's
DH PUMA 560 dynamics (`inertia`, `rne`, `jacob0`, `jacob0_dot`) and quadprog.
It is not a dependency of torqueopt; run it in a separate environment:

    python -m venv /tmp/rtb && /tmp/rtb/bin/pip install roboticstoolbox-python quadprog
    /tmp/rtb/bin/python bench/bench_rtb.py --steps 500

and compare its per-step median with `torqueopt bench --steps 500`.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import quadprog
import roboticstoolbox as rtb

LOWER = np.array([-2.775, -3.892, -0.905, -1.919, -1.745, -4.625])
UPPER = np.array([2.775, 0.750, 4.049, 2.967, 1.745, 4.625])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    args = parser.parse_args()
    robot = rtb.models.DH.Puma560().nofriction()
    dt, T, L, mu, eta = 1e-3, 10.0, 0.30, 20.0, 0.9
    d = np.ones(3) / np.sqrt(3)
    q, qd = np.zeros(6), np.zeros(6)
    r0 = robot.fkine(q).t
    times = []
    for k in range(args.steps):
        start = time.perf_counter_ns()
        t = k * dt
        sdd = L * np.pi**2 / (2 * T**2) * np.cos(np.pi * t / T)
        H = robot.inertia(q)
        b = robot.rne(q, qd, np.zeros(6))
        J = robot.jacob0(q)[:3]
        jdot_qd = robot.jacob0_dot(q, qd)[:3] @ qd
        rdd = sdd * d - jdot_qd
        lo, hi = mu * (eta * LOWER - q), mu * (eta * UPPER - q)
        # quadprog: min ½xᵀGx − aᵀx s.t. Cᵀx ≥ b, the first meq rows equalities.
        C = np.vstack([J, np.eye(6), -np.eye(6)]).T
        bvec = np.concatenate([rdd, lo, -hi])
        qdd = quadprog.solve_qp(H, -b, C, bvec, meq=3)[0]
        q = q + dt * qd + 0.5 * dt * dt * qdd
        qd = qd + dt * qdd
        times.append(time.perf_counter_ns() - start)
    times = np.array(times[20:]) / 1e3
    err = np.linalg.norm(
        robot.fkine(q).t - (r0 + L * np.sin(np.pi * args.steps * dt / (2 * T)) ** 2 * d)
    )
    print(
        f"RTB + quadprog, PUMA 560 line, {args.steps} steps: "
        f"median {np.median(times):.1f} µs/step, p90 {np.percentile(times, 90):.1f} µs/step "
        f"(position error at the end {err * 1e3:.3f} mm)"
    )


if __name__ == "__main__":
    main()
