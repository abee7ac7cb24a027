"""The optimality conditions the framework measures (`runner/optimality.py`, docs/accuracy.md)
and the multipliers they are measured with."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import qpsolvers
import tomli_w
from conftest import (
    LIMITED,
    QP_METHODS,
    STATIONARITY,
    _make,
    _OddMultipliers,
    _split,
    _valid_plan,
    reference,
    runner,
    step_problems,
)
from typer.testing import CliRunner

from torqueopt_cli import methods
from torqueopt_cli.cli.common import app
from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.accuracy import eps_options
from torqueopt_cli.methods.base import Method, StepSolution
from torqueopt_cli.runner.case import run_case
from torqueopt_cli.runner.execute import run_plan
from torqueopt_cli.runner.optimality import (
    condition_summary,
    conditions,
    inequalities,
    recovered_multipliers,
    step_conditions,
)
from torqueopt_cli.runner.plan import make_plan


def hand_built():
    """min ½xᵀWx + cᵀx s.t. x₁ + x₂ + x₃ = 1, −1 ≤ x ≤ 0.5 with the solution x* = (0.5, 0.5, 0),
    x₁ and x₂ at their upper bounds, multipliers y* = 2 and z*(upper) = (1, 3, 0) by
    construction: c = −(Wx* + Jᵀy* + Gᵀz*)."""
    W = np.diag([1.0, 2.0, 4.0])
    J = np.ones((1, 3))
    lower, upper = np.full(3, -1.0), np.full(3, 0.5)
    x_star = np.array([0.5, 0.5, 0.0])
    y_star = np.array([2.0])
    z_upper = np.array([1.0, 3.0, 0.0])
    c = -(W @ x_star + J.T @ y_star + z_upper)
    rdd = J @ x_star
    return W, c, J, rdd, lower, upper, x_star, y_star, z_upper


def test_conditions_vanish_at_the_known_solution_and_its_multipliers_are_recovered():
    W, c, J, rdd, lower, upper, x, y_star, z_upper = hand_built()
    G, h = inequalities(x, lower, upper, None)
    primal, dual, gap = conditions(x, W, c, J, rdd, G, h)
    assert primal == pytest.approx(0.0, abs=1e-15)
    assert dual == pytest.approx(0.0, abs=1e-13)
    assert gap == pytest.approx(0.0, abs=1e-13)
    active = h - G @ x <= 1e-9
    y, z = recovered_multipliers(W @ x + c, J, G, active)
    np.testing.assert_allclose(y, y_star, atol=1e-12)
    np.testing.assert_allclose(z[3:], z_upper, atol=1e-12)  # G = [−I; I]: upper sides last
    np.testing.assert_allclose(z[:3], 0.0, atol=1e-12)


def test_each_condition_measures_its_own_violation():
    W, c, J, rdd, lower, upper, x_star, y_star, z_upper = hand_built()
    G, h = inequalities(x_star, lower, upper, None)
    # Past a bound by 1e-3 (and the task off by 1e-3): the primal residual is that excess.
    x = x_star + np.array([1e-3, 0.0, 0.0])
    assert conditions(x, W, c, J, rdd, G, h)[0] == pytest.approx(1e-3, rel=1e-9)
    # With given multipliers: a dual residual of exactly the perturbation of stationarity,
    # and the duality gap of a bound multiplier on an inactive side, z·slack.
    z = np.concatenate([np.zeros(3), z_upper])
    z_off = z.copy()
    z_off[3 + 2] = 0.5  # x₃ = 0 sits 0.5 below its upper bound 0.5
    primal, dual, gap = conditions(x_star, W, c, J, rdd, G, h, y_star, z_off)
    assert primal == pytest.approx(0.0, abs=1e-15)
    assert dual == pytest.approx(0.5, rel=1e-12)
    # gap = xᵀWx + cᵀx + r̈_dᵀy + hᵀz: with the exact triple 0, so here z₃·h₃ = 0.25.
    assert gap == pytest.approx(0.25, rel=1e-12)
    # The batched form gives the same numbers, and the cost error against the exact
    # reference (a bound active: the QP reference).
    x_in = x_star + np.array([0.0, -1e-2, 1e-2])  # on the task, inside the box
    cond = step_conditions(
        x_in[None], W[None], c[None], J[None], rdd[None], lower[None], upper[None]
    )
    f = lambda v: 0.5 * v @ W @ v + c @ v  # noqa: E731
    assert cond.cost_error[0] == pytest.approx(f(x_in) - f(x_star), rel=1e-6)
    assert cond.primal[0] == pytest.approx(0.0, abs=1e-15)
    # 1e-2 inside x₂'s bound, whose multiplier is z₂* = 3: the recovered multipliers trade
    # stationarity against complementarity, and the step shows as not optimal in either
    # (a gap near z₂*·1e-2, or a dual residual near z₂*).
    assert max(cond.dual[0], cond.gap[0]) > 1e-2


def test_cost_error_uses_the_closed_form_where_no_bound_is_active():
    W, c, J, rdd, *_ = hand_built()
    K = np.block([[W, J.T], [J, np.zeros((1, 1))]])
    x_eq = np.linalg.solve(K, np.concatenate([-c, rdd]))[:3]
    x = x_eq + np.array([1e-3, -1e-3, 0.0])
    f = lambda v: 0.5 * v @ W @ v + c @ v  # noqa: E731
    cond = step_conditions(x[None], W[None], c[None], J[None], rdd[None], None, None)
    assert cond.cost_error[0] == pytest.approx(f(x) - f(x_eq), rel=1e-9)
    summary = condition_summary(cond)
    assert summary["max_cost_error"] == summary["median_cost_error"] == cond.cost_error[0]


def test_recovered_multipliers_match_proxqps_duals(puma):
    checked = 0
    for p in step_problems(puma, 20, bounded=True, seed=3, tight=True):
        qp = qpsolvers.Problem(p.W, p.c, None, None, p.jacobian, p.rdd, p.lower, p.upper)
        sol = qpsolvers.solve_problem(qp, "proxqp", **eps_options("proxqp", 1e-12))
        if not sol.found:
            continue
        x = sol.x
        G, h = inequalities(x, p.lower, p.upper, None)
        active = h - G @ x <= 1e-7 * (1.0 + np.abs(h))
        y, z = recovered_multipliers(p.W @ x + p.c, p.jacobian, G, active)
        n = p.n
        z_box = z[n:] - z[:n]  # qpsolvers: z_box > 0 at an upper bound, < 0 at a lower one
        scale = 1.0 + np.abs(sol.y).max() + np.abs(sol.z_box).max()
        np.testing.assert_allclose(y, sol.y, atol=1e-6 * scale)
        np.testing.assert_allclose(z_box, sol.z_box, atol=1e-6 * scale)
        checked += int(active.any())
    assert checked >= 5  # bounds were active


def _write(tmp_path, data):
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_a_loose_solver_judged_at_high_accuracy_is_inaccurate(tmp_path):
    methods = [
        {"name": "qp:daqp", "accuracy": "high_accuracy"},
        # proxqp stopped at 1e-2 but judged by high_accuracy's 1e-9: inaccurate.
        {
            "name": "qp:proxqp",
            "label": "loose",
            "accuracy": "high_accuracy",
            "solver_options": {"eps_abs": 1e-2, "eps_duality_gap_abs": 1e-2},
        },
        {"name": "pseudoinverse"},
    ]
    cfg = _write(tmp_path, {**LIMITED, "methods": methods})
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out), "-q"])
    assert result.exit_code in (0, 1), result.output
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    assert summary.loc["qp:daqp", "status"] == "ok"
    assert summary.loc["qp:daqp", "accuracy"] == "high_accuracy"
    assert summary.loc["qp:daqp", "max_primal_residual"] <= 1e-9
    assert summary.loc["loose", "status"] == "inaccurate"
    assert "high_accuracy" in summary.loc["loose", "message"]
    assert (
        summary.loc["loose", "max_primal_residual"] > summary.loc["qp:daqp", "max_primal_residual"]
    )
    assert pd.isna(summary.loc["pseudoinverse", "accuracy"])  # no profile: never judged
    assert summary.loc["pseudoinverse", "status"] == "ok"
    config = (out / "config.toml").read_text()
    assert 'accuracy = "high_accuracy"' in config
    # The speed–accuracy table and figure, and compare's aggregates, from the same results.
    fig = tmp_path / "sa.png"
    result = runner.invoke(app, ["speed-accuracy", str(out), "--plot", str(fig)])
    assert result.exit_code == 0, result.output
    lines = [x for x in result.stdout.splitlines() if x.startswith(("| qp:", "| loose"))]
    assert len(lines) == 2 and all("high_accuracy" in x for x in lines)
    assert "pseudoinverse" not in result.stdout  # no profile: not in the picture
    assert fig.read_bytes()[:4] == b"\x89PNG"
    # compare's aggregates (shown from two scenarios on; computed for any): inaccurate
    # runs counted apart, not as successes; shifted geometric means of the residuals.
    from torqueopt_cli.report.aggregates import aggregates
    from torqueopt_cli.report.tables import aggregate_table

    agg = aggregates(summary.reset_index()).table.set_index("method")
    assert agg.loc["loose", "inaccurate"] == 1 and agg.loc["qp:daqp", "inaccurate"] == 0
    assert agg.loc["loose", "success_rate"] == 0.0
    assert agg.loc["loose", "accuracy"] == "high_accuracy"
    assert (
        agg.loc["loose", "sgm_max_primal_residual"] > agg.loc["qp:daqp", "sgm_max_primal_residual"]
    )
    header = aggregate_table(aggregates(summary.reset_index())).header
    assert "accuracy" in header and "inaccurate" in header


def test_the_dual_networks_own_multipliers_are_used(tmp_path):
    """The dual network's u is its multiplier vector (Hθ̈ + b = J_Eᵀu): with it the dual
    residual is rounding, and the recovered ones give the same picture."""
    from torqueopt_cli.methods.dual_network import DualNeuralNetwork

    u = np.array([[1.0, 2.0, 3.0, 0.5, -0.5, 0.0, 0.0, 0.0, 0.0]])
    y, z_box = DualNeuralNetwork.state_multipliers(u, 6, 3)
    np.testing.assert_array_equal(y, -u[:, :3])
    np.testing.assert_array_equal(z_box, -u[:, 3:])
    assert METHODS["simplified_dual_network"].state_multipliers(np.zeros((1, 6)), 6, 3) is None
    methods = [{"name": "dual_network", "c": 1e-6, "warm_start": True}, {"name": "qp:daqp"}]
    cfg = _write(tmp_path, {**LIMITED, "methods": methods})
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    assert summary.loc["dual_network", "max_dual_residual"] < 1e-9
    assert summary.loc["dual_network", "max_primal_residual"] < 1e-6


def test_the_conditions_can_be_switched_off(tmp_path):
    methods = [
        {
            "name": "qp:proxqp",
            "accuracy": "high_accuracy",
            "solver_options": {"eps_abs": 1e-2, "eps_duality_gap_abs": 1e-2},
        }
    ]
    data = {**LIMITED, "methods": methods}
    data["simulation"] = {**LIMITED["simulation"], "optimality": False}
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(_write(tmp_path, data)), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    row = pd.read_csv(out / "summary.csv").iloc[0]
    assert row["status"] == "ok" and row["accuracy"] == "high_accuracy"  # not measured, not judged
    assert pd.isna(row["max_primal_residual"]) and pd.isna(row["max_cost_error"])


def test_only_the_four_profiles_are_judged():
    from torqueopt_cli.runner.optimality import judged

    over = {"max_primal_residual": 1.0, "max_dual_residual": 0.0, "max_duality_gap": 0.0}
    assert judged(over, "mid_accuracy") == "max primal residual 1.0e+00 > 1e-06"
    for profile in (None, "default", "a plug-in's own"):
        assert judged(over, profile) is None


def test_a_joint_without_limits_leaves_the_others_bounds_measured():
    """A box with one free joint (±∞, as a continuous joint's) still measures the bounds of
    the others: x₁ 1e-3 past its upper bound is a primal residual of 1e-3."""
    from types import SimpleNamespace

    from torqueopt_cli.runner.optimality import run_conditions

    W, c, J, rdd, lower, upper, x_star, _, _ = hand_built()
    lower, upper = lower.copy(), upper.copy()
    lower[2], upper[2] = -np.inf, np.inf
    x = x_star + np.array([1e-3, -1e-3, 0.0])  # on the task, past x₁'s bound
    rec = SimpleNamespace(
        qdd=x[None], inertia=W[None], bias=c[None], jacobian=J[None], rdd=rdd[None],
        lower=lower[None], upper=upper[None], t=np.zeros(1), q=None, qd=None,
    )  # fmt: skip
    physical = SimpleNamespace(torque_on=False, torque_rows=None)
    criterion = SimpleNamespace(is_paper=True, cost=None)
    cond = run_conditions(rec, physical, criterion)
    assert cond.primal[0] == pytest.approx(1e-3, rel=1e-9)


#: Stationarity of the returned multipliers, relative to ‖Wθ̈ + c‖∞: active-set backends are
#: exact, interior-point and ADMM ones stop at their tolerances.


def _line(methods, torque=True, duration=1.0):
    """The paper's line with limits (and torque limits that bind: 0.9 × the free run's
    peaks, feasible for the first 3 s) for `duration` [s]: its cases by method."""
    from torqueopt_cli.core.loading import load_config

    raw = dict(load_config("configs/paper/line_limits.toml").raw)
    tmax = [1.386, 38.42136, 2.745, 0.3411, 0.32436, 0.2]
    raw["torque_limits"] = {"enabled": torque, "max": tmax}
    raw["simulation"] = {**raw["simulation"], "duration": duration}
    raw["methods"] = methods
    plan = make_plan(parse_config(raw, "cfg.toml"))
    sc = plan.loaded.scenarios[0]
    return {spec.label: run_case(plan, sc.name, spec) for spec in plan.methods}


def _cli_run(tmp_path, cfg):
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(cfg))
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    return pd.read_csv(out / "summary.csv").set_index("method")


def test_a_qp_run_records_its_multipliers_and_measures_with_them():
    """A run's QP duals go into the records and the conditions: the dual residual of an
    exact backend is rounding with torque rows on; a method without them records none."""
    cases = _line([{"name": "qp:daqp"}, {"name": "qp:quadprog"}, {"name": "pseudoinverse"}])
    for name in ("qp:daqp", "qp:quadprog"):
        case = cases[name]
        assert case.row["status"] == "ok", case.row["message"]
        M = case.record.multipliers
        assert M is not None and M.shape == (len(case.record.t), 3 + 6 + 6)
        assert np.isfinite(M).all()
        assert (np.abs(M[:, 9:]).max(axis=1) > 0).sum() > 10  # torque rows bind
        assert case.row["max_dual_residual"] < 1e-7, name
        assert case.row["max_primal_residual"] < 1e-7, name
    np.testing.assert_allclose(
        cases["qp:daqp"].record.multipliers, cases["qp:quadprog"].record.multipliers,
        rtol=0, atol=1e-6 * np.abs(cases["qp:daqp"].record.multipliers).max(),
    )  # fmt: skip
    assert cases["pseudoinverse"].record.multipliers is None


@pytest.mark.parametrize("backend", ["quadprog", "daqp", "proxqp", "piqp", "osqp", "clarabel"])
def test_raw_duals_converted_after_the_run_are_the_per_step_multipliers(backend):
    """A built-in backend's duals are recorded as they come and converted after the run
    (`DualLayout`); a plug-in derived from it has each step's converted at once by the gate
    (`StepSolution.multiplier_values`): the same multipliers, bit for bit, torque rows on."""
    from torqueopt_cli.api import register_method, unregister_method
    from torqueopt_cli.methods.base import DualLayout
    from torqueopt_cli.methods.qp import make_variant

    base = make_variant(backend)
    seen = []

    class PerStep(base):
        name = "per_step_multipliers"

        def solve(self, problem, commit=True):
            sol = super().solve(problem, commit)
            seen.append(
                type(sol.multipliers) is tuple and isinstance(sol.multipliers[0], DualLayout)
            )
            return sol

    register_method(PerStep)
    try:
        cases = _line([{"name": f"qp:{backend}"}, {"name": "per_step_multipliers"}], duration=0.5)
    finally:
        unregister_method("per_step_multipliers")
    own, plug = cases[f"qp:{backend}"], cases["per_step_multipliers"]
    assert own.row["status"] == plug.row["status"] == "ok"
    assert all(seen)  # the raw duals' path, converted per step for the plug-in
    M, P = own.record.multipliers, plug.record.multipliers
    assert M.shape == (len(own.record.t), 15) and np.isfinite(M).all()
    np.testing.assert_array_equal(M, P)
    np.testing.assert_array_equal(own.record.qdd, plug.record.qdd)


def test_a_plug_in_with_multipliers_of_the_wrong_size_is_measured_with_recovered_ones():
    from torqueopt_cli.api import register_method, unregister_method
    from torqueopt_cli.methods.qp import make_variant

    base = make_variant("daqp")

    class Wrong(base):
        name = "wrong_multipliers"

        def solve(self, problem, commit=True):
            sol = super().solve(problem, commit)
            sol.multipliers = np.zeros(2)  # not m + n + p values: not recorded
            return sol

    register_method(Wrong)
    try:
        cases = _line([{"name": "wrong_multipliers"}], torque=False, duration=0.2)
    finally:
        unregister_method("wrong_multipliers")
    case = cases["wrong_multipliers"]
    assert case.row["status"] == "ok"
    assert np.isnan(case.record.multipliers).all()
    assert case.row["max_dual_residual"] < 1e-6  # recovered for its exact θ̈


def test_conditions_with_own_multipliers_see_a_wrong_one(puma):
    """The conditions measure the multipliers given: a wrong sign shows as a dual residual."""
    (p,) = step_problems(puma, 1, bounded=True, seed=4, tight=True)
    x = reference(p)
    sol = _make("qp:daqp", "native").solve(p)
    y, z_box, _ = _split(p, sol.multiplier_values())
    G, h = inequalities(x, p.lower, p.upper, None)
    z = np.concatenate([np.maximum(-z_box, 0), np.maximum(z_box, 0)])
    good = conditions(x, p.W, p.c, p.jacobian, p.rdd, G, h, y, z)
    bad = conditions(x, p.W, p.c, p.jacobian, p.rdd, G, h, -y, z)
    assert good[1] < 1e-8 and bad[1] > 1e-3


def test_every_backend_is_measured_with_its_own_duals_in_a_run(tmp_path):
    """`torqueopt run` on the paper's line with binding torque limits: every backend's dual
    residual, measured with its own duals, is at its tolerance."""
    from torqueopt_cli.core.loading import load_config

    raw = dict(load_config("configs/paper/line_limits.toml").raw)
    raw["torque_limits"] = {"enabled": True, "max": [1.386, 38.42136, 2.745, 0.3411, 0.32436, 0.2]}
    raw["simulation"] = {**raw["simulation"], "duration": 0.3}
    raw["methods"] = [{"name": n} for n in QP_METHODS]
    s = _cli_run(tmp_path, raw)
    for name in QP_METHODS:
        assert s.loc[name, "status"] == "ok", s.loc[name, "message"]
        tol = 100 * STATIONARITY.get(name, 1e-8) * (1 + s.loc[name, "peak_torque_Nm"])
        assert s.loc[name, "max_dual_residual"] < tol, (name, s.loc[name, "max_dual_residual"])


class _Scribbles(Method):
    """Overwrites its problem's Jacobian and inertia (the loop's records, were they not a
    copy) and returns θ̈ = 0."""

    name = "scribbles"

    def solve(self, problem, commit=True):
        problem.jacobian[:] = 0.0
        problem.inertia[:] = 0.0
        return StepSolution(np.zeros(problem.n))


@pytest.mark.parametrize("form", [
    lambda k, n, m: (np.zeros(1), None),
    lambda k, n, m: (np.zeros((k, m)),),
    lambda k, n, m: (np.zeros((k, n)), np.zeros((k, m))),  # y and z swapped
    lambda k, n, m: ("y", "z"),
    lambda k, n, m: np.zeros((k, m + n)),
])  # fmt: skip
def test_a_plug_ins_bad_multipliers_or_scribbles_cost_nothing_but_its_own_numbers(
    monkeypatch, form
):
    """A plug-in that overwrites its problem's arrays changes its own copy only (the records
    stay the loop's: before, a zeroed Jacobian made the optimality conditions raise
    LinAlgError and every row was lost); multipliers not of the form (y (N, m), z (N, n))
    are recovered instead (before: TypeError, every row lost)."""
    monkeypatch.setitem(methods.METHODS, "scribbles", _Scribbles)
    monkeypatch.setitem(methods.METHODS, "odd_multipliers", _OddMultipliers)
    monkeypatch.setattr(_OddMultipliers, "form", staticmethod(form))
    plan = _valid_plan(methods_list=[{"name": "pseudoinverse"}, {"name": "scribbles"},
                               {"name": "odd_multipliers"}])  # fmt: skip
    summary, _ = run_plan(plan, None)
    rows = summary.set_index("method")
    assert (rows["status"] == "ok").all(), rows["message"].tolist()
    # The scribbler's θ̈ = 0 measured against the real problem: a residual, not a crash.
    assert rows.loc["scribbles", "max_primal_residual"] > 1e-6
    for col in ("max_primal_residual", "max_dual_residual"):  # the same θ̈, recovered
        assert rows.loc["odd_multipliers", col] == pytest.approx(
            rows.loc["pseudoinverse", col], rel=1e-3, abs=1e-12
        )
