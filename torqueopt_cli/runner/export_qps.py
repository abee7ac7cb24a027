"""The step QPs of runs as a test set: qpsolvers `Problem` files with reference solutions.

Each control step of a run hands its method one QP in θ̈ (`methods.StepProblem`),

    min ½θ̈ᵀWθ̈ + cᵀθ̈   s.t.  Jθ̈ = r̈_d,   ξ⁻ ≤ θ̈ ≤ ξ⁺,   l ≤ Aθ̈ ≤ u,

which in qpsolvers' form is P = W, q = c, A = J, b = r̈_d, lb = ξ⁻, ub = ξ⁺ and the
finite sides of the rows as Gθ̈ ≤ h (`methods.qp.rows.row_sides`). `export` reruns a
config's scenarios along one QP method (the states, and so the problems, are those of
its closed loop), keeps every K-th step's problem and writes it with `Problem.save`,
beside a reference solution (`reference_solution`) and a qpbenchmark test-set module
(`TEST_SET_MODULE`) that runs the folder with qpbenchmark's own command line.
"""

from __future__ import annotations

import dataclasses
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import qpsolvers
import tomli_w

from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.methods import StepProblem, get_method_class
from torqueopt_cli.methods.qp.rows import row_sides
from torqueopt_cli.runner.build import MethodSpec
from torqueopt_cli.runner.case import simulate_scenario
from torqueopt_cli.simulation.gate import problem_copy
from torqueopt_cli.store.atomic import atomic_write_bytes, atomic_write_text, write_csv
from torqueopt_cli.store.paths import inside, safe_component
from torqueopt_cli.store.provenance import metadata

#: File name of the test-set module; qpbenchmark loads the class `TorqueoptSteps` from it
#: (its loader turns the module name into the class name: ``name.title()`` without ``_``).
TEST_SET_MODULE = "torqueopt_steps.py"
#: proxqp's tolerances for the reference solve, before its active set is solved exactly.
REFERENCE_EPS = 1e-12
#: A reference whose residuals (qpbenchmark's definitions) exceed this is refused.
REFERENCE_TOL = 1e-9

TEST_SET_SOURCE = '''"""Step QPs exported by `torqueopt export-qps`, one per scenario and step.

Run with qpbenchmark's own command line, as its own test sets:

    qpbenchmark --results-path results/torqueopt_steps.csv torqueopt_steps.py run --author NAME

Problems are ``problems/<scenario>__<step>.npz`` (qpsolvers ``Problem.save``); reference
solutions (x, y, z, z_box, cost) are ``reference/`` files of the same names, and
``manifest.csv`` lists every problem with its time, sizes and active constraints.
"""

from pathlib import Path

import qpbenchmark
from qpbenchmark.problem import Problem

HERE = Path(__file__).resolve().parent


class TorqueoptSteps(qpbenchmark.TestSet):
    """The per-step QPs in joint accelerations of torqueopt runs."""

    @property
    def description(self) -> str:
        return (
            "Per-step QPs in joint accelerations of redundant-manipulator control "
            "(torqueopt): H-weighted cost, task equality, joint-acceleration bounds and "
            "torque rows where configured; each step solved as an independent problem."
        )

    @property
    def title(self) -> str:
        return "torqueopt step QPs"

    @property
    def sparse_only(self) -> bool:
        return False

    def define_tolerances(self, runtime: float = 1.0) -> None:
        super().define_tolerances(runtime)

    def __iter__(self):
        for path in sorted((HERE / "problems").glob("*.npz")):
            yield Problem.load(str(path))
'''


@dataclass
class Exported:
    """One exported step: its name, where it came from and its reference solution."""

    name: str
    scenario: str
    step: int
    t: float
    problem: qpsolvers.Problem
    solution: qpsolvers.Solution
    reference: str


def to_qpsolvers(p: StepProblem) -> qpsolvers.Problem:
    """The step's QP in qpsolvers' form (bounds and rows only when the step has them).

    Args:
        p: The step problem as a method received it.

    Returns:
        P = W, q = c, G, h = the rows' finite sides, A = J, b = r̈_d, lb = ξ⁻, ub = ξ⁺.
    """
    G, h = row_sides(p)
    if G is not None and G.shape[0] == 0:
        G = h = None

    def copy(a):
        return None if a is None else np.array(a, dtype=float)

    return qpsolvers.Problem(copy(p.W), copy(p.c), copy(G), copy(h), copy(p.jacobian),
                             copy(p.rdd), copy(p.lower), copy(p.upper))  # fmt: skip


def _cost(problem: qpsolvers.Problem, x: np.ndarray) -> float:
    return float(0.5 * x @ problem.P @ x + problem.q @ x)


