"""Step criteria: the cost ½θ̈ᵀWθ̈ + cᵀθ̈ of each criterion, solved alike by every QP-type method.

For every criterion and every method that follows criteria, θ̈ satisfies the KKT
conditions of THAT criterion's QP and agrees with a proxqp reference; ``acceleration``
without active bounds is J⁺(ẍ − J̇θ̇); the paper's criterion is bit for bit the path
without criteria; ``repetitive`` drifts less than ``paper`` over one turn of the 10 cm
circle; ``damped`` (and `null_space_damping`) lower the peak self-motion speed.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import (
    QP_METHODS,
    kkt_residual_rows,
    one_error_line,
    random_state,
    reference,
)
from typer.testing import CliRunner

import torqueopt_cli as to
from torqueopt_cli.cli import app
from torqueopt_cli.core.config import CRITERIA, CriterionConfig, JointLimitsConfig, parse_config
from torqueopt_cli.core.criteria import Criterion, resolve
from torqueopt_cli.core.limits import acceleration_bounds
from torqueopt_cli.docgen import criteria as criteria_table
from torqueopt_cli.exceptions import ConfigError, Status, StepFailure
from torqueopt_cli.methods import METHODS, StepProblem
from torqueopt_cli.methods.dual_network import DualNetworkSettings, DualNeuralNetwork
from torqueopt_cli.methods.dual_network_discrete import (
    DiscreteDualNetwork,
    DiscreteDualNetworkSettings,
)

#: Agreement with proxqp (as test_qp's: interior-point and ADMM backends stop at their
#: tolerances, active-set backends are exact).
AGREEMENT = {"qp:osqp": 1e-5, "qp:highs": 1e-5, "qp:clarabel": 1e-6, "qp:piqp": 1e-5}
NETWORKS = ("dual_network", "dual_network_discrete", "lvi_pdnn", "simplified_dual_network")


def criterion_problems(puma, name, count=8, seed=0, bounded=True, tight=False, **settings):
    """Step problems at random states with criterion `name`'s cost (θ(0) random too)."""
    rng = np.random.default_rng(seed)
    limits = JointLimitsConfig(mu=20.0, eta=0.9)
    q0 = 0.3 * rng.standard_normal(puma.n)
    crit = resolve(CriterionConfig(name=name, **settings), q0, np.asarray(puma.effort_max))
    out = []
    while len(out) < count:
        q, qd = random_state(puma, rng)
        t = puma.terms(q, qd)
        rdd = rng.normal(scale=0.5, size=3)
        p = StepProblem(t.inertia.copy(), t.bias.copy(), t.jacobian.copy(), rdd,
                        q=q.copy(), qd=qd.copy())  # fmt: skip
        crit.apply(p)
        if bounded:
            lo, hi = acceleration_bounds(q, puma.lower, puma.upper, limits)
            if tight:  # a box that cuts into this criterion's free optimum
                edge = 0.7 * np.abs(reference(p)).max()
                lo, hi = np.maximum(lo, -edge), np.minimum(hi, edge)
            p.lower, p.upper = lo, hi
        if tight:
            try:
                reference(p)
            except AssertionError:
                continue  # the box made it infeasible: not a test of agreement
        out.append(p)
    return out, crit


def objective(name, crit, p, qdd):
    """The criterion's value at θ̈ from its defining formula (not from W, c)."""
    H, b, q, qd = p.inertia, p.bias, p.q, p.qd
    tau = H @ qdd + b
    if name == "paper":
        return 0.5 * tau @ np.linalg.solve(H, tau)
    if name == "torque":
        return 0.5 * tau @ (crit.weights * tau)
    if name == "acceleration":
        return 0.5 * qdd @ qdd
    if name == "repetitive":
        e = qdd + (crit.lambda1 + crit.lambda2) * qd + crit.lambda1 * crit.lambda2 * (q - crit.q0)
        return 0.5 * e @ e
    v = qdd + crit.k * qd
    return 0.5 * v @ H @ v + b @ qdd


@pytest.mark.parametrize("name", CRITERIA)
def test_each_cost_is_its_criterion_up_to_a_constant(puma, name):
    """½θ̈ᵀWθ̈ + cᵀθ̈ − criterion(θ̈) is the same constant for any θ̈."""
    rng = np.random.default_rng(3)
    problems, crit = criterion_problems(puma, name, count=3, lambda1=2.0, lambda2=3.0, k=1.5)
    for p in problems:
        gaps = []
        for _ in range(4):
            x = rng.normal(scale=3.0, size=puma.n)
            gaps.append(0.5 * x @ p.W @ x + p.c @ x - objective(name, crit, p, x))
        np.testing.assert_allclose(gaps, gaps[0], atol=1e-9 * (1 + abs(gaps[0])))
        np.testing.assert_allclose(p.W, p.W.T, atol=1e-12)
        assert np.linalg.eigvalsh(p.W)[0] > 0  # a strictly convex QP


