"""The method registry and the simple methods (`methods/__init__.py`, `base.py`,
`pseudoinverse`, `null_space`, `compiled`): against the KKT conditions of (9) and each other."""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pandas as pd
import pytest
from conftest import (
    _text_config,
    criterion_problems,
    kkt_residual,
    make_method,
    one_error_line,
    reference,
    runner,
    step_problems,
)

from torqueopt_cli import methods
from torqueopt_cli.cli import app
from torqueopt_cli.methods import METHODS, get_method_class
from torqueopt_cli.methods.base import MethodSettings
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


def test_singular_kkt_goes_to_the_python_path():
    """A singular KKT matrix is not solved by the kernel: the Python path raises 'singular'."""
    from torqueopt_cli.methods.base import PSEUDOINVERSE
    from torqueopt_cli.methods.compiled import method_step

    H, b = np.eye(6), np.ones(6)
    qdd = np.zeros(6)
    empty, iempty = np.zeros(0), np.zeros(0, dtype=np.int64)
    args = (np.zeros(6), np.zeros(6), False, 1e-3, empty, empty, iempty, qdd, empty, iempty)
    ok = method_step(PSEUDOINVERSE, H, b, np.eye(3, 6), np.ones(3), *args)
    assert ok[0] == 0 and np.allclose(qdd[:3], 1.0)
    singular = method_step(PSEUDOINVERSE, H, b, np.zeros((3, 6)), np.ones(3), *args)
    assert singular[0] == 1  # FALLBACK: the Python path raises 'singular'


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


TINY = """
[simulation]
dt = 0.05
duration = 0.1
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.1 }
"""


STRICT_BAD = [
    ("dual_network", "c = true", "methods[0].c", "valid number"),
    ("dual_network", "c = '1e-6'", "methods[0].c", "valid number"),
    ("dual_network", "warm_start = 'yes'", "methods[0].warm_start", "valid boolean"),
    ("dual_network", "warm_start = 1", "methods[0].warm_start", "valid boolean"),
    ("dual_network", "compiled = 0", "methods[0].compiled", "valid boolean"),
    ("dual_network", "max_pieces = 1.5", "methods[0].max_pieces", "valid integer"),
    ("dual_network", "u0 = [0, 0, 0, 0, 0, 0, 0, 0, true]", "methods[0].u0[8]", "valid number"),
    ("dual_network", "tol = nan", "methods[0].tol", "finite"),
    ("dual_network", "tol2 = 1e-9", "methods[0].tol2", "did you mean 'tol'"),
    ("dual_network_discrete", "max_iter = '10'", "methods[0].max_iter", "valid integer"),
    ("dual_network_discrete", "warm_start = 'no'", "methods[0].warm_start", "valid boolean"),
    ("dual_network_discrete", "step_factor = inf", "methods[0].step_factor", "finite"),
    (
        "null_space",
        "torque_ranges = [1, 2, 3, 4, 5, true]",
        "methods[0].torque_ranges[5]",
        "valid number",
    ),  # fmt: skip
    ("null_space", "formula = 1", "methods[0].formula", "closed_form"),
    ("qp:daqp", "api = true", "methods[0].api", "native"),
    ("qp:daqp", "solver_options = 1", "methods[0].solver_options", "dictionary"),
]


class _PluginSettings(MethodSettings):
    gain: float = 1.0
    enabled: bool = True


class _Plugin(InertiaWeightedPseudoinverse):
    name = "strict_plugin"
    Settings = _PluginSettings


def _entry_point(name: str, obj) -> importlib.metadata.EntryPoint:
    """A fake installed entry point of the torqueopt.methods group that loads `obj`."""

    class FakeEntryPoint(importlib.metadata.EntryPoint):
        def load(self):
            if isinstance(obj, Exception):
                raise obj
            return obj

    return FakeEntryPoint(name, f"fake_{name}:obj", "torqueopt.methods")


@pytest.fixture
def registry(monkeypatch):
    """The method registry with fresh plug-in bookkeeping (restored afterwards)."""
    monkeypatch.setattr(methods, "METHODS", dict(methods.METHODS))
    monkeypatch.setattr(methods, "PLUGIN_NOTES", [])
    monkeypatch.setattr(methods, "PLUGIN_SOURCES", {})
    monkeypatch.setattr(methods, "PLUGIN_ORIGINS", {})
    return methods


