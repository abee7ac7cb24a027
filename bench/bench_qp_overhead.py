"""Where qpbenchmark's per-problem time and torqueopt's per-step solve time differ.

    python bench/bench_qp_overhead.py results/qpbench/steps [--repeat 5]

On every problem of an exported set (`torqueopt export-qps`, problems without torque
rows), per backend, the median over problems of the minimum of `repeat` timings of
(a) ``qpsolvers.solve_problem`` as qpbenchmark times it (default settings, cold),
(b) the backend's native path in torqueopt (`qp:<backend>`), a fresh method per problem
(set-up included, nothing to warm-start from), (c) the same native path on one method
instance solving the problems in order (set up once, updated in place or warm-started
from the previous problem, which is 500 control steps away, not 1). The three are
measured alternately on each problem, so that the machine's load hits them alike.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import qpsolvers

from torqueopt_cli.methods import StepProblem, get_method_class


def step_problem(qp: qpsolvers.Problem) -> StepProblem:
    return StepProblem(qp.P, qp.q, qp.A, qp.b, qp.lb, qp.ub)


def sparse(qp: qpsolvers.Problem) -> qpsolvers.Problem:
    import scipy.sparse as spa

    csc = lambda a: None if a is None else spa.csc_matrix(a)  # noqa: E731
    return qpsolvers.Problem(csc(qp.P), qp.q, csc(qp.G), qp.h, csc(qp.A), qp.b, qp.lb, qp.ub)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    paths = sorted((args.folder / "problems").glob("*.npz"))
    problems = [qpsolvers.Problem.load(str(p)) for p in paths]
    problems = [p for p in problems if p.G is None]
    n, m = problems[0].q.size, problems[0].A.shape[0]
    backends = [b for b in ("daqp", "quadprog", "piqp", "proxqp", "osqp", "clarabel", "highs")
                if b in qpsolvers.available_solvers]  # fmt: skip
    only_sparse = set(qpsolvers.sparse_solvers) - set(qpsolvers.dense_solvers)
    kwargs = {b: {} for b in backends}
    try:  # qpbenchmark's default settings for each solver (its time limit, …)
        from qpbenchmark.benchmark import load_test_set

        ts = load_test_set(str((args.folder / "torqueopt_steps.py").resolve()))
        kwargs = {b: dict(ts.solver_settings["default"][b]) for b in backends}
    except ImportError:
        pass
    print(f"{len(problems)} problems; medians over them of the min of {args.repeat} [µs]")
    print(f"{'backend':10} {'qpsolvers':>10} {'native cold':>12} {'native seq.':>12}")
    for backend in backends:
        cls = get_method_class(f"qp:{backend}")
        seq = cls(cls.Settings())
        seq.reset(n, m)
        times = np.full((len(problems), 3), np.inf)
        for _ in range(args.repeat):
            for i, qp in enumerate(problems):
                given = sparse(qp) if backend in only_sparse else qp  # as qpbenchmark: untimed
                t0 = time.perf_counter()
                qpsolvers.solve_problem(given, solver=backend, **kwargs[backend])
                t1 = time.perf_counter()
                cold = cls(cls.Settings())
                cold.reset(n, m)
                t2 = time.perf_counter()
                cold.solve(step_problem(qp))
                t3 = time.perf_counter()
                seq.solve(step_problem(qp))
                t4 = time.perf_counter()
                times[i] = np.minimum(times[i], [t1 - t0, t3 - t2, t4 - t3])
        med = np.median(times, axis=0) * 1e6
        print(f"{backend:10} {med[0]:10.1f} {med[1]:12.1f} {med[2]:12.1f}")


if __name__ == "__main__":
    main()
