"""The LVI-PDNN and the simplified dual network: equilibria = KKT points, exact flows, trends."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import (
    _plan,
    _rows,
    _solve_reference,
    kkt_residual,
    kkt_residual_rows,
    reference,
    step_problems,
    torque_problems,
)
from pydantic import ValidationError
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.exceptions import ConfigError, StepFailure
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.base import StepProblem
from torqueopt_cli.methods.dual_network import DualNetworkSettings, DualNeuralNetwork
from torqueopt_cli.methods.lvi_pdnn import LviPdnn, LviPdnnSettings, expm
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.methods.simplified_dual_network import (
    SimplifiedDualNetwork,
    SimplifiedDualNetworkSettings,
)

N, M = 6, 3


def lvi(**kw) -> LviPdnn:
    kw.setdefault("warm_start", False)  # the flow from u0 (the cold start) unless told
    net = LviPdnn(LviPdnnSettings(**kw))
    net.reset(N, M)
    return net


def sdnn(**kw) -> SimplifiedDualNetwork:
    kw.setdefault("warm_start", False)  # the flow from u0 (the cold start) unless told
    net = SimplifiedDualNetwork(SimplifiedDualNetworkSettings(**kw))
    net.reset(N, M)
    return net


NETWORKS = {"lvi_pdnn": lvi, "simplified_dual_network": sdnn}


def settled(make, p: StepProblem, **kw):
    """The network's output at its equilibrium (warm start) for the fixed problem `p`."""
    return make(warm_start=True, **kw).solve(replace(p, dt=0.0))


# ----------------------------------------------------------------------------- registry


def test_registered_listed_and_validated():
    assert METHODS["lvi_pdnn"] is LviPdnn
    assert METHODS["simplified_dual_network"] is SimplifiedDualNetwork
    for cls in (LviPdnn, SimplifiedDualNetwork):
        assert cls.stateful and cls.constraints == {"bounds", "rows"}
    assert LviPdnn().state_size(N, M) == N + M  # x and λ
    assert SimplifiedDualNetwork().state_size(N, M) == N  # the bound neurons only
    result = CliRunner().invoke(app, ["list"], terminal_width=250)
    assert result.exit_code == 0, result.output
    for text in ("lvi_pdnn", "gamma = 1e+06", "varpi = 1e+10", "simplified_dual_network",
                 "epsilon = 1e-06"):  # fmt: skip
        assert text in result.output, text
    for bad in ({"gamma": 0.0}, {"varpi": -1.0}, {"gamma": float("inf")}, {"c": 1.0}):
        with pytest.raises(ValidationError):
            LviPdnnSettings(**bad)
    with pytest.raises(ValidationError):
        SimplifiedDualNetworkSettings(epsilon=0.0)
    with pytest.raises(ConfigError, match="n = 6"):
        sdnn(u0=[0.0] * 9)
    with pytest.raises(ConfigError, match="n\\+m = 9"):
        lvi(u0=[0.0] * 6)


# ----------------------------------------------------------------------------- equilibria


@pytest.mark.parametrize("name", NETWORKS)
@pytest.mark.parametrize("tight", [False, True])
def test_equilibrium_is_the_kkt_point_of_the_step_qp(puma, name, tight):
    active = 0
    problems = step_problems(puma, 10, bounded=True, seed=100 + tight, tight=tight)
    assert len(problems) >= 6
    for p in problems:
        sol = settled(NETWORKS[name], p)
        x = reference(p)  # proxqp
        np.testing.assert_allclose(sol.qdd, x, atol=1e-8)
        assert kkt_residual(p, sol.qdd) < 1e-9
        assert sol.residual < 1e-9
        active += int(((x <= p.lower + 1e-9) | (x >= p.upper - 1e-9)).sum())
    if tight:
        assert active >= 5  # the bounds are exercised


@pytest.mark.parametrize("name", NETWORKS)
def test_equilibrium_with_torque_rows_is_the_kkt_point(puma, name):
    problems = torque_problems(puma, 8, seed=110)
    assert len(problems) >= 4
    for p in problems:
        sol = settled(NETWORKS[name], p)
        np.testing.assert_allclose(sol.qdd, reference(p), atol=1e-7)
        assert kkt_residual_rows(p, sol.qdd) < 1e-8


