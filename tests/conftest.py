"""Shared fixtures: the PUMA 560 and random states within its limits."""

from __future__ import annotations

# isort: off
import torqueopt_cli  # noqa: F401 (first: it has proxsuite load its portable build)

# isort: on
import numpy as np
import pytest
import qpsolvers

from torqueopt_cli import methods as registry
from torqueopt_cli.core.config import JointLimitsConfig
from torqueopt_cli.core.limits import acceleration_bounds
from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.methods import METHODS, StepProblem


@pytest.fixture(scope="session")
def puma():
    return load_robot("puma560")


#: A run long enough to be stopped part-way (2 scenarios × 2 methods, 200 steps each).
LONG = """
name = "long"
[simulation]
dt = 1e-3
duration = 0.2
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.3 }
[[scenarios]]
name = "circle"
trajectory = { kind = "circle", radius = 0.1 }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "qp:daqp"
"""

#: The smallest useful config (one short line, one method): tests derive theirs from it.
TINY = {
    "name": "tiny",
    "simulation": {"dt": 0.05, "duration": 0.1},
    "scenarios": [{"name": "line", "trajectory": {"kind": "line", "length": 0.01}}],
    "methods": [{"name": "pseudoinverse"}],
}


def tiny(**changes) -> dict:
    """A deep copy of `TINY` with top-level tables replaced (None: removed)."""
    import copy

    data = copy.deepcopy(TINY)
    data.update(changes)
    return {k: v for k, v in data.items() if v is not None}


def one_error_line(result, *fragments) -> str:
    """The single `error: …` line of a refused command (exit 2, no traceback, not an
    internal error), holding every fragment."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and "internal error" not in lines[0], lines[0]
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def random_state(robot, rng, speed=1.0):
    q = rng.uniform(0.9 * robot.lower, 0.9 * robot.upper)
    qd = rng.uniform(-speed, speed, robot.n)
    return q, qd


# Step problems of the PUMA 560 at random states, their reference solutions and the KKT
# residual of (9) (tests of the methods and of the QP backends).
QP_METHODS = [name for name in METHODS if name.startswith("qp:")]


def make_method(name):
    cls = METHODS[name]
    method = cls(cls.Settings())
    method.reset(6, 3)
    return method


def step_problems(puma, count, bounded, seed=0, tight=False):
    rng = np.random.default_rng(seed)
    out = []
    limits = JointLimitsConfig(mu=20.0, eta=0.9)
    for _ in range(count):
        q, qd = random_state(puma, rng)
        t = puma.terms(q, qd)
        rdd = rng.normal(scale=0.5, size=3)
        lo = hi = None
        if bounded:
            lo, hi = acceleration_bounds(q, puma.lower, puma.upper, limits)
            if tight:  # bounds that bind: a box around 0 narrower than the free optimum
                lo, hi = np.maximum(lo, -2.0), np.minimum(hi, 2.0)
        p = StepProblem(t.inertia, t.bias, t.jacobian, rdd, lo, hi)
        if tight and _solve_reference(p) is None:
            continue  # the box made this one infeasible: not a test of agreement
        out.append(p)
    return out


def _solve_reference(p: StepProblem) -> np.ndarray | None:
    if p.has_rows:
        # proxqp's own API with the rows two-sided: through qpsolvers (G, h: each row twice,
        # once per side) it can call a feasible problem infeasible. The duality-gap test
        # keeps it from stopping with θ̈ a little inside an active bound.
        from proxsuite import proxqp

        from torqueopt_cli.methods.qp.rows import row_bounds

        box = {} if p.lower is None else {"l_box": p.lower, "u_box": p.upper}
        res = proxqp.dense.solve(
            p.W, p.c, p.jacobian, p.rdd, p.rows, *row_bounds(p), **box,
            eps_abs=1e-12, eps_rel=0.0, check_duality_gap=True, eps_duality_gap_abs=1e-12,
            eps_duality_gap_rel=0.0,
        )  # fmt: skip
        return res.x if res.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED else None
    return qpsolvers.solve_qp(
        p.W, p.c, A=p.jacobian, b=p.rdd, lb=p.lower, ub=p.upper,
        solver="proxqp", eps_abs=1e-12, eps_rel=0.0,
    )  # fmt: skip


def reference(p: StepProblem) -> np.ndarray:
    x = _solve_reference(p)
    assert x is not None
    return x


def kkt_residual(p: StepProblem, qdd: np.ndarray) -> float:
    """Residual of the KKT conditions of (9) with the problem's cost ½θ̈ᵀWθ̈ + cᵀθ̈ (W = H,
    c = b: the paper's), with multipliers recovered by least squares."""
    grad = p.W @ qdd + p.c  # = Jᵀλ + ν, ν ≥ 0 at upper, ≤ 0 at lower bounds
    n = p.n
    if p.lower is None:
        active = np.zeros(n, bool)
    else:
        active = (qdd <= p.lower + 1e-7) | (qdd >= p.upper - 1e-7)
    A = np.hstack([p.jacobian.T, np.eye(n)[:, active]])
    mult, *_ = np.linalg.lstsq(A, grad, rcond=None)
    stationarity = np.abs(A @ mult - grad).max()
    nu = mult[p.m :]
    dual = 0.0
    if active.any():
        # Wθ̈ + c = Jᵀλ + ν_lower − ν_upper with ν ≥ 0: ν ≥ 0 at a lower bound, ≤ 0 at an upper.
        sign = np.where(qdd[active] >= p.upper[active] - 1e-7, -1.0, 1.0)
        dual = max(0.0, (-(sign * nu)).max())
    primal = np.abs(p.jacobian @ qdd - p.rdd).max()
    if p.lower is not None:
        primal = max(primal, (p.lower - qdd).max(), (qdd - p.upper).max())
    return max(stationarity, dual, primal)


