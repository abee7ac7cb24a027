"""Every method against the KKT conditions of (9) and against each other."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
from conftest import random_state
from torqueopt_cli.methods import METHODS, StepProblem
from torqueopt_cli.methods.null_space import NullSpace
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.methods.qp import NATIVE

from torqueopt_cli.config import JointLimitsConfig
from torqueopt_cli.limits import acceleration_bounds

QP_METHODS = [name for name in METHODS if name.startswith("qp:")]
#: Agreement with proxqp on bounded problems: interior-point and ADMM backends
#: stop at their (tight) tolerances, active-set backends are exact.
AGREEMENT = {"qp:osqp": 1e-5, "qp:highs": 1e-5, "qp:clarabel": 1e-6, "qp:piqp": 1e-5}


def make(name):
    cls = METHODS[name]
    method = cls(cls.Settings())
    method.reset(6, 3)
    return method


def problems(puma, count, bounded, seed=0, tight=False):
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
    return qpsolvers.solve_qp(
        p.inertia, p.bias, A=p.jacobian, b=p.rdd, lb=p.lower, ub=p.upper,
        solver="proxqp", eps_abs=1e-12, eps_rel=0.0,
    )  # fmt: skip


def reference(p: StepProblem) -> np.ndarray:
    x = _solve_reference(p)
    assert x is not None
    return x


def kkt_residual(p: StepProblem, qdd: np.ndarray) -> float:
    """Residual of the KKT conditions of (9), with multipliers recovered by least squares."""
    grad = p.inertia @ qdd + p.bias  # = Jᵀλ + ν, ν ≥ 0 at upper, ≤ 0 at lower bounds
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
        # Hθ̈ + b = Jᵀλ + ν_lower − ν_upper with ν ≥ 0: ν ≥ 0 at a lower bound, ≤ 0 at an upper.
        sign = np.where(qdd[active] >= p.upper[active] - 1e-7, -1.0, 1.0)
        dual = max(0.0, (-(sign * nu)).max())
    primal = np.abs(p.jacobian @ qdd - p.rdd).max()
    if p.lower is not None:
        primal = max(primal, (p.lower - qdd).max(), (qdd - p.upper).max())
    return max(stationarity, dual, primal)


@pytest.mark.parametrize("name", [n for n in METHODS if not METHODS[n].stateful])
def test_equality_holds(puma, name):
    method = make(name)
    for p in problems(puma, 10, bounded=METHODS[name].uses_bounds):
        qdd = method.solve(p).qdd
        np.testing.assert_allclose(p.jacobian @ qdd, p.rdd, atol=1e-7)


@pytest.mark.parametrize("name", QP_METHODS)
@pytest.mark.parametrize("tight", [False, True])
def test_qp_variants_satisfy_kkt_and_agree_with_proxqp(puma, name, tight):
    method = make(name)
    tol = AGREEMENT.get(name, 1e-8)
    for p in problems(puma, 20, bounded=True, seed=1, tight=tight):
        qdd = method.solve(p).qdd
        np.testing.assert_allclose(qdd, reference(p), atol=tol)
        assert kkt_residual(p, qdd) < max(tol, 1e-7) * 10


def test_tight_problems_have_active_bounds(puma):
    active = 0
    probs = problems(puma, 20, bounded=True, seed=1, tight=True)
    assert len(probs) >= 10
    for p in probs:
        x = reference(p)
        active += int(((x <= p.lower + 1e-9) | (x >= p.upper - 1e-9)).sum())
    assert active > 5  # the agreement test above does exercise the bounds


def test_pseudoinverse_is_the_unbounded_qp(puma):
    pinv = make("pseudoinverse")
    for p in problems(puma, 20, bounded=False, seed=2):
        np.testing.assert_allclose(pinv.solve(p).qdd, reference(p), atol=1e-8)
        assert kkt_residual(p, pinv.solve(p).qdd) < 1e-9


def test_null_space_minimises_torque_norm(puma):
    """Optimality of min ‖τ‖²: H(Hθ̈ + b) ⟂ null(J); Hollerbach–Suh form = closed form."""
    ns = NullSpace(NullSpace.Settings())
    ns.reset(6, 3)
    literal = NullSpace(NullSpace.Settings(formula="projection"))
    literal.reset(6, 3)
    for p in problems(puma, 20, bounded=False, seed=3):
        qdd = ns.solve(p).qdd
        np.testing.assert_allclose(literal.solve(p).qdd, qdd, atol=1e-8)
        H, b, J = p.inertia, p.bias, p.jacobian
        N = np.eye(6) - np.linalg.pinv(J) @ J
        np.testing.assert_allclose(N @ (H @ (H @ qdd + b)), 0.0, atol=1e-8)
        Hi = np.linalg.inv(H)
        Hi2 = Hi @ Hi
        closed = Hi2 @ J.T @ np.linalg.solve(J @ Hi2 @ J.T, p.rdd + J @ Hi @ b) - Hi @ b
        np.testing.assert_allclose(qdd, closed, atol=1e-8)


@pytest.mark.parametrize("formula", ["closed_form", "projection"])
def test_null_space_torque_weights(puma, formula):
    ranges = [97.6, 186.4, 89.4, 24.2, 20.1, 21.3]
    ns = NullSpace(NullSpace.Settings(torque_ranges=ranges, formula=formula))
    ns.reset(6, 3)
    W = np.diag(1.0 / np.array(ranges))
    for p in problems(puma, 5, bounded=False, seed=4):
        qdd = ns.solve(p).qdd
        np.testing.assert_allclose(p.jacobian @ qdd, p.rdd, atol=1e-9)
        # Optimality of min ‖W(Hθ̈ + b)‖²: the gradient (WH)ᵀW(Hθ̈ + b) is ⟂ null(J).
        N = np.eye(6) - np.linalg.pinv(p.jacobian) @ p.jacobian
        grad = (W @ p.inertia).T @ (W @ (p.inertia @ qdd + p.bias))
        np.testing.assert_allclose(N @ grad, 0.0, atol=1e-10)


def test_pseudoinverse_reports_singular_jacobian(puma):
    from torqueopt_cli.exceptions import StepFailure

    p = problems(puma, 1, bounded=False)[0]
    p.jacobian = np.zeros((3, 6))
    with pytest.raises(StepFailure) as info:
        InertiaWeightedPseudoinverse().solve(p)
    assert info.value.status == "singular"


def test_infeasible_qp_is_reported(puma):
    from torqueopt_cli.exceptions import StepFailure

    p = problems(puma, 1, bounded=True)[0]
    p.lower, p.upper = np.zeros(6), np.zeros(6)  # θ̈ = 0 cannot give r̈_d ≠ 0
    for name in QP_METHODS:
        with pytest.raises(StepFailure) as info:
            make(name).solve(p)
        assert info.value.status in ("infeasible", "error"), name


def test_feasibility_check_tells_infeasible_from_backend_failure(puma):
    from torqueopt_cli.methods.qp import constraints_feasible

    p = problems(puma, 1, bounded=True)[0]
    assert constraints_feasible(p)
    p.lower, p.upper = np.zeros(6), np.zeros(6)
    assert not constraints_feasible(p)


@pytest.mark.parametrize("backend", sorted(set(NATIVE) & {m[3:] for m in QP_METHODS}))
def test_native_path_agrees_with_qpsolvers_path(puma, backend):
    cls = METHODS[f"qp:{backend}"]
    native, generic = cls(cls.Settings()), cls(cls.Settings(api="qpsolvers"))
    native.reset(6, 3)
    generic.reset(6, 3)
    for p in problems(puma, 20, bounded=True, seed=7, tight=True):
        np.testing.assert_allclose(native.solve(p).qdd, generic.solve(p).qdd, atol=1e-8)


def test_third_party_methods_register_through_entry_points(monkeypatch):
    import importlib.metadata

    from torqueopt_cli import methods as registry

    class External(InertiaWeightedPseudoinverse):
        name = "external_pinv"

    ep = importlib.metadata.EntryPoint("ext", "x:y", "torqueopt.methods")
    monkeypatch.setattr(ep.__class__, "load", lambda self: External)
    monkeypatch.setattr(
        importlib.metadata, "entry_points", lambda group=None: [ep] if group else []
    )
    monkeypatch.delitem(registry.METHODS, "external_pinv", raising=False)
    registry._load_entry_points()
    try:
        assert registry.get_method_class("external_pinv") is External
    finally:
        registry.METHODS.pop("external_pinv", None)


def test_simulation_bounds_are_the_formula_of_the_spec(puma):
    """The ξ± recorded by a run equal μ(ηθ± − θ) evaluated on its own θ (SPEC §1)."""
    from torqueopt_cli.config import FeedbackConfig
    from torqueopt_cli.simulation import simulate
    from torqueopt_cli.trajectories import Line

    limits = JointLimitsConfig(mu=20.0, eta=0.9)
    rec = simulate(
        puma, Line(puma.tip_position(np.zeros(6)), 0.5, "sin2", 0.05), make("qp:daqp"),
        dt=0.01, duration=0.5, q0=np.zeros(6), qd0=np.zeros(6), limits=limits,
        feedback=FeedbackConfig(),
    )  # fmt: skip
    np.testing.assert_allclose(rec.lower, 20.0 * (0.9 * puma.lower - rec.q), rtol=1e-15)
    np.testing.assert_allclose(rec.upper, 20.0 * (0.9 * puma.upper - rec.q), rtol=1e-15)
    assert np.all(rec.qdd >= rec.lower - 1e-9) and np.all(rec.qdd <= rec.upper + 1e-9)


@pytest.mark.skipif("qp:highs" not in QP_METHODS, reason="highspy not installed")
@pytest.mark.parametrize("api", ["native", "qpsolvers"])
def test_highs_prints_nothing_on_stdout(puma, capfd, api):
    import subprocess
    import sys

    # A fresh process: HiGHS prints its banner only for the first Highs object of a process.
    code = (
        "from torqueopt_cli.methods import METHODS, StepProblem; import numpy as np;"
        f"m = METHODS['qp:highs'](METHODS['qp:highs'].Settings(api='{api}')); m.reset(6, 3);"
        "p = StepProblem(np.eye(6), np.ones(6), np.eye(3, 6), np.ones(3), -9 * np.ones(6),"
        " 9 * np.ones(6)); print(round(float(m.solve(p).qdd[0]), 6), end='')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout == "1.0"  # the solution, and nothing else