def test_the_paper_criterion_leaves_the_problem_as_it_is(puma):
    problems, _ = criterion_problems(puma, "paper", count=2)
    for p in problems:
        assert p.cost_matrix is None and p.cost_vector is None
        assert p.W is p.inertia and p.c is p.bias


def solve_network(name, p):
    """The network's θ̈ for a fixed problem: the continuous network run to its equilibrium
    (t = ∞), the discrete one iterated to convergence."""
    if name == "dual_network":  # warm start: the first step flows to the equilibrium
        net = DualNeuralNetwork(DualNetworkSettings(c=1e-6, warm_start=True))
        net.reset(p.n, p.m)
        return net.solve(replace(p, t=0.0, dt=0.0)).qdd
    if name in ("lvi_pdnn", "simplified_dual_network"):  # warm start: as the dual network
        net = METHODS[name](METHODS[name].Settings(warm_start=True))
        net.reset(p.n, p.m)
        return net.solve(replace(p, t=0.0, dt=0.0)).qdd
    net = DiscreteDualNetwork(DiscreteDualNetworkSettings())
    net.reset(p.n, p.m)
    return net.solve(p).qdd


@pytest.mark.parametrize("tight", [False, True])
@pytest.mark.parametrize("name", CRITERIA)
@pytest.mark.parametrize("method", [*QP_METHODS, *NETWORKS])
def test_every_qp_type_method_solves_the_criterions_qp(puma, method, name, tight):
    """KKT of that criterion's QP, and agreement with the proxqp reference."""
    assert METHODS[method].follows_criterion
    problems, _ = criterion_problems(puma, name, count=6, seed=11, tight=tight)
    if method in NETWORKS:
        solve, tol = (lambda p: solve_network(method, p)), 1e-7
    else:
        m = METHODS[method](METHODS[method].Settings())
        m.reset(puma.n, 3)
        solve, tol = (lambda p: m.solve(p).qdd), AGREEMENT.get(method, 1e-7)
    solved = 0
    for p in problems:
        try:
            qdd = solve(p)
        except StepFailure as exc:
            # The discrete network's Euler iteration converges linearly: a tight problem
            # may need more than its max_iter (one of these does under every criterion,
            # the paper's too); it must say so (an error: the QP is feasible), and solve the
            # others.
            assert method == "dual_network_discrete" and exc.status == Status.ERROR
            assert "not converged" in exc.message and "feasible (checked by an LP)" in exc.message
            continue
        solved += 1
        ref = reference(p)
        scale = 1.0 + np.abs(ref).max()
        np.testing.assert_allclose(qdd, ref, atol=tol * scale)
        # a side within the solver's tolerance counts as active (its multiplier may be 0)
        active_tol = 10 * tol * scale
        assert kkt_residual_rows(p, qdd, active_tol) < active_tol * (1 + np.abs(p.W).max())
    assert solved >= len(problems) - 1


def test_tight_problems_have_active_bounds_for_every_criterion(puma):
    """The tight cases test inequality multipliers, not only the equality QP."""
    for name in CRITERIA:
        problems, _ = criterion_problems(puma, name, count=6, seed=11, tight=True)
        active = sum(int(((reference(p) <= p.lower + 1e-7) | (reference(p) >= p.upper - 1e-7))
                         .any()) for p in problems)  # fmt: skip
        assert active >= 4, name


def test_acceleration_without_bounds_is_the_pseudoinverse_solution(puma):
    """min ½‖θ̈‖² s.t. Jθ̈ = ẍ − J̇θ̇ is θ̈ = J⁺(ẍ − J̇θ̇) (the Moore–Penrose pseudoinverse)."""
    problems, _ = criterion_problems(puma, "acceleration", count=6, seed=5, bounded=False)
    for method in ("qp:proxqp", "qp:clarabel", "dual_network"):
        for p in problems:
            if method in NETWORKS:
                qdd = solve_network(method, p)
            else:
                m = METHODS[method](METHODS[method].Settings())
                m.reset(puma.n, 3)
                qdd = m.solve(p).qdd
            np.testing.assert_allclose(qdd, np.linalg.pinv(p.jacobian) @ p.rdd, atol=1e-7)