def _solved_on_active_set(problem: qpsolvers.Problem, sol: qpsolvers.Solution):
    """The KKT system solved exactly on the constraints with non-zero multipliers in `sol`.

    The optimum and its multipliers satisfy the KKT equations of those constraints alone
    (a constraint with a zero multiplier drops out), whose solution is unique when W is
    positive definite and the active rows are independent: the exact closed form.

    Returns:
        A `qpsolvers.Solution` with x, y, z, z_box, or None (singular system, or a
        multiplier of the wrong sign: a row's z < 0 or a bound's on the other side).
    """
    P, q, n = problem.P, problem.q, problem.q.size
    scale = max(1.0, float(np.abs(q).max()))
    tol = 1e-9 * scale
    rows, rhs = [problem.A], [problem.b]
    z_active = np.zeros(0, dtype=int)
    if problem.G is not None:
        z_active = np.flatnonzero(sol.z > tol)
        rows.append(problem.G[z_active])
        rhs.append(problem.h[z_active])
    box = np.zeros(0, dtype=int)
    if problem.lb is not None:
        box = np.flatnonzero(np.abs(sol.z_box) > tol)
        side = np.where(sol.z_box[box] > 0, problem.ub[box], problem.lb[box])
        rows.append(np.eye(n)[box])
        rhs.append(side)
    C, d = np.vstack(rows), np.concatenate(rhs)
    k = C.shape[0]
    kkt = np.block([[P, C.T], [C, np.zeros((k, k))]])
    try:
        out = np.linalg.solve(kkt, np.concatenate([-q, d]))
    except np.linalg.LinAlgError:
        return None
    x, lam = out[:n], out[n:]
    m, nz = problem.A.shape[0], z_active.size
    # The residuals do not see a multiplier's sign (qpsolvers' dual residual and gap hold
    # for any z on an active set): a row's z < 0, or a bound's z_box on the other side,
    # means the set is not the optimum's, whose x this is not.
    if np.any(lam[m : m + nz] < -tol) or np.any(
        np.sign(sol.z_box[box]) * lam[m + nz :] < -tol if box.size else False
    ):
        return None
    exact = qpsolvers.Solution(problem)
    exact.found, exact.x, exact.y = True, x, lam[:m]
    if problem.G is not None:
        exact.z = np.zeros(problem.G.shape[0])
        exact.z[z_active] = lam[m : m + nz]
    if problem.lb is not None:
        exact.z_box = np.zeros(n)
        exact.z_box[box] = lam[m + nz :]
    return exact


def residuals(sol: qpsolvers.Solution) -> tuple[float, float, float]:
    """qpbenchmark's measures of a solution: primal and dual residuals, duality gap."""
    return sol.primal_residual(), sol.dual_residual(), sol.duality_gap()


def reference_solution(problem: qpsolvers.Problem) -> tuple[qpsolvers.Solution, str]:
    """A high-accuracy solution of a step QP and how it was obtained.

    proxqp at ``eps_abs`` = `REFERENCE_EPS` (no relative tolerance, `_proxqp`) finds the
    active set;
    the KKT equations on that set are then solved exactly (`_solved_on_active_set`) and
    kept when their solution is feasible with multipliers of the right signs (residuals
    below `REFERENCE_TOL`), else proxqp's own solution is kept if it meets them.

    Returns:
        The solution (x, y, z, z_box) and ``"active-set KKT"`` or ``"proxqp"``.

    Raises:
        ValueError: Neither meets `REFERENCE_TOL` (not expected on a feasible step).
    """
    sol = _proxqp(problem)
    if not sol.found:
        raise ValueError("proxqp found no solution")
    exact = _solved_on_active_set(problem, sol)
    if exact is not None and max(residuals(exact)) <= REFERENCE_TOL * _scale(problem):
        return exact, "active-set KKT"
    if max(residuals(sol)) <= REFERENCE_TOL * _scale(problem):
        return sol, "proxqp"
    raise ValueError(f"no reference solution within {REFERENCE_TOL:g} (residuals "
                     f"{', '.join(f'{r:.2g}' for r in residuals(sol))})")  # fmt: skip


def _two_sided(G: np.ndarray, h: np.ndarray):
    """Gθ̈ ≤ h as rows l ≤ Cθ̈ ≤ u, a pair of rows G_i = −G_j joined into one two-sided row
    (proxqp can call a feasible problem infeasible when it gets each side as its own row).

    Returns:
        C, l, u and, per row of G, (its row of C, +1 for an upper side or −1 for a lower).
    """
    rows, lower, upper, where = [], [], [], []
    index: dict[bytes, int] = {}
    for i, g in enumerate(G):
        j = index.get((-g).tobytes())
        if j is not None and lower[j] == -np.inf:
            lower[j] = -h[i]
            where.append((j, -1))
            continue
        index[g.tobytes()] = len(rows)
        rows.append(g)
        lower.append(-np.inf)
        upper.append(h[i])
        where.append((len(rows) - 1, 1))
    return np.array(rows), np.array(lower), np.array(upper), where