def test_lvi_state_holds_the_multipliers(puma):
    """u* = [x*; λ*]: Wx* + q − Jᵀλ* is the bounds' normal-cone term (0 where x* is free)."""
    for p in step_problems(puma, 6, bounded=True, seed=120, tight=True):
        sol = settled(lvi, p)
        x, lam = sol.state[:N], sol.state[N:]
        g = p.inertia @ x + p.bias - p.jacobian.T @ lam
        free = (x > p.lower + 1e-7) & (x < p.upper - 1e-7)
        np.testing.assert_allclose(g[free], 0.0, atol=1e-9)
        assert np.all(g[x <= p.lower + 1e-7] >= -1e-9)  # pushes up against ξ⁻
        assert np.all(g[x >= p.upper - 1e-7] <= 1e-9)


@pytest.mark.parametrize("name", NETWORKS)
def test_unbounded_equilibrium_is_the_pseudoinverse(puma, name):
    pinv = InertiaWeightedPseudoinverse()
    for p in step_problems(puma, 5, bounded=False, seed=130):
        np.testing.assert_allclose(settled(NETWORKS[name], p).qdd, pinv.solve(p).qdd, atol=1e-9)


def test_simplified_network_agrees_with_the_dual_network(puma):
    """Same QP, other network: equal outputs at equilibrium; n neurons instead of m + n."""
    for p in step_problems(puma, 6, bounded=True, seed=140, tight=True):
        dual = DualNeuralNetwork(DualNetworkSettings(warm_start=True))
        dual.reset(N, M)
        a, b = dual.solve(p), settled(sdnn, p)
        np.testing.assert_allclose(b.qdd, a.qdd, atol=1e-9)
        assert a.state.size == N + M and b.state.size == N
        # the bound neurons are the dual network's joint multipliers (same KKT system)
        np.testing.assert_allclose(b.state, a.state[M:], atol=1e-6 * (1 + np.abs(a.state).max()))


# ----------------------------------------------------------------------------- exact flows


def lvi_reference(p: StepProblem, u0, tau_end: float, varpi=1e10):
    """LSODA on u' = (I + Mᵀ)(P_Ω(u − (Mu + p)) − u) (τ = γt), built from the issue's text."""
    W, q, J, d = p.inertia, p.bias, p.jacobian, p.rdd
    Mx = np.block([[W, -J.T], [J, np.zeros((M, M))]])
    pv = np.concatenate([q, -d])
    lo = np.concatenate([p.lower, np.full(M, -varpi)])
    hi = np.concatenate([p.upper, np.full(M, varpi)])
    G = np.eye(N + M) + Mx.T

    def rhs(_, u):
        return G @ (np.clip(u - (Mx @ u + pv), lo, hi) - u)

    sol = solve_ivp(rhs, (0.0, tau_end), u0, method="LSODA", rtol=1e-12, atol=1e-12)
    assert sol.success
    return sol.y[:, -1]


@pytest.mark.parametrize("tight", [False, True])
def test_lvi_flow_matches_a_fine_reference(puma, tight):
    """From u = 0, τ = 40 in 4 calls (switches on the way): the exact flow, to LSODA's accuracy."""
    gamma = 1e6
    for p in step_problems(puma, 3, bounded=True, seed=150 + tight, tight=tight):
        net = lvi(gamma=gamma)
        net.solve(replace(p, dt=0.0))
        for _ in range(4):
            sol = net.solve(replace(p, dt=10.0 / gamma))
        ref = lvi_reference(p, np.zeros(N + M), 40.0)
        scale = 1.0 + np.abs(ref).max()
        np.testing.assert_allclose(sol.state, ref, atol=1e-8 * scale)


def sdnn_reference(p: StepProblem, u0, tau_end: float):
    """LSODA on Liu–Wang's ε u̇ = −Ex + g(Ex − u), x = MEᵀu + s (E = I), τ = t/ε."""
    W, q, J, d = p.inertia, p.bias, p.jacobian, p.rdd
    Wi = np.linalg.inv(W)
    S = np.linalg.inv(J @ Wi @ J.T)
    Mm = Wi - Wi @ J.T @ S @ J @ Wi
    s = -Mm @ q + Wi @ J.T @ S @ d

    def rhs(_, u):
        Ex = Mm @ u + s
        return -Ex + np.clip(Ex - u, p.lower, p.upper)

    sol = solve_ivp(rhs, (0.0, tau_end), u0, method="LSODA", rtol=1e-12, atol=1e-12)
    assert sol.success
    return sol.y[:, -1]