def torque_problems(puma, count, seed=0, tight=False, fraction=0.6, margin=0.5, one_sided=False):
    """Bounded step problems with joint-torque rows τ⁻ ≤ Hθ̈ + b ≤ τ⁺ that bind.

    The rows are H with bounds τ± − b, the torque interval [τ⁻, τ⁺] centred on b (the
    torque at θ̈ = 0) with half-width `fraction`·|τ − b| + `margin` per joint, τ that of
    the solution without rows: so the rows cut into the free optimum. (An interval
    around 0 of `fraction`·|τ| is infeasible with the PUMA's gravity torques: θ̈ would have
    to go far outside its box.) The margin keeps the intervals from nearly closing, where
    the interior-point backends lose digits and HiGHS's QP solver can cycle. Problems
    whose rows make them infeasible are dropped (`constraints_feasible`).

    Args:
        fraction: Half-width of the torque interval relative to |τ − b|.
        margin: Added half-width in [N·m].
        one_sided: Free one side of every other row (alternately τ⁻ = −∞, τ⁺ = +∞).
    """
    from torqueopt_cli.methods.qp import constraints_feasible

    out = []
    for p in step_problems(puma, count, bounded=True, seed=seed, tight=tight):
        half = fraction * np.abs(p.inertia @ reference(p)) + margin
        p.rows, p.rows_lower, p.rows_upper = p.inertia.copy(), -half, half.copy()
        if one_sided:
            p.rows_lower[0::4] = -np.inf
            p.rows_upper[2::4] = np.inf
        if constraints_feasible(p) and _solve_reference(p) is not None:
            out.append(p)
    return out


def active_rows(p: StepProblem, qdd: np.ndarray, tol: float = 1e-7) -> int:
    """How many of the rows' sides hold with equality (within `tol`) at θ̈."""
    a = p.rows @ qdd
    return int(((a <= p.rows_lower + tol) | (a >= p.rows_upper - tol)).sum())


def kkt_residual_rows(p: StepProblem, qdd: np.ndarray, active_tol: float = 1e-7) -> float:
    """Residual of the KKT conditions of (9) with its bounds and general rows.

    Every inequality is taken as gᵀθ̈ ≤ h (θ̈ ≤ ξ⁺: g = e_i; ξ⁻ ≤ θ̈: g = −e_i; a row's upper
    side: g = a, its lower side: g = −a); those holding within `active_tol` form the active
    set G_act. Stationarity Hθ̈ + b = Jᵀλ − G_actᵀμ with μ ≥ 0 is solved by NNLS (λ = λ⁺ − λ⁻),
    so dual feasibility and complementarity hold by construction and the residual is
    max(stationarity, primal infeasibility). Counting a nearly active side as active is
    harmless (its μ comes out 0).
    """
    from scipy.optimize import nnls

    n = p.n
    normals, slacks = [], []
    if p.lower is not None:
        normals += [np.eye(n), -np.eye(n)]
        slacks += [p.upper - qdd, qdd - p.lower]
    if p.has_rows:
        a = p.rows @ qdd
        up, lo = np.isfinite(p.rows_upper), np.isfinite(p.rows_lower)
        normals += [p.rows[up], -p.rows[lo]]
        slacks += [p.rows_upper[up] - a[up], a[lo] - p.rows_lower[lo]]
    G = np.vstack(normals) if normals else np.zeros((0, n))
    slack = np.concatenate(slacks) if slacks else np.zeros(0)
    active = slack <= active_tol
    grad = p.W @ qdd + p.c  # the problem's cost (W = H, c = b: the paper's)
    columns = np.hstack([p.jacobian.T, -p.jacobian.T, -G[active].T])
    _, stationarity = nnls(columns, grad)
    primal = np.abs(p.jacobian @ qdd - p.rdd).max()
    if slack.size:
        primal = max(primal, -slack.min())
    return max(stationarity, primal)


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
        target: ``module:attribute`` (e.g. ``torqueopt_cli.runner.execute:write_csv``) to pause at.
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


@pytest.fixture
def clean_registry():
    """The method registry restored in place after each test (registrations are global)."""
    saved = (dict(registry.METHODS), dict(registry.RUNTIME_METHODS), list(registry.PLUGIN_NOTES),
             dict(registry.PLUGIN_SOURCES), dict(registry.PLUGIN_ORIGINS))  # fmt: skip
    yield
    for live, old in zip(
        (registry.METHODS, registry.RUNTIME_METHODS, registry.PLUGIN_NOTES,
         registry.PLUGIN_SOURCES, registry.PLUGIN_ORIGINS), saved, strict=True,
    ):  # fmt: skip
        live.clear()
        live.extend(old) if isinstance(live, list) else live.update(old)
