"""Accuracy profiles and the optimality conditions the framework measures (docs/accuracy.md)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import qpsolvers
import tomli_w
from conftest import QP_METHODS, one_error_line, step_problems, tiny
from typer.testing import CliRunner

from torqueopt_cli.cli.common import app
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.accuracy import PROFILES, TOLERANCES, eps_options
from torqueopt_cli.methods.qp import DEFAULT_OPTIONS, ROW_OPTIONS, QPSettings
from torqueopt_cli.runner.optimality import (
    condition_summary,
    conditions,
    inequalities,
    recovered_multipliers,
    step_conditions,
)

runner = CliRunner()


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


@pytest.mark.parametrize("name", QP_METHODS)
def test_profiles_map_to_qpbenchmarks_options(name):
    backend = name.split(":", 1)[1]
    cls = METHODS[name]
    default = cls.resolved_settings(QPSettings())["solver_options"]
    assert default == DEFAULT_OPTIONS.get(backend, {})  # default: today's options
    for profile in ("low_accuracy", "mid_accuracy", "high_accuracy"):
        options = cls.resolved_settings(QPSettings(accuracy=profile))["solver_options"]
        eps = TOLERANCES[profile].eps
        for key, value in eps_options(backend, eps).items():
            assert options[key] == value, (backend, profile, key)
        method = cls(QPSettings(accuracy=profile))
        method.reset(6, 3)
        for key in ("max_iter", "qp_iteration_limit"):
            if key in ROW_OPTIONS.get(backend, {}):  # the row steps' limits stay
                assert method._row_options[key] == ROW_OPTIONS[backend][key]
    if backend == "proxqp":
        high = cls.resolved_settings(QPSettings(accuracy="high_accuracy"))["solver_options"]
        assert high["eps_abs"] == 1e-9 and high["eps_rel"] == 0.0 and high["check_duality_gap"]
    given = cls.resolved_settings(QPSettings(accuracy="low_accuracy", solver_options={"x": 1}))
    assert given["solver_options"]["x"] == 1  # the user's options win


def test_network_tol_follows_the_profile_unless_given():
    from torqueopt_cli.methods.dual_network_discrete import DiscreteDualNetworkSettings

    Settings = METHODS["dual_network"].Settings
    assert Settings().tol == Settings(accuracy="default").tol == 1e-12
    assert Settings(accuracy="low_accuracy").tol == 1e-6
    assert Settings(accuracy="low_accuracy", tol=1e-4).tol == 1e-4
    assert DiscreteDualNetworkSettings(accuracy="mid_accuracy").tol == 1e-6


def _write(tmp_path, data):
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_unknown_profile_is_one_line_naming_the_field_and_choices(tmp_path):
    cfg = _write(tmp_path, tiny(methods=[{"name": "qp:*", "accuracy": "ultra"}]))
    result = runner.invoke(app, ["validate", str(cfg)])
    one_error_line(result, "methods[0].accuracy", *PROFILES)


LIMITED = {
    "name": "limited",
    "simulation": {"dt": 0.01, "duration": 0.3},
    "joint_limits": {"enabled": True, "mu": 20.0, "eta": 0.9},
    "scenarios": [{"name": "line", "trajectory": {"kind": "line", "length": 0.05}}],
}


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


def test_the_end_report_counts_inaccurate_runs_apart(tmp_path):
    """run's closing lines: an inaccurate run is not 'failed ... at t = nan s' (it ran the
    whole task) but counted and named apart, with why."""
    loose = {"name": "qp:proxqp", "label": "loose", "accuracy": "high_accuracy",
             "solver_options": {"eps_abs": 1e-2, "eps_duality_gap_abs": 1e-2}}  # fmt: skip
    cfg = _write(tmp_path, {**LIMITED, "methods": [loose, {"name": "pseudoinverse"}]})
    result = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    err = result.stderr.splitlines()
    done = next(line for line in err if line.startswith("done in "))
    assert done.endswith("2 runs, 0 failed, 1 inaccurate"), done
    assert not any("failed: " in line or "nan" in line for line in err), err
    named = [line.strip() for line in err if line.strip().startswith("inaccurate: ")]
    assert len(named) == 1 and named[0].startswith("inaccurate: line / loose: high_accuracy")
    # The metadata and the API's results object count them apart too.
    import json

    from torqueopt_cli.api.results import load_results

    meta = json.loads((tmp_path / "out" / "metadata.json").read_text())
    assert (meta["cases"], meta["failed"], meta["inaccurate"]) == (2, 0, 1)
    assert repr(load_results(tmp_path / "out")).endswith("2 runs, 0 failed, 1 inaccurate, "
                                                         f"{tmp_path / 'out'})")  # fmt: skip


def test_speed_accuracy_never_writes_over_the_results_it_reads(tmp_path):
    """-o onto the results' config.toml is refused, as compare refuses it (it was
    overwritten by the table: export-qps and the figures' colours read it)."""
    cfg = _write(
        tmp_path, {**LIMITED, "methods": [{"name": "qp:daqp", "accuracy": "low_accuracy"}]}
    )
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    before = (out / "config.toml").read_bytes()
    for name in ("config.toml", "summary.csv", "metadata.json"):
        result = runner.invoke(app, ["speed-accuracy", str(out), "-o", str(out / name)])
        one_error_line(result, name, "results being read")
    assert (out / "config.toml").read_bytes() == before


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


def test_compare_notes_inaccurate_runs_apart_from_failed_ones():
    """compare's note under a table: an inaccurate run is not listed among 'Failed runs'
    (it ran the whole task; docs/statuses.md: counted apart from failures)."""
    from torqueopt_cli.report.status import failure_note

    frame = pd.DataFrame(
        [
            {"scenario": "line", "method": "loose", "status": "inaccurate",
             "failure_time_s": float("nan"), "message": "high_accuracy: max dual residual"},
            {"scenario": "line", "method": "qp:daqp", "status": "infeasible",
             "failure_time_s": 3.2, "message": "daqp exit flag -1"},
            {"scenario": "line", "method": "pseudoinverse", "status": "ok",
             "failure_time_s": float("nan"), "message": ""},
        ]
    )  # fmt: skip
    note = failure_note(frame)
    failed, _, inaccurate = note.partition(" Inaccurate runs")
    assert failed == "Failed runs: line × qp:daqp, infeasible @ 3.2 s: daqp exit flag -1."
    assert "loose" in inaccurate and "high_accuracy: max dual residual" in inaccurate
    assert failure_note(frame.iloc[[0]]).startswith("Inaccurate runs")
    assert failure_note(frame.iloc[[2]]) is None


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