@pytest.mark.parametrize("compiled", [True, False])
def test_simplified_flow_matches_a_fine_reference(puma, compiled):
    eps = 1e-6
    for p in step_problems(puma, 3, bounded=True, seed=160, tight=True):
        net = sdnn(epsilon=eps, compiled=compiled)
        net.solve(replace(p, dt=0.0))
        for _ in range(3):
            sol = net.solve(replace(p, dt=2.0 * eps))
        ref = sdnn_reference(p, np.zeros(N), 6.0)
        np.testing.assert_allclose(sol.state, ref, atol=1e-8 * (1.0 + np.abs(ref).max()))


def test_matrix_exponential_matches_scipy():
    from scipy.linalg import expm as scipy_expm

    rng = np.random.default_rng(0)
    for scale in (0.0, 1e-3, 0.4, 3.0, 300.0):
        X = scale * (rng.normal(size=(9, 9)) - 2.0 * np.eye(9))
        ref = scipy_expm(X)
        np.testing.assert_allclose(expm(X), ref, atol=1e-12 * (1 + np.abs(ref).max()))


def test_state_carries_over_and_commit_false_does_not(puma):
    for make in NETWORKS.values():
        p = step_problems(puma, 1, bounded=True, seed=170, tight=True)[0]
        a, b = make(), make()
        a.solve(p)
        b.solve(p)
        a.solve(replace(p, dt=2e-6))
        a.solve(replace(p, dt=3e-6))
        b.solve(replace(p, dt=1e-6), commit=False)  # not kept
        one = b.solve(replace(p, dt=5e-6))
        two = a.solve(replace(p, dt=0.0))
        np.testing.assert_allclose(one.state, two.state, atol=1e-9 * (1 + np.abs(two.state).max()))


def test_first_call_at_dt0_returns_the_state_output(puma):
    """No time has passed: the LVI-PDNN outputs x = u0's first n entries, the SDNN s + MEᵀu0."""
    p = step_problems(puma, 1, bounded=True, seed=180)[0]
    np.testing.assert_array_equal(lvi().solve(p).qdd, np.zeros(N))
    # u0 = 0: x = s, the equality-only optimum (the pseudoinverse's θ̈)
    np.testing.assert_allclose(
        sdnn().solve(p).qdd, InertiaWeightedPseudoinverse().solve(p).qdd, atol=1e-10
    )


# ----------------------------------------------------------------------------- design trends


def lag_errors(make, p: StepProblem, key: str, values) -> list[float]:
    """Distance to equilibrium after one control step of 1 ms from u = 0, per design parameter.

    The distance each paper's convergence proof shows non-increasing along the flow:
    ‖u − u*‖₂ of the whole state for the LVI-PDNN (Zhang et al.'s V = ‖u − u*‖²), the output
    error ‖x − x*‖_W for the simplified dual network. Since the design parameter only
    rescales time (τ = γt, τ = t/ε), a faster network is further along the same path.
    """
    errs = []
    for value in values:
        net = make(**{key: value})
        net.solve(replace(p, dt=0.0))
        sol = net.solve(replace(p, dt=1e-3))
        if make is lvi:
            ustar = lvi().equilibrium(p)[: N + M]
            errs.append(float(np.linalg.norm(sol.state - ustar)))
        else:
            e = sol.qdd - reference(p)
            errs.append(float(np.sqrt(e @ p.inertia @ e)))
    return errs


@pytest.mark.parametrize(
    ("name", "key", "values"),
    [
        ("lvi_pdnn", "gamma", [1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8]),
        ("simplified_dual_network", "epsilon", [1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7]),
    ],
)
def test_lag_falls_monotonically_with_the_design_parameter(puma, name, key, values):
    """The dual network's c-trend for the new networks: a faster network lags less, and
    at the fastest setting one control step reaches the equilibrium.

    Without active bounds the simplified network has no lag at all (x = s + MEᵀu and its
    neurons start and stay free: x = s, the equality-only optimum, from the first call), so
    its trend is taken on two problems with active bounds."""
    cases = [(False, False, 190), (True, True, 191)]
    if name == "simplified_dual_network":
        p = step_problems(puma, 1, bounded=False, seed=190)[0]
        assert max(lag_errors(NETWORKS[name], p, key, values)) < 1e-9
        cases = [(True, True, 191), (True, True, 192)]
    for bounded, tight, seed in cases:
        p = step_problems(puma, 1, bounded=bounded, seed=seed, tight=tight)[0]
        errs = lag_errors(NETWORKS[name], p, key, values)
        assert errs[0] > 100 * errs[-1] + 1e-3, errs  # slow: far from the equilibrium
        assert all(e1 >= e2 for e1, e2 in zip(errs, errs[1:], strict=False)), errs
        assert errs[-1] < 1e-8, errs