def test_null_space_damping_adds_the_projected_damping_and_keeps_the_task(puma):
    problems, _ = criterion_problems(puma, "paper", count=4, seed=8, bounded=False)
    for name in ("pseudoinverse", "null_space"):
        cls = METHODS[name]
        assert not cls.follows_criterion
        plain, damped = cls(cls.Settings()), cls(cls.Settings(null_space_damping=3.0))
        plain.reset(puma.n, 3)
        damped.reset(puma.n, 3)
        assert damped.compiled_step() is None  # the kernels are the undamped laws
        for p in problems:
            J = p.jacobian
            N = np.eye(puma.n) - np.linalg.pinv(J) @ J
            expected = plain.solve(p).qdd - 3.0 * N @ p.qd
            qdd = damped.solve(p).qdd
            np.testing.assert_allclose(qdd, expected, atol=1e-9)
            np.testing.assert_allclose(J @ qdd, p.rdd, atol=1e-9)


def test_null_space_damping_must_be_a_non_negative_number():
    with pytest.raises(Exception, match="greater than or equal to 0"):
        METHODS["null_space"].Settings(null_space_damping=-1.0)


CIRCLE = {"kind": "circle", "radius": 0.10, "tilt": 0.5235987755982988, "duration": 10.0}


def config(radius, scenarios, methods, dt=2e-3):
    """Circles of one turn (the paper's, at a coarser dt) with per-scenario criteria."""
    return {
        "name": "crit",
        "simulation": {"dt": dt},
        "scenarios": [
            {"name": n, "trajectory": {**CIRCLE, "radius": radius}, "criterion": c}
            for n, c in scenarios.items()
        ],
        "methods": methods,
    }


def summary(raw):
    frame = to.run(raw).summary
    return {(r.scenario, r.method): r for r in frame.itertuples()}


def test_repetitive_drifts_less_than_paper_after_one_turn_of_the_10cm_circle():
    methods = [{"name": "qp:daqp"}, {"name": "dual_network", "warm_start": True}]
    rows = summary(config(0.10, {"paper": {}, "repetitive": {"name": "repetitive"}}, methods))
    for method in ("qp:daqp", "dual_network"):
        paper, rep = rows["paper", method], rows["repetitive", method]
        assert paper.status == rep.status == "ok"
        assert rep.joint_drift_rad < paper.joint_drift_rad
        assert rep.max_position_error_m < 1e-3  # the task is still tracked


def test_damping_lowers_the_peak_self_motion_speed_on_the_20cm_circle():
    rows = summary(config(0.20, {"paper": {}, "damped": {"name": "damped"}},
                          [{"name": "dual_network", "warm_start": True},
                           {"name": "null_space"},
                           {"name": "null_space", "label": "null_space_damped",
                            "null_space_damping": 1.0}], dt=1e-3))  # fmt: skip
    net_paper, net_damped = rows["paper", "dual_network"], rows["damped", "dual_network"]
    assert net_damped.self_motion_speed_rad_s < net_paper.self_motion_speed_rad_s
    ns, ns_damped = rows["paper", "null_space"], rows["paper", "null_space_damped"]
    assert ns_damped.self_motion_speed_rad_s < ns.self_motion_speed_rad_s
    # null_space ignores the criterion: the same run under 'damped'
    assert rows["damped", "null_space"].max_joint_speed_rad_s == ns.max_joint_speed_rad_s


def test_the_paper_criterion_is_bit_for_bit_the_path_without_criteria():
    """Explicit `paper` = no criterion table, on the compiled loop for a method with a kernel;
    another criterion moves a method with a kernel to the hybrid loop."""
    base = config(0.10, {"none": {}, "paper": {"name": "paper"},
                         "acc": {"name": "acceleration"}},
                  [{"name": "dual_network", "warm_start": True}, {"name": "pseudoinverse"}],
                  dt=5e-2)  # fmt: skip
    res = to.run(base)
    ts, rows = res.timeseries, summary(base)
    for method in ("dual_network", "pseudoinverse"):
        a, b = ts["none", method], ts["paper", method]
        assert a.drop(columns=[c for c in a if "time" in c]).equals(
            b.drop(columns=[c for c in b if "time" in c])
        )
        assert rows["paper", method].loop == "compiled"
    assert rows["acc", "dual_network"].loop == "hybrid"
    assert rows["acc", "pseudoinverse"].loop == "compiled"  # ignores the criterion
    pa, pb = ts["none", "pseudoinverse"], ts["acc", "pseudoinverse"]
    assert pa.drop(columns=[c for c in pa if "time" in c]).equals(
        pb.drop(columns=[c for c in pb if "time" in c])
    )