def _proxqp(problem: qpsolvers.Problem) -> qpsolvers.Solution:
    """proxqp's dense API at `REFERENCE_EPS`, its duals in qpsolvers' convention.

    The duality-gap test keeps it from stopping a little inside an active bound.
    """
    from proxsuite import proxqp

    n = problem.q.size
    C = l = u = None
    if problem.G is not None:
        C, l, u, where = _two_sided(problem.G, problem.h)
    box = {} if problem.lb is None else {"l_box": problem.lb, "u_box": problem.ub}
    res = proxqp.dense.solve(
        problem.P, problem.q, problem.A, problem.b, C, l, u, **box, eps_abs=REFERENCE_EPS,
        eps_rel=0.0, check_duality_gap=True, eps_duality_gap_abs=REFERENCE_EPS,
        eps_duality_gap_rel=0.0, max_iter=10_000,
    )  # fmt: skip
    sol = qpsolvers.Solution(problem)
    sol.found = res.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
    sol.x, sol.y = np.array(res.x), np.array(res.y)
    k = 0 if C is None else C.shape[0]
    if problem.G is not None:
        sol.z = np.array([max(sign * res.z[j], 0.0) for j, sign in where])
    if problem.lb is not None:
        sol.z_box = np.array(res.z[k : k + n])
    return sol


def _scale(problem: qpsolvers.Problem) -> float:
    """The size of the problem's data, so that the reference's tolerance is relative."""
    parts = [problem.P, problem.q, problem.A, problem.b]
    return max(1.0, *(float(np.abs(a).max()) for a in parts))


def recording_spec(spec, every: int, sink: list):
    """`spec` with its method class wrapped so that every `every`-th committed step's
    problem is appended to `sink` as (step, StepProblem copy).

    The subclass overrides `solve` only: the loop then runs its `solve` (never an
    inherited kernel), and its constraints and criterion flags are the method's own.
    """
    base = spec.cls

    class Recording(base):  # type: ignore[misc, valid-type]
        def reset(self, n, m):
            super().reset(n, m)
            self._k = 0

        def solve(self, problem, commit=True):
            sol = super().solve(problem, commit)
            if commit:
                if self._k % every == 0:
                    sink.append((self._k, problem_copy(problem)))  # owns its arrays
                self._k += 1
            return sol

    Recording.__name__ = Recording.__qualname__ = f"Recording{base.__name__}"
    return dataclasses.replace(spec, cls=Recording)


def pick_method(plan, label: str | None, where: str):
    """The configured QP method the export runs along (`label`, else the first ``qp:`` row).

    Raises:
        ConfigError: `label` is not one of the config's methods, or the method does not
            solve the whole step QP (bounds, rows and the criterion's cost).
    """
    specs = plan.methods
    if label is None:
        chosen = next((s for s in specs if (s.name or s.label).startswith("qp:")), None)
        if chosen is None:
            cls = get_method_class("qp:proxqp")
            return MethodSpec("qp:proxqp", cls, cls.Settings(), "qp:proxqp")
    else:
        chosen = next((s for s in specs if s.label == label), None)
        if chosen is None:
            labels = ", ".join(s.label for s in specs)
            raise ConfigError(f"{where}: --method", f"not one of the config's methods ({labels})",
                              label)  # fmt: skip
    cls = chosen.cls
    if not (cls.follows_criterion and {"bounds", "rows"} <= set(cls.constraints)):
        raise ConfigError(f"{where}: --method",
                          "the export runs along a method that solves the whole step QP "
                          "(the criterion's cost, the bounds and the torque rows): a qp: "
                          "backend", chosen.label)  # fmt: skip
    return chosen