# ----------------------------------------------------------------------------- failures


def test_infeasible_and_bad_input_are_reported(puma):
    p = step_problems(puma, 1, bounded=True, seed=200)[0]
    stuck = replace(p, lower=np.zeros(N), upper=np.zeros(N), dt=1e-3)  # θ̈ = 0 misses r̈_d
    with pytest.raises(StepFailure) as info:
        sdnn().solve(stuck)
    assert info.value.status == "no_equilibrium"
    assert "simplified dual network state grows without bound" in info.value.message
    # the LVI-PDNN's duals run to ϖ: at its equilibrium one is held there
    with pytest.raises(StepFailure) as info:
        lvi(varpi=1e4).equilibrium(stuck)
    assert info.value.status == "no_equilibrium"
    for make in NETWORKS.values():
        with pytest.raises(StepFailure) as info:
            make().solve(replace(p, lower=p.upper, upper=p.lower, dt=1e-3))
        assert info.value.status == "no_equilibrium"
        with pytest.raises(StepFailure) as info:
            make().solve(replace(p, dt=-1.0))
        assert info.value.status == "error"
        singular = replace(p, jacobian=np.vstack([p.jacobian[:2], p.jacobian[:1]]), dt=1e-3)
        if make is sdnn:  # JW⁻¹Jᵀ singular: the closed-form elimination fails
            with pytest.raises(StepFailure) as info:
                make().solve(singular)
            assert info.value.status == "singular"


# ----------------------------------------------------------------------------- compiled path


@pytest.mark.parametrize("name", NETWORKS)
def test_compiled_settled_step_agrees_with_the_python_path(puma, name):
    """Warm-started, then three moving steps: the compiled kernel answers them as the
    Python path does (its march or settled proof)."""
    answered = 0
    for p in step_problems(puma, 4, bounded=True, seed=210, tight=True):
        out = []
        for compiled in (True, False):
            net = NETWORKS[name](warm_start=True, compiled=compiled)
            net.solve(replace(p, dt=1e-3))
            steps = [net.solve(replace(p, dt=1e-3, rdd=p.rdd + 1e-3 * k)) for k in (1, 2, 3)]
            out.append(np.array([s.state for s in steps]))
            if compiled:
                answered += net.compiled_steps
            else:
                assert net.compiled_steps == 0
        np.testing.assert_allclose(out[0], out[1], atol=1e-10 * (1 + np.abs(out[1]).max()))
    assert answered >= 6  # most of the 12 moving steps


def test_compiled_march_agrees_with_the_python_march(puma, monkeypatch):
    """Steps whose target jumps (switches of the bounds and of the torque rows): the
    LVI-PDNN's compiled march crosses the same pieces to the same state as the Python one."""
    problems = step_problems(puma, 4, bounded=True, seed=210, tight=True) + torque_problems(puma, 3)
    marches = 0
    jump = np.array([3.0, -2.0, 1.0])
    # most jumped steps have no solution (an LP says so): `solve` stops those `infeasible`
    # (`_check_settled`); the march itself is what is compared here
    monkeypatch.setattr(LviPdnn, "_check_settled", staticmethod(lambda problem, x: None))
    for p in problems:
        out = []
        for compiled in (True, False):
            net = lvi(warm_start=True, compiled=compiled)
            net.solve(replace(p, dt=1e-3))
            steps = [net.solve(replace(p, dt=1e-3, rdd=p.rdd + k * jump)) for k in (1, 2)]
            out.append((np.array([s.state for s in steps]), [s.iterations for s in steps]))
            if compiled:
                marches += net.compiled_marches
            else:
                assert net.compiled_marches == 0
        (a, pieces_a), (b, pieces_b) = out
        assert pieces_a == pieces_b and max(pieces_b) > 1  # a switch in the step
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * (1 + np.abs(b).max()))
    assert marches >= len(problems)


@pytest.mark.parametrize("name", NETWORKS)
def test_compiled_loop_agrees_with_the_python_loop(name):
    """A paper run with a bound episode (μ = 200): the compiled loop equals the Python run."""
    from torqueopt_cli.core.loading import load_config
    from torqueopt_cli.runner.build import build_trajectory
    from torqueopt_cli.runner.plan import make_plan
    from torqueopt_cli.simulation import simulate

    plan = make_plan(load_config("configs/paper/line_mu200.toml"))
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    recs, compiled_steps = [], 0
    for compiled in (True, False):
        net = METHODS[name](METHODS[name].Settings(warm_start=True, compiled=compiled))
        rec = simulate(
            plan.robot, build_trajectory(sc, plan.robot.tip_position(q0)), net,
            dt=5e-3, duration=10.0, q0=q0, qd0=qd0, limits=sc.joint_limits,
            feedback=sc.feedback,
        )  # fmt: skip
        recs.append(rec)
        compiled_steps = net.compiled_steps if compiled else compiled_steps
    a, b = recs
    assert a.status == b.status == "ok"
    assert compiled_steps > 0.9 * len(a.t)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-6 * (1 + np.abs(b.state).max()))
    assert a.lower[np.argmin(a.q[:, 3])].min() < 0  # the limit episode is in the run