def test_resolve_takes_the_torque_ranges_and_checks_them():
    q0 = np.zeros(6)
    crit = resolve(CriterionConfig(name="torque"), q0, np.full(6, 2.0))
    np.testing.assert_allclose(crit.weights, 1.0)  # 1/range², times range_min²
    ranges = [1.0, 2.0, 4.0, 1.0, 1.0, 1.0]
    crit = resolve(CriterionConfig(name="torque", torque_ranges=ranges), q0, np.full(6, 2.0))
    np.testing.assert_allclose(crit.weights, [1.0, 0.25, 1 / 16, 1.0, 1.0, 1.0])
    with pytest.raises(ConfigError, match="needs 6 values"):
        resolve(CriterionConfig(name="torque", torque_ranges=[1.0]), q0, np.full(6, 2.0))
    with pytest.raises(ConfigError, match=r"no torque range for joint\(s\) \[2\]"):
        resolve(CriterionConfig(name="torque"), q0, np.array([1.0, np.inf, 1, 1, 1, 1]))
    assert resolve(CriterionConfig(), q0, np.full(6, np.inf)) == Criterion()


TOML = """
[[scenarios]]
name = "a"
trajectory = {{ kind = "circle", duration = 0.1 }}
criterion = {criterion}
[[methods]]
name = "qp:proxqp"
"""


@pytest.mark.parametrize(
    "criterion, fragments",
    [
        ('{ name = "speed" }', ["scenarios[0].criterion: name", "'paper', 'torque', "
                                "'acceleration', 'repetitive' or 'damped'", "speed"]),
        ('{ name = "damped", k = -1.0 }', ["scenarios[0].criterion: k", "greater than 0"]),
        ('{ name = "torque", torque_ranges = [1.0] }',
         ["scenarios[0].criterion.torque_ranges", "needs 6 values"]),
        ('{ lamda1 = 1.0 }', ["scenarios[0].criterion: lamda1", "unknown field",
                              "did you mean 'lambda1'"]),
    ],
)  # fmt: skip
def test_a_bad_criterion_is_a_one_line_error(tmp_path, criterion, fragments):
    path = tmp_path / "bad.toml"
    path.write_text(TOML.format(criterion=criterion))
    result = CliRunner().invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    one_error_line(result, *fragments)


def test_list_says_which_methods_follow_the_criterion():
    out = CliRunner().invoke(app, ["list"], env={"COLUMNS": "400"}).output
    lines, name = {}, None
    for line in out.splitlines():  # a table row's cells may wrap onto further lines
        cells = line.split("│")
        if len(cells) > 3:
            name = cells[1].strip() or name
            lines[name] = lines.get(name, "") + " " + cells[2].strip()
    assert "criterion: ignored" in lines["null_space"]
    assert "criterion: ignored" in lines["pseudoinverse"]
    assert "criterion: solves" in lines["dual_network"]
    assert "criterion: solves" in lines["qp:proxqp"]
    for name in CRITERIA:  # the criteria table: each with its formula
        assert name in lines
    assert "λ₁λ₂(θ − θ(0))" in lines["repetitive"]
    assert "[criterion]" in out


ROOT = Path(__file__).resolve().parents[1]


def test_the_criteria_table_groups_agreeing_methods_and_shows_the_summarys_figures(tmp_path):
    raw = config(0.10, {"paper": {}, "rep": {"name": "repetitive", "lambda1": 2.0}},
                 [{"name": "qp:daqp"}, {"name": "qp:quadprog"}, {"name": "pseudoinverse"},
                  {"name": "null_space", "label": "ns", "null_space_damping": 1.0}],
                 dt=2e-2)  # fmt: skip
    to.run(raw, tmp_path / "res")
    text = criteria_table.table([tmp_path / "res"])
    lines = text.splitlines()
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in lines[2:]]
    by = {(r[1], r[2]): r for r in rows}
    # the active-set backends agree to 4 digits: one row per criterion
    assert ("repetitive (λ₁ = 2, λ₂ = 1 1/s)", "qp:daqp, qp:quadprog") in by
    assert ("paper", "qp:daqp, qp:quadprog") in by
    # the closed forms ignore the criterion: one row each for the task
    assert ("own law (ignored)", "pseudoinverse") in by
    assert ("own law (ignored)", "ns (k_d = 1 1/s)") in by
    assert len(rows) == 4 and all(r[3] == "ok" for r in rows)
    summary = pd.read_csv(tmp_path / "res" / "summary.csv").set_index(["scenario", "method"])
    row = by["repetitive (λ₁ = 2, λ₂ = 1 1/s)", "qp:daqp, qp:quadprog"]
    heads = [c.strip() for c in lines[0].split("|")[1:-1]]
    drift = float(row[heads.index("joint drift [rad]")])
    assert drift == float(f"{summary.loc[('rep', 'qp:daqp'), 'joint_drift_rad']:.4g}")
    assert row[-1] == "hybrid"


