"""Step criteria: the cost ½θ̈ᵀWθ̈ + cᵀθ̈ of each criterion, solved alike by every QP-type method.

For every criterion and every method that follows criteria, θ̈ satisfies the KKT
conditions of THAT criterion's QP and agrees with a proxqp reference; ``acceleration``
without active bounds is J⁺(ẍ − J̇θ̇); the paper's criterion is bit for bit the path
without criteria; ``repetitive`` drifts less than ``paper`` over one turn of the 10 cm
circle; ``damped`` (and `null_space_damping`) lower the peak self-motion speed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import (
    AGREEMENT,
    QP_METHODS,
    config,
    criterion_problems,
    kkt_residual_rows,
    one_error_line,
    reference,
)
from typer.testing import CliRunner

import torqueopt_cli as to
from torqueopt_cli.cli import app
from torqueopt_cli.core.config import CRITERIA, CriterionConfig
from torqueopt_cli.core.criteria import Criterion, resolve
from torqueopt_cli.exceptions import ConfigError, Status, StepFailure
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.dual_network import DualNetworkSettings, DualNeuralNetwork
from torqueopt_cli.methods.dual_network_discrete import (
    DiscreteDualNetwork,
    DiscreteDualNetworkSettings,
)

#: Agreement with proxqp (as test_qp's: interior-point and ADMM backends stop at their
#: tolerances, active-set backends are exact).
NETWORKS = ("dual_network", "dual_network_discrete", "lvi_pdnn", "simplified_dual_network")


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
