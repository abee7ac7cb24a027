"""The QP backends' own multipliers: recorded per step, in qpsolvers' signs, used by the
optimality conditions (issue: a fair solver benchmark)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import tomli_w
from conftest import QP_METHODS, reference, step_problems, torque_problems
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.core.config import parse_config
from torqueopt_cli.methods import METHODS
from torqueopt_cli.runner.case import run_case
from torqueopt_cli.runner.optimality import conditions, inequalities
from torqueopt_cli.runner.plan import make_plan

APIS = ["native", "qpsolvers"]
#: Stationarity of the returned multipliers, relative to ‖Wθ̈ + c‖∞: active-set backends are
#: exact, interior-point and ADMM ones stop at their tolerances.
STATIONARITY = {"qp:osqp": 1e-4, "qp:highs": 1e-5, "qp:clarabel": 1e-6, "qp:piqp": 1e-5}


def _make(name, api):
    cls = METHODS[name]
    method = cls(cls.Settings(api=api))
    method.reset(6, 3)
    return method


def _split(p, mult):
    m, n = p.m, p.n
    z_box, y, z_rows = mult[:n], mult[n : n + m], mult[m + n :]
    assert z_rows.shape == ((p.rows.shape[0],) if p.has_rows else (0,))
    return y, z_box, z_rows


def _check(p, sol, tol):
    """Stationarity Wθ̈ + c + Jᵀy + z_box + Rᵀz_rows = 0, and each multiplier's sign on
    the side it holds (+ upper, − lower, 0 on an inactive side)."""
    x = sol.qdd
    mult = sol.multiplier_values()
    assert mult is not None and mult.shape == (p.m + p.n + (p.rows.shape[0] if p.has_rows else 0),)
    y, z_box, z_rows = _split(p, mult)
    g = p.W @ x + p.c
    scale = 1.0 + np.abs(g).max()
    r = g + p.jacobian.T @ y + z_box + (p.rows.T @ z_rows if p.has_rows else 0.0)
    assert np.abs(r).max() <= tol * scale, np.abs(r).max()
    zmax = max(np.abs(z_box).max(), np.abs(z_rows).max(initial=0.0), 1.0)
    big = 1e-3 * zmax  # a multiplier clearly nonzero: its side must hold
    sides = []
    if p.lower is not None:
        sides.append((z_box, x, p.lower, p.upper))
    else:
        assert not z_box.any()
    if p.has_rows:
        sides.append((z_rows, p.rows @ x, p.rows_lower, p.rows_upper))
    for z, a, lo, up in sides:
        width = 1e-4 * (1.0 + np.abs(np.where(np.isfinite(up), up, 0.0)))
        assert np.all((z < big) | (a >= up - width)), (z, a, up)
        assert np.all((z > -big) | (a <= lo + width)), (z, a, lo)
    return np.abs(z_box).max() + np.abs(z_rows).max(initial=0.0)


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
def test_every_backends_multipliers_satisfy_stationarity_and_signs(puma, name, api):
    method = _make(name, api)
    tol = STATIONARITY.get(name, 1e-8)
    active = 0.0
    problems = step_problems(puma, 15, bounded=True, seed=4, tight=True)
    problems += step_problems(puma, 5, bounded=False, seed=5)
    problems += torque_problems(puma, 15, seed=2, tight=True)
    problems += torque_problems(puma, 10, seed=3, tight=True, one_sided=True)
    for p in problems:
        active += _check(p, method.solve(p), tol)
    assert active > 1.0  # some bounds and rows are active: their signs were checked


def _free_sides(p):
    """`p` with joint 4's lower side and joint 6 free (±∞), as a continuous joint's."""
    from dataclasses import replace

    lower, upper = p.lower.copy(), p.upper.copy()
    lower[3], lower[5], upper[5] = -np.inf, -np.inf, np.inf
    return replace(p, lower=lower, upper=upper)


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
def test_a_box_with_free_sides_is_solved_by_every_backend(puma, name, api):
    """A joint without a side (a continuous joint's ±∞ bounds) among bounded ones: every
    path gives the reference solution and multipliers that hold (clarabel's native path
    stopped "DualInfeasible" at every such step), also after steps with a full box."""
    method = _make(name, api)
    tol = STATIONARITY.get(name, 1e-8)
    full = step_problems(puma, 6, bounded=True, seed=7, tight=True)
    rows = torque_problems(puma, 6, seed=8, tight=True)
    problems = full[:3] + [_free_sides(p) for p in full] + full[3:]
    problems += [_free_sides(p) for p in rows] + rows[:2]
    free = 0
    for p in problems:
        sol = method.solve(p)
        np.testing.assert_allclose(sol.qdd, reference(p), atol=10 * tol, rtol=0)
        _check(p, sol, tol)
        free += int(np.isinf(p.lower[3]))
    assert free == len(full) + len(rows)


@pytest.mark.parametrize("name", QP_METHODS)
def test_multipliers_agree_with_proxqps_duals_where_they_are_unique(puma, name):
    """On problems whose active constraints are independent the multipliers are unique:
    each backend's are proxqp's (through qpsolvers, an independent conversion)."""
    import qpsolvers

    if "proxqp" not in qpsolvers.available_solvers:
        pytest.skip("proxsuite not installed")
    method = _make(name, "native")
    tol = 100 * STATIONARITY.get(name, 1e-8)
    for p in torque_problems(puma, 10, seed=6, tight=True):
        sol = method.solve(p)
        G, h = inequalities(sol.qdd, p.lower, p.upper, (p.rows, p.rows_lower, p.rows_upper))
        ref = qpsolvers.solve_qp(
            p.W, p.c, G, h, p.jacobian, p.rdd, solver="proxqp", eps_abs=1e-12, eps_rel=0
        )
        assert ref is not None
        y, _, _ = _split(p, sol.multiplier_values())
        Gr = np.vstack([-np.eye(6), np.eye(6), -p.rows, p.rows])
        # proxqp's y through its own stationarity, z of the active set from it.
        g = p.W @ ref + p.c
        slack = h - G @ ref
        act = slack < 1e-7
        if np.linalg.matrix_rank(np.vstack([p.jacobian, Gr[act]])) < 3 + act.sum():
            continue  # degenerate: the multipliers are not unique
        M = np.hstack([p.jacobian.T, G[act].T])
        sol_ref = np.linalg.lstsq(M, -g, rcond=None)[0]
        scale = 1.0 + np.abs(sol_ref).max()
        assert np.abs(y - sol_ref[:3]).max() <= tol * scale


def _line(methods, torque=True, duration=1.0):
    """The paper's line with limits (and torque limits that bind: 0.9 × the free run's
    peaks, feasible for the first 3 s) for `duration` [s]: its cases by method."""
    from torqueopt_cli.core.config import load_config

    raw = dict(load_config("configs/paper/line_limits.toml").raw)
    tmax = [1.386, 38.42136, 2.745, 0.3411, 0.32436, 0.2]
    raw["torque_limits"] = {"enabled": torque, "max": tmax}
    raw["simulation"] = {**raw["simulation"], "duration": duration}
    raw["methods"] = methods
    plan = make_plan(parse_config(raw, "cfg.toml"))
    sc = plan.loaded.scenarios[0]
    return {spec.label: run_case(plan, sc.name, spec) for spec in plan.methods}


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


def _cli_run(tmp_path, cfg):
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(cfg))
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    return pd.read_csv(out / "summary.csv").set_index("method")


def test_every_backend_is_measured_with_its_own_duals_in_a_run(tmp_path):
    """`torqueopt run` on the paper's line with binding torque limits: every backend's dual
    residual, measured with its own duals, is at its tolerance."""
    from torqueopt_cli.core.config import load_config

    raw = dict(load_config("configs/paper/line_limits.toml").raw)
    raw["torque_limits"] = {"enabled": True, "max": [1.386, 38.42136, 2.745, 0.3411, 0.32436, 0.2]}
    raw["simulation"] = {**raw["simulation"], "duration": 0.3}
    raw["methods"] = [{"name": n} for n in QP_METHODS]
    s = _cli_run(tmp_path, raw)
    for name in QP_METHODS:
        assert s.loc[name, "status"] == "ok", s.loc[name, "message"]
        tol = 100 * STATIONARITY.get(name, 1e-8) * (1 + s.loc[name, "peak_torque_Nm"])
        assert s.loc[name, "max_dual_residual"] < tol, (name, s.loc[name, "max_dual_residual"])


def test_the_gate_converts_multipliers_after_the_solve_clock(puma):
    """A method may hand its multipliers as a function: the loop calls it after stamping
    the solve's end, so converting a backend's duals is not timed as its solve."""
    import time

    from torqueopt_cli.methods.qp import make_variant
    from torqueopt_cli.simulation.gate import Gate

    called = {}

    class Late(make_variant("daqp")):
        name = "late_multipliers"

        def solve(self, problem, commit=True):
            sol = super().solve(problem, commit)
            values = sol.multiplier_values()

            def late():
                called["t"] = time.perf_counter_ns()
                return values

            sol.multipliers = late
            return sol

    method = Late(Late.Settings())
    method.reset(6, 3)
    (p,) = step_problems(puma, 1, bounded=True, seed=4, tight=True)
    gate = Gate(method, 6, 0, "method 'late'", None, 9)
    gate(p, True)
    assert called["t"] >= gate.t_solved
    assert gate.multipliers is not None and gate.multipliers.shape == (9,)