def export_plan(plan, every: int, label: str | None = None,
                on_problem=None) -> tuple[list[Exported], list[dict]]:  # fmt: skip
    """Rerun each scenario of `plan` along one QP method and collect its step QPs.

    Args:
        plan: A `runner.plan.Plan`.
        every: Keep steps 0, K, 2K, … (K = `every` ≥ 1).
        label: The method's row label (default: see `pick_method`).
        on_problem: Called with each `Exported` as it is made (progress).

    Returns:
        The exported steps, and one dict per scenario (scenario, method, the run's status,
        steps run, steps exported, message: the run's failure and any step left out for
        want of a reference solution).
    """
    spec = pick_method(plan, label, plan.loaded.where)
    exported, runs = [], []
    for sc in plan.loaded.scenarios:
        sink: list = []
        rec = simulate_scenario(plan, sc, recording_spec(spec, every, sink))
        base = safe_component(sc.name)
        skipped: list[str] = []
        for k, p in sink:
            qp = to_qpsolvers(p)
            try:
                sol, how = reference_solution(qp)
            except ValueError as exc:  # a step without a reference is left out, and said
                skipped.append(f"step {k}: {exc}")
                continue
            item = Exported(f"{base}__{k:06d}", sc.name, k, float(p.t), qp, sol, how)
            exported.append(item)
            if on_problem is not None:
                on_problem(item)
        message = "; ".join([m for m in [rec.message] if m] + [f"left out {s}" for s in skipped])
        runs.append({"scenario": sc.name, "method": spec.label, "status": rec.status,
                     "steps": int(rec.steps), "exported": len(sink) - len(skipped),
                     "message": message})  # fmt: skip
    return exported, runs


#: The columns of ``manifest.csv`` (`manifest_row`'s keys), written also when no problem was
#: exported (every run failed before its first step), so the file always has its header.
MANIFEST_COLUMNS = (
    "problem", "scenario", "step", "t_s", "n", "m", "bounds", "rows", "active_bounds",
    "active_rows", "reference", "cost", "primal_residual", "dual_residual", "duality_gap",
)  # fmt: skip


def manifest_row(e: Exported) -> dict:
    """One line of ``manifest.csv``: the problem, where it came from, its reference."""
    qp, sol = e.problem, e.solution
    active_box = 0 if qp.lb is None else int(np.count_nonzero(sol.z_box))
    active_rows = 0 if qp.G is None else int(np.count_nonzero(sol.z))
    primal, dual, gap = residuals(sol)
    return {
        "problem": e.name, "scenario": e.scenario, "step": e.step, "t_s": e.t,
        "n": qp.q.size, "m": qp.A.shape[0], "bounds": qp.lb is not None,
        "rows": 0 if qp.G is None else qp.G.shape[0], "active_bounds": active_box,
        "active_rows": active_rows, "reference": e.reference, "cost": _cost(qp, sol.x),
        "primal_residual": primal, "dual_residual": dual, "duality_gap": gap,
    }  # fmt: skip


def _npz(**arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _problem_bytes(problem: qpsolvers.Problem) -> bytes:
    buffer = io.BytesIO()
    problem.save(buffer)  # Problem.save's own format (its load reads it back)
    return buffer.getvalue()


def write_export(stage: Path, exported: list[Exported], runs: list[dict], config: dict,
                 meta: dict) -> None:  # fmt: skip
    """Write the test set into `stage` (a staging directory; every file atomically)."""
    problems, reference = stage / "problems", stage / "reference"
    problems.mkdir()
    reference.mkdir()
    for e in exported:
        name = f"{e.name}.npz"
        atomic_write_bytes(inside(problems, name), _problem_bytes(e.problem))
        s = e.solution
        none = np.zeros(0)
        atomic_write_bytes(
            inside(reference, name),
            _npz(x=s.x, y=s.y if s.y is not None else none, z=s.z if s.z is not None else none,
                 z_box=s.z_box if s.z_box is not None else none,
                 cost=np.array(_cost(e.problem, s.x))),
        )  # fmt: skip
    rows = [manifest_row(e) for e in exported]
    # The declared columns only give an empty manifest its header (never drop a key).
    manifest = pd.DataFrame(rows) if rows else pd.DataFrame(columns=list(MANIFEST_COLUMNS))
    write_csv(stage / "manifest.csv", manifest)
    write_csv(stage / "runs.csv", pd.DataFrame(runs))
    atomic_write_text(stage / TEST_SET_MODULE, TEST_SET_SOURCE)
    atomic_write_text(stage / "config.toml", tomli_w.dumps(config))
    atomic_write_text(stage / "metadata.json", json.dumps(meta, indent=2) + "\n")


def export_metadata(digest: str, every: int, method: str, count: int) -> dict:
    """``metadata.json`` of an export (`provenance.metadata` and what was exported)."""
    return metadata(digest, {"export": {"every": every, "method": method, "problems": count}})


def load_reference(folder: Path, name: str) -> dict[str, np.ndarray]:
    """The reference solution of problem `name` of an exported folder (x, y, z, z_box, cost)."""
    with np.load(inside(Path(folder) / "reference", f"{name}.npz"), allow_pickle=False) as f:
        return {k: f[k] for k in f.files}
