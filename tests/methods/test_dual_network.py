"""The dual neural network (12): equilibrium = optimum of (9), exact integration, failures."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import qpsolvers
from pydantic import ValidationError
from scipy.integrate import solve_ivp
from scipy.optimize import linprog

from torqueopt_cli.api import simulate_one
from torqueopt_cli.exceptions import ConfigError, StepFailure
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.base import StepProblem
from torqueopt_cli.methods.dual_network import DualNetworkSettings, DualNeuralNetwork
from torqueopt_cli.methods.dual_network_discrete import (
    DISCRETE_METHODS,
    DiscreteDualNetwork,
    DiscreteDualNetworkSettings,
)
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse

N_JOINTS, M_TASK = 6, 3


def bounds(robot, q, mu=20.0, eta=0.9):
    """Acceleration bounds (8): ξ± = μ(ηθ± − θ)."""
    return mu * (eta * robot.lower - q), mu * (eta * robot.upper - q)


def random_problem(robot, rng, bounded=True, tight=False, dt=0.0):
    q = rng.uniform(0.9 * robot.lower, 0.9 * robot.upper)
    qd = rng.uniform(-1.0, 1.0, robot.n)
    t = robot.terms(q, qd)
    rdd = rng.normal(scale=0.5, size=3)
    lo = hi = None
    if bounded:
        lo, hi = bounds(robot, q)
        if tight:  # a box narrower than the free optimum: bounds become active
            lo, hi = np.maximum(lo, -2.0), np.minimum(hi, 2.0)
    return StepProblem(t.inertia, t.bias, t.jacobian, rdd, lo, hi, 0.0, dt)


def proxqp(p: StepProblem):
    return qpsolvers.solve_qp(
        p.inertia, p.bias, A=p.jacobian, b=p.rdd, lb=p.lower, ub=p.upper,
        solver="proxqp", eps_abs=1e-12, eps_rel=0.0,
    )  # fmt: skip


def feasible_problems(robot, count, seed, bounded=True, tight=False, dt=0.0):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        p = random_problem(robot, rng, bounded, tight, dt)
        x = proxqp(p)
        if x is not None:
            out.append((p, x))
    return out


def with_rows(p: StepProblem, rows, lo, hi) -> StepProblem:
    return replace(p, rows=rows, rows_lower=lo, rows_upper=hi)


def row_feasible(p: StepProblem) -> bool:
    """Whether Jθ̈ = r̈_d, ξ⁻ ≤ θ̈ ≤ ξ⁺, rows_lower ≤ Rθ̈ ≤ rows_upper has a point (an LP)."""
    R, lo, hi = p.rows, p.rows_lower, p.rows_upper
    up, dn = np.isfinite(hi), np.isfinite(lo)
    G = np.vstack([R[up], -R[dn]])
    h = np.concatenate([hi[up], -lo[dn]])
    lp = linprog(np.zeros(p.n), A_ub=G, b_ub=h, A_eq=p.jacobian, b_eq=p.rdd,
                 bounds=list(zip(p.lower, p.upper, strict=True)), method="highs")  # fmt: skip
    return lp.status == 0


def proxqp_rows(p: StepProblem):
    """The optimum with the rows, as G θ̈ ≤ h (the finite sides of the two-sided rows)."""
    R, lo, hi = p.rows, p.rows_lower, p.rows_upper
    up, dn = np.isfinite(hi), np.isfinite(lo)
    return qpsolvers.solve_qp(
        p.inertia, p.bias, G=np.vstack([R[up], -R[dn]]), h=np.concatenate([hi[up], -lo[dn]]),
        A=p.jacobian, b=p.rdd, lb=p.lower, ub=p.upper, solver="proxqp", eps_abs=1e-12,
        eps_rel=0.0,
    )  # fmt: skip


def torque_problems(robot, count, seed, one_sided=False, dt=0.0):
    """Bounded step problems with torque rows τ⁻ ≤ Hθ̈ + b ≤ τ⁺ (R = H, bounds τ± − b).

    In a random order, each row is tightened to τmax = 0.6·|τ| (+ 2 % of max |τ|) of the
    optimum without rows when an LP finds the rows still feasible (all six at once are
    not: the optimum already has the least torque), the rest then to 0.8·|τ|, 0.95·|τ|,
    else left at 1.5·|τ| + 1; with
    `one_sided`, every other row has only the side its τ is on (the other ±∞).
    """
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        p = random_problem(robot, rng, dt=dt)
        x0 = proxqp(p)
        if x0 is None:
            continue
        tau = p.inertia @ x0 + p.bias
        tmax = 1.5 * np.abs(tau) + 1.0
        pr = None
        loose = np.ones(p.n, dtype=bool)
        for factor, j in [(f, j) for f in (0.6, 0.8, 0.95) for j in rng.permutation(p.n)]:
            if not loose[j]:
                continue
            trial = tmax.copy()
            trial[j] = factor * abs(tau[j]) + 0.02 * np.abs(tau).max()
            lo, hi = -trial - p.bias, trial - p.bias
            if one_sided:
                side = tau[::2] > 0
                lo[::2] = np.where(side, -np.inf, lo[::2])
                hi[::2] = np.where(side, hi[::2], np.inf)
            cand = with_rows(p, p.inertia.copy(), lo, hi)
            if row_feasible(cand):
                tmax, pr, loose[j] = trial, cand, False
        if pr is None:
            continue
        x = proxqp_rows(pr)
        if x is not None:
            out.append((pr, x))
    return out


def network(**kw) -> DualNeuralNetwork:
    # These tests follow the flow from u0 (the cold start) unless they say warm_start=True.
    kw.setdefault("warm_start", False)
    net = DualNeuralNetwork(DualNetworkSettings(**kw))
    net.reset(N_JOINTS, M_TASK)
    return net


def converged(p: StepProblem, duration: float = 1.0, **kw):
    """Run the network on a fixed problem for 1 s (= 10⁶ c at c = 1e-6) from u0 = 0."""
    net = network(**kw)
    net.solve(replace(p, t=0.0, dt=0.0))
    return net.solve(replace(p, t=0.0, dt=duration))


def reference_flow(p: StepProblem, u0, tau_end: float):
    """Fine reference: LSODA on the piecewise-linear ODE du/dτ = P(y − u) − y (τ = t/c)."""
    H, b, J = p.inertia, p.bias, p.jacobian
    JE = np.vstack([J, np.eye(N_JOINTS)])
    Hi = np.linalg.inv(H)
    A, q = JE @ Hi @ JE.T, JE @ Hi @ b
    inf = np.full(N_JOINTS, np.inf)
    lo = np.concatenate([p.rdd, -inf if p.lower is None else p.lower])
    hi = np.concatenate([p.rdd, inf if p.upper is None else p.upper])

    def rhs(_, u):
        y = A @ u - q
        return np.clip(y - u, lo, hi) - y

    sol = solve_ivp(rhs, (0.0, tau_end), np.asarray(u0, float), method="LSODA",
                    rtol=1e-12, atol=1e-13)  # fmt: skip
    assert sol.success
    return sol.y[:, -1]


def h_norm(H, v):
    return float(np.sqrt(v @ H @ v))


# ----------------------------------------------------------------------------- registry / API


def test_registered_and_contract():
    assert METHODS["dual_network"] is DualNeuralNetwork
    assert DiscreteDualNetwork in DISCRETE_METHODS
    assert METHODS[DiscreteDualNetwork.name] is DiscreteDualNetwork
    assert DualNeuralNetwork.stateful and DualNeuralNetwork.uses_bounds
    net = DualNeuralNetwork()
    assert net.state_size(6, 3) == 9
    with pytest.raises(ValidationError):
        DualNetworkSettings(c=0.0)
    with pytest.raises(ValidationError):
        DualNetworkSettings(c=float("inf"))
    with pytest.raises(ValidationError):
        DualNetworkSettings(unknown=1)
    with pytest.raises(ConfigError) as info:
        DualNeuralNetwork(DualNetworkSettings(u0=[0.0] * 5)).reset(6, 3)
    assert info.value.where == "methods.dual_network.u0"


# ----------------------------------------------------------------------------- equilibrium


@pytest.mark.parametrize("tight", [False, True])
def test_equilibrium_is_the_qp_optimum(puma, tight):
    active = 0
    for p, x in feasible_problems(puma, 12, seed=10 + tight, tight=tight):
        sol = converged(p)
        np.testing.assert_allclose(sol.qdd, x, atol=1e-8)
        assert sol.residual < 1e-9
        assert len(sol.state) == 9 and sol.iterations >= 1
        active += int(((x <= p.lower + 1e-9) | (x >= p.upper - 1e-9)).sum())
    if tight:
        assert active >= 5  # the bounds are exercised


def test_unbounded_equilibrium_is_the_pseudoinverse(puma):
    pinv = InertiaWeightedPseudoinverse()
    for p, x in feasible_problems(puma, 10, seed=20, bounded=False):
        sol = converged(p)
        np.testing.assert_allclose(sol.qdd, pinv.solve(p).qdd, atol=1e-8)
        np.testing.assert_allclose(sol.qdd, x, atol=1e-8)
        # joint neurons (infinite bounds) have decayed: c·u̇ = −u
        np.testing.assert_allclose(sol.state[3:], 0.0, atol=1e-12)


def test_kkt_conditions_at_equilibrium(puma):
    tol = 1e-8
    for p, _ in feasible_problems(puma, 12, seed=30, tight=True):
        sol = converged(p)
        u, qdd = sol.state, sol.qdd
        H, b, J = p.inertia, p.bias, p.jacobian
        JE = np.vstack([J, np.eye(6)])
        # stationarity: Hθ̈ + b − J_Eᵀu = 0
        np.testing.assert_allclose(H @ qdd + b - JE.T @ u, 0.0, atol=1e-9)
        # primal feasibility
        np.testing.assert_allclose(J @ qdd, p.rdd, atol=tol)
        assert np.all(qdd >= p.lower - tol) and np.all(qdd <= p.upper + tol)
        # dual signs and complementarity on the bound rows (u ≥ 0 at ξ⁻, ≤ 0 at ξ⁺, 0 inside)
        nu = u[3:]
        at_lo = qdd <= p.lower + 1e-7
        at_hi = qdd >= p.upper - 1e-7
        inside = ~(at_lo | at_hi)
        assert np.all(nu[at_lo] >= -tol)
        assert np.all(nu[at_hi] <= tol)
        np.testing.assert_allclose(nu[inside], 0.0, atol=tol)
        np.testing.assert_allclose(nu * np.minimum(qdd - p.lower, p.upper - qdd), 0.0, atol=tol)


# ----------------------------------------------------------------------------- general rows


def stacked(p: StepProblem):
    """J_E = [J; I; R] and the box [lo, hi] of its rows."""
    JE = np.vstack([p.jacobian, np.eye(p.n), p.rows])
    return (
        JE,
        np.concatenate([p.rdd, p.lower, p.rows_lower]),
        np.concatenate([p.rdd, p.upper, p.rows_upper]),
    )


def assert_kkt(p: StepProblem, qdd, u, tol=1e-8):
    """KKT of the step QP with rows: Hθ̈ + b = J_Eᵀu, J_Eθ̈ ∈ Ω, signs, complementarity."""
    JE, lo, hi = stacked(p)
    m = p.m
    np.testing.assert_allclose(p.inertia @ qdd + p.bias - JE.T @ u, 0.0, atol=1e-9)
    y = JE @ qdd
    np.testing.assert_allclose(y[:m], p.rdd, atol=tol)
    assert np.all(y[m:] >= lo[m:] - tol) and np.all(y[m:] <= hi[m:] + tol)
    scale = 1.0 + np.abs(y[m:]).max()
    at_lo = y[m:] <= lo[m:] + 1e-7 * scale
    at_hi = y[m:] >= hi[m:] - 1e-7 * scale
    nu = u[m:]
    assert np.all(nu[at_lo] >= -tol) and np.all(nu[at_hi] <= tol)
    np.testing.assert_allclose(nu[~(at_lo | at_hi)], 0.0, atol=tol)
    return int(at_lo[p.n :].sum() + at_hi[p.n :].sum())  # active rows


@pytest.mark.parametrize("one_sided", [False, True])
def test_equilibrium_with_torque_rows_is_the_qp_optimum(puma, one_sided):
    """R = H, τmax = 0.6·|τ| of the optimum without rows: the equilibrium is proxqp's optimum
    with the rows as G θ̈ ≤ h, and u its multipliers (KKT); one-sided rows (±∞) too."""
    active = 0
    net = network()
    for p, x in torque_problems(puma, 10, seed=200 + one_sided, one_sided=one_sided):
        u = net.equilibrium(p)
        assert u.shape == (M_TASK + 2 * N_JOINTS,)
        JE = stacked(p)[0]
        qdd = np.linalg.solve(p.inertia, JE.T @ u - p.bias)
        np.testing.assert_allclose(qdd, x, atol=1e-8)
        active += assert_kkt(p, qdd, u)
        # The flow from u0 = 0 for 100 s = 10⁸ c: a task row, a joint bound and a torque row
        # saturated together can be nearly dependent (λ_min(A_SS) ~ 5e-6 in one problem: a
        # time constant of 2·10⁵ c), the network's own slow mode.
        sol = converged(p, duration=100.0)
        np.testing.assert_allclose(sol.qdd, x, atol=1e-8)
        assert sol.residual < 1e-9 and sol.state.shape == (M_TASK + N_JOINTS,)
        tau = p.inertia @ sol.qdd + p.bias
        assert np.all(tau <= p.rows_upper + p.bias + 1e-8)
        assert np.all(tau >= p.rows_lower + p.bias - 1e-8)
    assert active >= 12  # the rows are exercised (the optimum binds 1–3 of 6 per problem)


def test_rows_extend_the_state_and_leave_the_recorded_state(puma):
    """With p rows the network has m + n + p neurons; the solution's state stays u[:m + n],
    and a run without rows is the run it was (same numbers, same state length)."""
    ((p, x),) = torque_problems(puma, 1, seed=210)
    plain = replace(p, rows=None, rows_lower=None, rows_upper=None)
    net = network(warm_start=True)
    ref = network(warm_start=True).solve(plain)
    got = net.solve(plain)
    np.testing.assert_array_equal(got.qdd, ref.qdd)
    np.testing.assert_array_equal(got.state, ref.state)
    assert net._u.shape == (9,)
    sol = net.solve(replace(p, dt=1.0))  # rows appear: their neurons start at 0
    assert net._u.shape == (15,) and sol.state.shape == (9,)
    np.testing.assert_allclose(sol.qdd, x, atol=1e-8)
    np.testing.assert_array_equal(sol.state, net._u[:9])
    net.solve(replace(plain, dt=1.0))  # rows gone: their neurons are dropped
    assert net._u.shape == (9,)
    assert DualNeuralNetwork.constraints == {"bounds", "rows"}
    assert DiscreteDualNetwork.constraints == {"bounds", "rows"}
    bad = replace(p, rows_lower=p.rows_lower[:3])
    with pytest.raises(StepFailure) as info:
        network().solve(bad)
    assert info.value.status == "error"
    empty = replace(p, rows_lower=p.rows_upper + 1.0)
    with pytest.raises(StepFailure) as info:
        network().solve(empty)
    assert info.value.status == "no_equilibrium"


def test_warm_start_starts_at_the_optimum(puma):
    for p, x in feasible_problems(puma, 5, seed=40, tight=True):
        net = network(warm_start=True)
        np.testing.assert_allclose(net.solve(p).qdd, x, atol=1e-8)  # p.dt = 0
        u = network().equilibrium(p)
        JE = np.vstack([p.jacobian, np.eye(6)])
        np.testing.assert_allclose(np.linalg.solve(p.inertia, JE.T @ u - p.bias), x, atol=1e-8)


# ----------------------------------------------------------------------------- dynamics


def test_first_call_at_dt0_returns_the_output_of_u0(puma):
    """dt = 0: the network has had no time; θ̈ = H⁻¹(J_Eᵀu0 − b) (free fall for u0 = 0)."""
    p, x = feasible_problems(puma, 1, seed=50, tight=True)[0]
    H, b, J = p.inertia, p.bias, p.jacobian
    sol = network().solve(p)
    np.testing.assert_allclose(sol.qdd, -np.linalg.solve(H, b), atol=1e-12)
    assert sol.iterations == 0
    u0 = np.linspace(-3.0, 3.0, 9)
    sol = network(u0=list(u0)).solve(p)
    np.testing.assert_allclose(sol.qdd, np.linalg.solve(H, np.vstack([J, np.eye(6)]).T @ u0 - b),
                               atol=1e-12)  # fmt: skip
    assert np.abs(sol.qdd - x).max() > 1e-3  # not the optimum


@pytest.mark.parametrize("tight", [False, True])
def test_exact_integration_matches_a_fine_reference(puma, tight):
    """c = 1e-3, dt = 1e-3 (τ = 1): several linear pieces, agreement with LSODA to 1e-9."""
    rng = np.random.default_rng(60 + tight)
    pieces = 0
    for p, _ in feasible_problems(puma, 6, seed=61 + tight, tight=tight, dt=1e-3):
        u0 = rng.normal(scale=5.0, size=9)
        sol = network(c=1e-3, u0=list(u0)).solve(p)
        ref = reference_flow(p, u0, 1.0)
        np.testing.assert_allclose(sol.state, ref, atol=1e-9, rtol=0)
        pieces += sol.iterations
    assert pieces > 6  # pattern switches were located, not just single pieces


def test_unbounded_flow_matches_the_matrix_exponential(puma):
    """Without bounds the flow is linear: compare with expm of the (m+n)×(m+n) system."""
    from scipy.linalg import expm

    p, _ = feasible_problems(puma, 1, seed=65, bounded=False, dt=2e-3)[0]
    u0 = np.linspace(-2.0, 4.0, 9)
    sol = network(c=1e-3, u0=list(u0)).solve(p)
    JE = np.vstack([p.jacobian, np.eye(6)])
    Hi = np.linalg.inv(p.inertia)
    A, q = JE @ Hi @ JE.T, JE @ Hi @ p.bias
    M = np.zeros((9, 9))  # du/dτ = −M u + g: equality rows saturated, joint rows free
    M[:3] = A[:3]
    M[3:, 3:] = np.eye(6)
    g = np.concatenate([p.rdd + q[:3], np.zeros(6)])
    ustar = np.linalg.solve(M, g)
    exact = ustar + expm(-M * 2.0) @ (u0 - ustar)
    np.testing.assert_allclose(sol.state, exact, atol=1e-11)


def test_lag_decreases_monotonically_with_c(puma):
    for bounded, tight, seed in [(False, False, 70), (True, True, 71)]:
        p, x = feasible_problems(puma, 1, seed=seed, bounded=bounded, tight=tight, dt=1e-3)[0]
        errs = []
        for c in [1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7]:
            net = network(c=c)
            net.solve(StepProblem(p.inertia, p.bias, p.jacobian, p.rdd, p.lower, p.upper))
            errs.append(h_norm(p.inertia, net.solve(p).qdd - x))
        assert errs[0] > 0.3 * h_norm(p.inertia, x)  # large c: far from the optimum
        assert all(e1 >= e2 for e1, e2 in zip(errs, errs[1:], strict=False)), errs
        assert errs[-1] < 1e-8


def test_state_carries_over_and_commit_false_does_not(puma):
    p, _ = feasible_problems(puma, 1, seed=80, tight=True, dt=5e-4)[0]
    full = StepProblem(p.inertia, p.bias, p.jacobian, p.rdd, p.lower, p.upper, 0.0, 1e-3)
    zero = StepProblem(p.inertia, p.bias, p.jacobian, p.rdd, p.lower, p.upper, 0.0, 0.0)
    a = network(c=1e-3)
    a.solve(zero)
    committed = a._u.copy()
    s1 = a.solve(p, commit=False)
    s2 = a.solve(p, commit=False)
    np.testing.assert_array_equal(a._u, committed)  # rk4 stages leave the state alone
    np.testing.assert_array_equal(s1.state, s2.state)
    a.solve(p)  # 0.5 ms, committed
    assert np.abs(a._u - committed).max() > 1e-3
    two_halves = a.solve(p).state  # another 0.5 ms from the carried state
    b = network(c=1e-3)
    b.solve(zero)
    one_step = b.solve(full).state
    # flow(dt/2) ∘ flow(dt/2) = flow(dt) for fixed data: the state really carries over
    np.testing.assert_allclose(two_halves, one_step, atol=1e-10)


def test_fast_path_agrees_with_the_general_path(puma, monkeypatch):
    """Along a short closed loop, the settled shortcut and the piecewise march coincide."""

    def run(force_general: bool):
        net = network(warm_start=True, compiled=False)
        if force_general:
            monkeypatch.setattr(net, "_final_if_settled", lambda *a, **k: None)
        q, qd = np.zeros(6), np.zeros(6)
        out = []
        for k in range(60):
            t = puma.terms(q, qd)
            lo, hi = bounds(puma, q)
            rdd = np.array([0.3, -0.2, 0.1]) * np.cos(0.05 * k) - t.jdot_qd
            p = StepProblem(t.inertia, t.bias, t.jacobian, rdd, lo, hi, 1e-3 * k,
                            0.0 if k == 0 else 1e-3)  # fmt: skip
            sol = net.solve(p)
            out.append(sol.state)
            q, qd = q + 1e-3 * qd + 5e-7 * sol.qdd, qd + 1e-3 * sol.qdd
        return np.array(out), net.path_counts

    fast, counts = run(False)
    general, _ = run(True)
    assert counts["settled"] > 30
    np.testing.assert_allclose(fast, general, atol=1e-9)


@pytest.mark.parametrize("case", ["loose", "tight", "rows"])
def test_compiled_step_agrees_with_the_python_path(puma, case):
    """The numba fast path: same states, θ̈, residuals and pieces as the Python path.

    Each problem is solved from its equilibrium after a small change of r̈_d (the usual
    step: the compiled proof applies) and from a far-off state (a transient: the
    compiled path hands over to the march); "rows": with torque rows, r̈_d moved by 1e-3
    (their multipliers are larger and more sensitive: at 0.01 the norm bound of the
    proof holds in none of these problems, at 1e-3 in most).
    """
    if case == "rows":
        problems = torque_problems(puma, 12, seed=92)
    else:
        problems = feasible_problems(puma, 12, seed=90 + (case == "tight"), tight=case == "tight")
    N = problems[0][0].m + problems[0][0].n + (N_JOINTS if case == "rows" else 0)
    paths = {"settled": 0, "eigen": 0}
    compiled_steps = 0
    for dt in (0.0, 1e-6, 1e-4, 1e-3):
        for p, _ in problems:
            moved = replace(p, rdd=p.rdd + (1e-3 if case == "rows" else 0.01), t=0.0, dt=dt)
            for start in ("equilibrium", "far"):
                got = {}
                for compiled in (True, False):
                    net = network(compiled=compiled, c=1e-6, warm_start=start == "equilibrium")
                    if start == "far":
                        net._u = np.linspace(-1.0, 1.0, N)
                    else:
                        net.solve(replace(p, t=0.0, dt=0.0))
                    before = dict(net.path_counts)
                    sol = net.solve(moved)
                    got[compiled] = sol, {k: net.path_counts[k] - before[k] for k in before}
                    got[compiled] += (net._u.copy(),)  # all N neurons (rows: m + n + p)
                    if compiled:
                        compiled_steps += net.compiled_steps
                (a, ca, ua), (b, cb, ub) = got[True], got[False]
                assert ua.shape == ub.shape == (N,)
                scale = 1.0 + np.abs(ub).max()
                np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-10 * scale)
                np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-10 * scale)
                np.testing.assert_allclose(a.qdd, b.qdd, rtol=0, atol=1e-10 * scale)
                assert a.iterations == b.iterations
                assert abs(a.residual - b.residual) <= 1e-10 * scale
                assert ca == cb
                for key in paths:
                    paths[key] += ca[key]
    # Both the compiled proof and the hand-over to the march were exercised.
    assert paths["settled"] > 0 and paths["eigen"] > 0, paths
    assert compiled_steps >= paths["settled"]


def test_formulas_run_the_same_as_python_and_compiled(puma):
    """One source, two executions: `settled_step` as plain Python equals its numba copy.

    From each problem's equilibrium with a moved r̈_d (the settled case) and from a far-off
    state (no proof: FALLBACK), with and without a pattern hint.
    """
    from torqueopt_cli.methods import dual_network_kernel as py
    from torqueopt_cli.methods.compiled import network as jit

    codes = {False: set(), True: set()}
    for bounded, rows in ((True, False), (False, False), (True, True)):
        if rows:
            problems = torque_problems(puma, 6, seed=9)
        else:
            problems = feasible_problems(puma, 6, seed=7 + bounded, bounded=bounded)
        for p, _ in problems:
            N = N_JOINTS + M_TASK + (N_JOINTS if rows else 0)
            R = p.rows if rows else np.empty((0, N_JOINTS))
            rlo = p.rows_lower if rows else np.empty(0)
            rhi = p.rows_upper if rows else np.empty(0)
            u_eq = network(c=1e-6).equilibrium(p)
            assert u_eq.shape == (N,)
            lo = p.lower if bounded else np.zeros(N_JOINTS)
            hi = p.upper if bounded else np.zeros(N_JOINTS)
            for u in (u_eq, np.linspace(-1.0, 1.0, N)):
                for hint, has in ((np.zeros(N, dtype=np.int64), False),
                                  (np.full(N, py.LOW, dtype=np.int64), True)):  # fmt: skip
                    got = []
                    for f in (py, jit):
                        u_out, mode, qdd = np.zeros(N), np.zeros(N, dtype=np.int64), np.zeros(6)
                        code, res, pieces = f.settled_step(
                            p.inertia, p.bias, p.jacobian, R, p.rdd + 0.01, lo, hi, bounded,
                            rlo, rhi, u, hint, has, 1e3, 1e-12, 1e-10, u_out, mode, qdd,
                        )  # fmt: skip
                        got.append((code, res, pieces, u_out, mode, qdd))
                    (ca, ra, pa, ua, ma, qa), (cb, rb, pb, ub, mb, qb) = got
                    codes[rows].add(ca)
                    assert (ca, pa) == (cb, pb)
                    if ca == py.OK:
                        scale = 1.0 + np.abs(ua).max()
                        np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-12 * scale)
                        np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-12 * scale)
                        np.testing.assert_array_equal(ma, mb)
                        assert abs(ra - rb) <= 1e-12 * scale
    assert codes[False] == codes[True] == {py.OK, py.FALLBACK}


def test_compiled_path_in_the_closed_loop():
    """A paper run with bound activations: the compiled run equals the Python run."""
    from torqueopt_cli.core.loading import load_config
    from torqueopt_cli.runner.build import build_trajectory
    from torqueopt_cli.runner.plan import make_plan
    from torqueopt_cli.simulation import simulate

    plan = make_plan(load_config("configs/paper/line_mu200.toml"))
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    recs, counts, compiled_steps = [], [], 0
    for compiled in (True, False):
        net = DualNeuralNetwork(DualNetworkSettings(warm_start=True, compiled=compiled))
        rec = simulate(
            plan.robot, build_trajectory(sc, plan.robot.tip_position(q0)), net,
            dt=2e-3, duration=10.0, q0=q0, qd0=qd0, limits=sc.joint_limits,
            feedback=sc.feedback,
        )  # fmt: skip
        recs.append(rec)
        counts.append(dict(net.path_counts))
        compiled_steps = net.compiled_steps if compiled else compiled_steps
    a, b = recs
    assert a.status == b.status == "ok"
    assert counts[0] == counts[1] and counts[0]["eigen"] > 0  # bound switches: Python path
    assert compiled_steps > 0.9 * len(a.t)  # the rest: compiled
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-7)
    assert a.lower[np.argmin(a.q[:, 3])].min() < 0  # the limit episode is in the run


# ----------------------------------------------------------------------------- failures


def test_infeasible_problem_has_no_equilibrium(puma):
    p, _ = feasible_problems(puma, 1, seed=90)[0]
    p.lower, p.upper = np.zeros(6), np.zeros(6)  # θ̈ = 0 cannot give r̈_d ≠ 0
    p.dt = 1e-3
    net = network()
    with pytest.raises(StepFailure) as info:
        net.solve(p)
    assert info.value.status == "no_equilibrium"
    with pytest.raises(StepFailure) as info:
        network(warm_start=True).solve(p)
    assert info.value.status == "no_equilibrium"


def test_empty_box_and_bad_dt_are_reported(puma):
    p, _ = feasible_problems(puma, 1, seed=91)[0]
    bad = StepProblem(p.inertia, p.bias, p.jacobian, p.rdd, p.upper, p.lower, 0.0, 1e-3)
    with pytest.raises(StepFailure) as info:
        network().solve(bad)
    assert info.value.status == "no_equilibrium"
    p.dt = -1.0
    with pytest.raises(StepFailure) as info:
        network().solve(p)
    assert info.value.status == "error"


# ----------------------------------------------------------------------------- discrete variant


def discrete(**kw) -> DiscreteDualNetwork:
    m = DiscreteDualNetwork(DiscreteDualNetworkSettings(**kw))
    m.reset(N_JOINTS, M_TASK)
    return m


@pytest.mark.parametrize("bounded,tight", [(False, False), (True, True)])
def test_discrete_variant_converges_to_the_optimum(puma, bounded, tight):
    for p, x in feasible_problems(puma, 4, seed=100 + tight, bounded=bounded, tight=tight):
        sol = discrete(tol=1e-14, max_iter=400000).solve(p)
        np.testing.assert_allclose(sol.qdd, x, atol=1e-8)
        assert sol.iterations > 0 and sol.residual < 1e-11


@pytest.mark.parametrize("one_sided", [False, True])
def test_discrete_variant_with_rows_converges_to_the_optimum(puma, one_sided):
    for p, x in torque_problems(puma, 4, seed=120 + one_sided, one_sided=one_sided):
        m = discrete(tol=1e-14, max_iter=2000000)
        sol = m.solve(p)
        np.testing.assert_allclose(sol.qdd, x, atol=1e-8)
        assert sol.iterations > 0 and sol.residual < 1e-10
        assert sol.state.shape == (M_TASK + N_JOINTS,) and m._u.shape == (M_TASK + 2 * N_JOINTS,)
        np.testing.assert_allclose(
            m._u, network().equilibrium(p), atol=1e-6 * (1 + abs(m._u).max())
        )


def test_discrete_variant_warm_start_and_failure(puma):
    (p, x), (p2, x2) = feasible_problems(puma, 2, seed=110, tight=True)
    m = discrete()
    cold = m.solve(p).iterations
    again = m.solve(p)  # warm-started from its own converged state
    assert again.iterations < cold
    np.testing.assert_allclose(again.qdd, x, atol=1e-6)
    p.lower, p.upper = np.zeros(6), np.zeros(6)
    with pytest.raises(StepFailure) as info:
        discrete(max_iter=2000).solve(p)
    assert info.value.status in ("infeasible", "diverged")  # a box θ̈ = 0 against Jθ̈ = r̈


def test_line_task_error_falls_with_c_to_the_integration_floor():
    """The paper's convergence claim on the line task with joint limits (Section V).

    The max position error must fall as c falls over 1e-2 … 1e-6 until it meets the
    integration floor: the direct QP's error at the same dt (0.0665 mm when measured).
    Each c is a full 10 s run at dt = 1 ms (~2–4 s each).
    """
    import tomllib
    from pathlib import Path

    from torqueopt_cli.core.loading import parse_config
    from torqueopt_cli.runner.execute import run_plan
    from torqueopt_cli.runner.plan import make_plan

    path = Path(__file__).resolve().parents[2] / "configs" / "paper" / "line_limits.toml"
    raw = tomllib.loads(path.read_text())
    raw["methods"] = [{"name": "qp:daqp"}] + [
        {"name": "dual_network", "label": f"c_{c:g}", "c": c, "warm_start": True}
        for c in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
    ]
    summary, _ = run_plan(make_plan(parse_config(raw, str(path))), None)
    # Every run completes; a slow network (large c) lags its QP past the default profile's
    # tolerance (inaccurate): its error is measured all the same.
    status = summary.set_index("method")["status"]
    assert set(status) <= {"ok", "inaccurate"}
    assert status["qp:daqp"] == status["c_1e-06"] == "ok"
    err = summary.set_index("method")["max_position_error_m"]
    floor = err["qp:daqp"]
    network = err.drop("qp:daqp").to_numpy()
    # Strictly falling while above the floor (10 % band: the floor is Euler's own error).
    above = network > 1.1 * floor
    assert np.all(np.diff(network[above]) < 0), err
    assert network[-1] == pytest.approx(floor, rel=0.1), err  # c = 1e-6 meets the floor
    assert network[0] > 100 * floor  # and c = 1e-2 visibly lags


def test_the_readme_line_is_warm_started_by_default_and_the_cold_start_measurable():
    """Issue 23: the README's example ended `ok` beside a 52 mm error (the network started
    cold: warm_start defaulted to false). The cold start stays one setting away."""
    line = {"kind": "line", "length": 0.1}
    warm = simulate_one(trajectory=line, method="dual_network").summary
    cold = simulate_one(trajectory=line, method="dual_network", settings={"warm_start": False})
    assert DualNetworkSettings().warm_start is True
    assert warm["max_position_error_m"] < 1e-4, warm["max_position_error_m"]  # 0.024 mm
    assert cold.summary["max_position_error_m"] > 1e-2  # the free fall of the first step