# ----------------------------------------------------------------------------- issue 23


def test_warm_start_is_every_networks_default():
    """The networks start at their first problem's equilibrium unless told (a cold start from
    u0 = 0 applies a free fall first: the README's line ended `ok` with a 52 mm error)."""
    for cls in (LviPdnnSettings, SimplifiedDualNetworkSettings):
        assert cls().warm_start is True
    assert lvi(warm_start=False).settings.warm_start is False  # the cold start stays


def test_lvi_pdnn_stops_infeasible_where_no_theta_meets_the_task():
    """An infeasible step (θ̈ boxed at 0 misses r̈_d): the LVI-PDNN's duals drift towards ϖ
    instead of settling; it used to return the drifting θ̈ as a solution."""
    from conftest import step_problems as problems

    p = problems(load_robot("puma560"), 1, bounded=True, seed=200)[0]
    stuck = replace(p, lower=np.zeros(N), upper=np.zeros(N), dt=1e-3)
    for warm in (False, True):
        with pytest.raises(StepFailure) as info:
            lvi(warm_start=warm, compiled=False).solve(stuck)
        assert info.value.status == "infeasible", info.value.message
        assert "infeasible (checked by an LP)" in info.value.message


#: The PUMA line that its velocity limits make infeasible at ~0.2 s (qp:daqp: `infeasible`).
INFEASIBLE_LINE = {
    "name": "infeasible_line",
    "robot": {"name": "puma560", "rotor_inertia": True},
    "simulation": {"dt": 1e-3, "duration": 0.25},
    "joint_limits": {"enabled": True},
    "velocity_limits": {"enabled": True, "max": [1.4] * 6},
    "scenarios": [{"name": "line", "trajectory": {
        "kind": "line", "length": 0.3, "direction": [1.0, 1.0, 1.0], "duration": 0.6}}],
    "methods": [{"name": "qp:daqp"}, {"name": "lvi_pdnn"}],
}  # fmt: skip


def test_lvi_pdnn_fails_on_the_line_its_velocity_limits_make_infeasible():
    """Issue 23: lvi_pdnn ended `ok` there (velocity limit broken, 730 s of wall time for
    600 steps); it now stops `infeasible` when the QP backend does."""
    rows = _rows(_plan(INFEASIBLE_LINE))
    qp, net = rows["qp:daqp"].row, rows["lvi_pdnn"].row
    assert qp["status"] == "infeasible"
    assert net["status"] == "infeasible", net["message"]
    assert qp["failure_time_s"] <= net["failure_time_s"] <= qp["failure_time_s"] + 0.01


@pytest.mark.parametrize("name", NETWORKS)
def test_networks_reach_the_optimum_under_an_uneven_torque_criterion(puma, name):
    """W = HWτH with ranges [1, 100, …] (eigenvalues 3e-6…16): unscaled the LVI-PDNN lags the
    optimum by 4e-2 after each 1 ms step (slowest rate 4e-6 in τ); Jacobi-scaled (the default
    under a criterion) both networks meet it to the reference's accuracy."""
    w = np.array([1.0, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4])
    p = step_problems(puma, 1, bounded=True, seed=7)[0]
    H, b = p.inertia, p.bias
    p = replace(p, cost_matrix=H @ (w[:, None] * H), cost_vector=H @ (w * b), dt=1e-3)
    jump = np.array([0.3, -0.2, 0.1])

    def errors(**kw):
        net = NETWORKS[name](warm_start=True, compiled=False, **kw)
        out = []
        for k in range(4):
            pk = replace(p, rdd=p.rdd + k * jump)
            ref = _solve_reference(pk)
            out.append(float(np.abs(net.solve(pk).qdd - ref).max() / (1 + np.abs(ref).max())))
        return out

    assert max(errors()) < 1e-6
    if name == "lvi_pdnn":  # the cause, measured: the unscaled network lags
        assert max(errors(scaling="none")) > 1e-3