@pytest.mark.parametrize(("method", "line", "where", "reason"), STRICT_BAD)
def test_method_settings_are_strict(tmp_path, method, line, where, reason):
    path = _text_config(tmp_path, TINY + f"[[methods]]\nname = '{method}'\n{line}\n")
    error = one_error_line(runner.invoke(app, ["validate", str(path)]))
    assert f"{path}: {where}:" in error and reason in error


def test_integers_are_still_floats(tmp_path):
    """TOML integers for float settings (c = 1 s, torque ranges in N·m) are accepted."""
    path = _text_config(
        tmp_path,
        TINY
        + "[[methods]]\nname = 'dual_network'\nc = 1\n"
        + "[[methods]]\nname = 'null_space'\ntorque_ranges = [97, 186, 89, 24, 20, 21]\n"
        + "[[methods]]\nname = 'qp:daqp'\nsolver_options = { eps_prox = 0 }\n",
    )
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize(
    ("line", "where"), [("gain = true", "gain"), ("enabled = 'yes'", "enabled"),
                        ("enabled = 1", "enabled"), ("gain = nan", "gain")]
)  # fmt: skip
def test_plugin_settings_are_strict(tmp_path, monkeypatch, line, where):
    monkeypatch.setitem(methods.METHODS, "strict_plugin", _Plugin)
    path = _text_config(tmp_path, TINY + f"[[methods]]\nname = 'strict_plugin'\n{line}\n")
    assert f"methods[0].{where}:" in one_error_line(runner.invoke(app, ["validate", str(path)]))


def test_list_names_where_a_plugin_method_comes_from(monkeypatch, registry):
    class Extra(InertiaWeightedPseudoinverse):
        name = "extra_method"
        description = "a third-party method"

    registry._load_entry_points([_entry_point("extra", Extra)])
    assert registry.method_origin("extra_method") == "plug-in (entry point 'extra': fake_extra:obj)"
    assert registry.method_origin("pseudoinverse") == "built-in"
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    row = next(line for line in result.stdout.splitlines() if "extra_method" in line)
    assert "plug-in (entry point 'extra': fake_extra:obj)" in row


def test_a_plugin_colliding_with_a_builtin_is_reported_and_the_builtin_kept(monkeypatch, registry):
    class Impostor(InertiaWeightedPseudoinverse):
        name = "pseudoinverse"
        description = "an impostor"

    ep = _entry_point("impostor", Impostor)
    monkeypatch.setattr(
        importlib.metadata, "entry_points", lambda group=None: [ep] if group else []
    )
    with pytest.warns(UserWarning, match="entry point 'impostor'.*collides with the built-in"):
        registry._load_entry_points()
    assert registry.METHODS["pseudoinverse"] is InertiaWeightedPseudoinverse
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    notes = [line for line in result.stdout.splitlines() if line.startswith("note:")]
    assert len(notes) == 1
    assert (
        "'impostor' (fake_impostor:obj): method 'pseudoinverse' collides with the built-in"
        in (notes[0])
    )
    assert "an impostor" not in result.stdout


def test_plugins_that_cannot_be_registered_are_reported(monkeypatch, registry):
    class First(InertiaWeightedPseudoinverse):
        name = "shared"

    class Second(InertiaWeightedPseudoinverse):
        name = "shared"

    class LaxSettings(InertiaWeightedPseudoinverse):
        name = "lax"
        Settings = pd.DataFrame

    eps = [
        _entry_point("first", First),
        _entry_point("second", Second),
        _entry_point("notamethod", lambda: {"thing": object}),
        _entry_point("badname", lambda: {"my method": First}),
        _entry_point("lax", LaxSettings),
        _entry_point("crash", ImportError("no module named fake")),
    ]
    with pytest.warns(UserWarning):
        registry._load_entry_points(eps)
    assert registry.METHODS["shared"] is First
    assert not {"thing", "my method", "lax"} & set(registry.METHODS)
    text = "\n".join(registry.PLUGIN_NOTES)
    assert "'second'" in text and "already registered by entry point 'first'" in text
    assert "'thing' is not a Method subclass" in text
    assert "name 'my method' is not letters" in text
    assert "'lax' has Settings that do not subclass MethodSettings" in text
    assert "'crash' (fake_crash:obj) failed: ImportError: no module named fake" in text
    assert len(registry.PLUGIN_NOTES) == 5


def test_resolved_settings_are_a_fixed_point_for_every_method():
    """Validating a method's resolved settings and resolving again changes nothing."""
    for name in METHODS:
        cls = get_method_class(name, "test")
        resolved = cls.resolved_settings(cls.Settings())
        assert cls.resolved_settings(cls.Settings.model_validate(resolved)) == resolved, name
