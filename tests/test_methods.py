"""Every method against the KKT conditions of (9) and against each other."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import kkt_residual, make_method, reference, step_problems

from torqueopt_cli.core.config import JointLimitsConfig
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.null_space import NullSpace
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse


@pytest.mark.parametrize("name", [n for n in METHODS if not METHODS[n].stateful])
def test_equality_holds(puma, name):
    method = make_method(name)
    for p in step_problems(puma, 10, bounded=METHODS[name].uses_bounds):
        qdd = method.solve(p).qdd
        np.testing.assert_allclose(p.jacobian @ qdd, p.rdd, atol=1e-7)


def test_pseudoinverse_is_the_unbounded_qp(puma):
    pinv = make_method("pseudoinverse")
    for p in step_problems(puma, 20, bounded=False, seed=2):
        np.testing.assert_allclose(pinv.solve(p).qdd, reference(p), atol=1e-8)
        assert kkt_residual(p, pinv.solve(p).qdd) < 1e-9


def test_null_space_minimises_torque_norm(puma):
    """Optimality of min ‖τ‖²: H(Hθ̈ + b) ⟂ null(J); Hollerbach–Suh form = closed form."""
    ns = NullSpace(NullSpace.Settings())
    ns.reset(6, 3)
    literal = NullSpace(NullSpace.Settings(formula="projection"))
    literal.reset(6, 3)
    for p in step_problems(puma, 20, bounded=False, seed=3):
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
    for p in step_problems(puma, 5, bounded=False, seed=4):
        qdd = ns.solve(p).qdd
        np.testing.assert_allclose(p.jacobian @ qdd, p.rdd, atol=1e-9)
        # Optimality of min ‖W(Hθ̈ + b)‖²: the gradient (WH)ᵀW(Hθ̈ + b) is ⟂ null(J).
        N = np.eye(6) - np.linalg.pinv(p.jacobian) @ p.jacobian
        grad = (W @ p.inertia).T @ (W @ (p.inertia @ qdd + p.bias))
        np.testing.assert_allclose(N @ grad, 0.0, atol=1e-10)


def test_pseudoinverse_reports_singular_jacobian(puma):
    from torqueopt_cli.exceptions import StepFailure

    p = step_problems(puma, 1, bounded=False)[0]
    p.jacobian = np.zeros((3, 6))
    with pytest.raises(StepFailure) as info:
        InertiaWeightedPseudoinverse().solve(p)
    assert info.value.status == "singular"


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
    """The ξ± recorded by a run equal μ(ηθ± − θ) evaluated on its own θ (the paper's (8))."""
    from torqueopt_cli.core.config import FeedbackConfig
    from torqueopt_cli.core.trajectories import Line
    from torqueopt_cli.simulation import simulate

    limits = JointLimitsConfig(mu=20.0, eta=0.9)
    rec = simulate(
        puma, Line(puma.tip_position(np.zeros(6)), 0.5, "sin2", 0.05), make_method("qp:daqp"),
        dt=0.01, duration=0.5, q0=np.zeros(6), qd0=np.zeros(6), limits=limits,
        feedback=FeedbackConfig(),
    )  # fmt: skip
    np.testing.assert_allclose(rec.lower, 20.0 * (0.9 * puma.lower - rec.q), rtol=1e-15)
    np.testing.assert_allclose(rec.upper, 20.0 * (0.9 * puma.upper - rec.q), rtol=1e-15)
    assert np.all(rec.qdd >= rec.lower - 1e-9) and np.all(rec.qdd <= rec.upper + 1e-9)