def test_the_docs_criteria_table_is_the_one_generated_from_the_committed_results(tmp_path):
    results = [ROOT / "results" / "criteria" / t for t in ("circle_10cm", "circle_20cm")]
    docs = (ROOT / "docs" / "criteria.md").read_text(encoding="utf-8")
    shown = docs.split(criteria_table.MARKER)[1].strip("\n")
    assert shown == criteria_table.table(results).strip("\n")
    copy = tmp_path / "criteria.md"
    copy.write_text(docs.replace(shown, "stale"), encoding="utf-8")
    criteria_table.main([*map(str, results), "--into", str(copy)])
    assert copy.read_text(encoding="utf-8") == docs
    assert criteria_table.MARKER not in (ROOT / "README.md").read_text(encoding="utf-8")


def test_simulate_one_takes_a_criterion():
    args = {"trajectory": CIRCLE, "method": "qp:proxqp", "dt": 1e-2, "duration": 1.0}
    paper = to.simulate_one(**args)
    acc = to.simulate_one(**args, criterion="acceleration")
    damped = to.simulate_one(**args, criterion={"name": "damped", "k": 2.0})
    assert acc.status == damped.status == paper.status == "ok"
    assert acc.summary["torque_cost"] != paper.summary["torque_cost"]
    assert damped.summary["torque_cost"] != paper.summary["torque_cost"]
    with pytest.raises(ConfigError, match="criterion.name: input should be .paper."):
        to.simulate_one(**args, criterion="speed")


def test_a_sweep_grid_varies_the_criterion_and_its_cases_carry_it():
    from torqueopt_cli.sweep.plan import plan_sweep

    raw = config(0.10, {"circle": {}}, [{"name": "qp:daqp"}, {"name": "pseudoinverse"}])
    raw["sweep"] = {"grid": {"criterion.name": ["paper", "repetitive"],
                             "scenarios.*.criterion.k": [1.0]}}  # fmt: skip
    plan = plan_sweep(raw, "crit.toml")
    by = {(c.params["criterion.name"], c.method_label): c for c in plan.cases}
    assert by["repetitive", "qp:daqp"].config["criterion"]["name"] == "repetitive"
    assert "criterion" not in by["paper", "qp:daqp"].config  # the paper's: left out
    assert by["paper", "qp:daqp"].case_id != by["repetitive", "qp:daqp"].case_id
    # a case config runs on its own with its criterion
    loaded = parse_config(by["repetitive", "qp:daqp"].config, "case")
    assert loaded.scenarios[0].criterion.name == "repetitive"


@pytest.mark.parametrize("name", ["torque", "repetitive", "damped"])
def test_the_hybrid_loop_applies_the_criterion_as_the_python_step_does(name):
    """Compiled assembly around solve (hybrid) = the Python stepper, under each criterion;
    rk4 (Python stepper, the criterion at every stage) runs and agrees with Euler's task."""
    methods = [{"name": "qp:daqp"}, {"name": "dual_network", "warm_start": True}]
    raw = config(0.10, {"c": {"name": name}}, methods, dt=1e-2)
    raw["simulation"]["duration"] = 2.0
    hybrid = to.run(raw)
    python = to.run({**raw, "simulation": {**raw["simulation"], "compiled": False}})
    rk4 = to.run({**raw, "simulation": {**raw["simulation"], "integrator": "rk4"}})
    for method in ("qp:daqp", "dual_network"):
        assert hybrid.summary.set_index("method").loc[method, "loop"] == "hybrid"
        a, b = hybrid.timeseries["c", method], python.timeseries["c", method]
        cols = [c for c in a if c.startswith(("q", "tau"))]  # θ, θ̇, θ̈, τ
        assert cols
        np.testing.assert_allclose(a[cols].to_numpy(), b[cols].to_numpy(), rtol=1e-9, atol=1e-9)
        row = rk4.summary.set_index("method").loc[method]
        assert row["status"] == "ok" and row["max_position_error_m"] < 1e-3
