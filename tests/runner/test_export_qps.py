"""`torqueopt export-qps` (`runner/export_qps.py`): the step QPs as qpsolvers files, their
reference solutions and the qpbenchmark test set, loaded back and solved."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import qpsolvers
from conftest import one_error_line, reference, runner, torque_problems

from torqueopt_cli.cli import app
from torqueopt_cli.docgen.qpbench import load_exported_test_set
from torqueopt_cli.runner.export_qps import (
    TEST_SET_MODULE,
    load_reference,
    reference_solution,
    residuals,
    to_qpsolvers,
)

ROOT = Path(__file__).resolve().parents[2]

#: The paper's line with limits and torque rows, short, and a scenario whose name is too
#: long for a file name as it is.
CONFIG = """
name = "export"
[robot]
name = "puma560"
rotor_inertia = true
[simulation]
dt = 1e-3
duration = 0.2
[joint_limits]
mu = 20.0
eta = 0.9
[torque_limits]
enabled = true
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.30, direction = [1.0, 1.0, 1.0], duration = 10.0 }
[[scenarios]]
name = "{long}"
trajectory = { kind = "circle", radius = 0.10, duration = 10.0 }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "qp:daqp"
""".replace("{long}", "c" * 100)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    config = root / "export.toml"
    config.write_text(CONFIG)
    out = root / "set"
    result = runner.invoke(app, ["export-qps", str(config), "--every", "50", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, config


def test_export_round_trip(exported):
    """Every exported problem, loaded back through qpsolvers and solved by another backend
    than the reference's (proxqp) and the run's (daqp), gives the reference solution."""
    out, _ = exported
    manifest = pd.read_csv(out / "manifest.csv")
    assert len(manifest) == 2 * 5  # steps 0, 50, 100, 150, 200 of each scenario
    from torqueopt_cli.runner.export_qps import MANIFEST_COLUMNS

    assert list(manifest.columns) == list(MANIFEST_COLUMNS)  # as declared for an empty one
    solver = next(s for s in ("quadprog", "piqp", "clarabel") if s in qpsolvers.available_solvers)
    for row in manifest.itertuples():
        problem = qpsolvers.Problem.load(str(out / "problems" / f"{row.problem}.npz"))
        assert problem.G is not None and problem.lb is not None  # torque rows and bounds
        assert problem.A.shape == (3, 6)
        ref = load_reference(out, row.problem)
        sol = qpsolvers.solve_problem(problem, solver)
        assert sol.found
        scale = 1.0 + np.abs(ref["x"]).max()
        assert np.abs(sol.x - ref["x"]).max() < 1e-7 * scale, row.problem
        cost = 0.5 * ref["x"] @ problem.P @ ref["x"] + problem.q @ ref["x"]
        assert abs(cost - ref["cost"]) < 1e-12
        assert row.primal_residual < 1e-9 and row.dual_residual < 1e-9


def test_export_names_stay_inside(exported):
    """A scenario name that is not a safe file name becomes one (the project's helper)."""
    out, _ = exported
    names = sorted(p.name for p in (out / "problems").iterdir())
    assert len(names) == 10
    assert all("/" not in n and not n.startswith(".") for n in names)
    assert sum(n.startswith("c" * 83 + "+") and len(n) == 96 + 12 for n in names) == 5


def _qpbenchmark_load(folder):
    """qpbenchmark's own loader of a test set, in a process that may have loaded another
    export's module (it imports the module by name from a folder it appends to sys.path)."""
    from qpbenchmark.benchmark import load_test_set

    name = TEST_SET_MODULE.removesuffix(".py")
    path = list(sys.path)
    sys.modules.pop(name, None)
    try:
        return load_test_set(str(folder / TEST_SET_MODULE))
    finally:
        sys.path[:] = path
        sys.modules.pop(name, None)


def test_a_second_export_in_one_process_is_its_own_set(exported, tmp_path):
    """docgen.qpbench loads each export's problems, whichever export a process loaded first."""
    pytest.importorskip("qpbenchmark")
    out, _ = exported
    committed = ROOT / "results" / "qpbench" / "steps"
    first = load_exported_test_set(committed)
    second = load_exported_test_set(out)
    assert sorted(p.name for p in second) == sorted(pd.read_csv(out / "manifest.csv")["problem"])
    assert {p.name for p in first}.isdisjoint(p.name for p in second)


def test_export_is_a_qpbenchmark_test_set(exported):
    """qpbenchmark's own loader finds the test set and its problems."""
    pytest.importorskip("qpbenchmark")
    out, _ = exported
    test_set = _qpbenchmark_load(out)
    names = [p.name for p in test_set]
    assert names == sorted(pd.read_csv(out / "manifest.csv")["problem"])
    assert test_set.title and "default" in test_set.tolerances


def test_export_refuses_existing_and_bad_method(exported, tmp_path):
    out, config = exported
    result = runner.invoke(app, ["export-qps", str(config), "--out", str(out)])
    one_error_line(result, str(out), "--force")
    result = runner.invoke(app, ["export-qps", str(config), "--method", "pseudoinverse",
                                 "--out", str(tmp_path / "x")])  # fmt: skip
    one_error_line(result, "--method", "pseudoinverse")
    result = runner.invoke(app, ["export-qps", str(config), "--method", "nope",
                                 "--out", str(tmp_path / "x")])  # fmt: skip
    one_error_line(result, "--method", "nope", "pseudoinverse, qp:daqp")
    assert not (tmp_path / "x").exists()


def test_export_never_replaces_its_input(tmp_path):
    """export-qps RESULTS --out RESULTS --force (or an --out holding the input) is refused
    before anything is written: it replaced the results directory being exported."""
    results = tmp_path / "res"
    config = tmp_path / "export.toml"
    config.write_text(CONFIG.replace("duration = 0.2", "duration = 0.01"))
    result = runner.invoke(app, ["run", str(config), "--out", str(results), "-q"])
    assert result.exit_code == 0, result.output
    before = sorted(p.name for p in results.iterdir())
    assert "summary.csv" in before
    for source, out in ((results, results), (results / "config.toml", results),
                        (results, tmp_path)):  # fmt: skip
        result = runner.invoke(app, ["export-qps", str(source), "--out", str(out), "--force",
                                     "--every", "1000"])  # fmt: skip
        one_error_line(result, str(out), "holds the input", "--out")
    assert sorted(p.name for p in results.iterdir()) == before


def test_reference_hand_built():
    """min ½‖x‖² s.t. x₀ + x₁ + x₂ = 3, x₀ ≤ 0.5, x₁ ≤ 1: x = (0.5, 1, 1.5), y = −1.5,
    the bound's multiplier 1 and the row's 0.5, found exactly on the active set."""
    problem = qpsolvers.Problem(
        np.eye(3), np.zeros(3), np.array([[0.0, 1.0, 0.0]]), np.array([1.0]),
        np.ones((1, 3)), np.array([3.0]), np.full(3, -10.0), np.array([0.5, 10.0, 10.0]),
    )  # fmt: skip
    sol, how = reference_solution(problem)
    assert how == "active-set KKT"
    np.testing.assert_allclose(sol.x, [0.5, 1.0, 1.5], atol=1e-15)
    np.testing.assert_allclose(sol.y, [-1.5], atol=1e-14)
    np.testing.assert_allclose(sol.z, [0.5], atol=1e-14)
    np.testing.assert_allclose(sol.z_box, [1.0, 0.0, 0.0], atol=1e-14)
    assert max(residuals(sol)) < 1e-14


def test_reference_refuses_an_active_set_with_a_wrong_sign(monkeypatch):
    """min 5‖x‖² s.t. x₀ = 0, x₁ ≤ 1, −5 ≤ x ≤ 5: the optimum is x = 0, nothing active.
    proxqp's answer (x = 0) with a stray z = 5e-9 on x₁ ≤ 1 puts that row in the active
    set; its KKT equations give x = (0, 1) with z = −10, and zero residuals and gap all
    the same (they do not see z's sign): it must not be the reference (it was, cost 5
    instead of 0); proxqp's own answer, within the tolerance, is. (A stray z_box puts
    x₁ on the bound with z_box on the other side, which the gap already shows.)"""
    import torqueopt_cli.runner.export_qps as qp_export

    problem = qpsolvers.Problem(
        10.0 * np.eye(2), np.zeros(2), np.array([[0.0, 1.0]]), np.array([1.0]),
        np.array([[1.0, 0.0]]), np.array([0.0]), np.full(2, -5.0), np.full(2, 5.0),
    )  # fmt: skip
    for z, z_box in (([5e-9], [0.0, 0.0]), ([0.0], [0.0, 1.5e-9])):
        stray = qpsolvers.Solution(problem)
        stray.found, stray.x, stray.y = True, np.zeros(2), np.zeros(1)
        stray.z, stray.z_box = np.array(z), np.array(z_box)
        monkeypatch.setattr(qp_export, "_proxqp", lambda _p, s=stray: s)
        sol, how = reference_solution(problem)
        assert how == "proxqp"
        np.testing.assert_array_equal(sol.x, [0.0, 0.0])


def test_reference_with_binding_torque_rows(puma):
    """On step problems whose torque rows bind, the reference is the exact KKT solution of
    its active set and agrees with proxqp's own API at 1e-12."""
    problems = torque_problems(puma, 8, tight=True)
    assert problems
    for p in problems:
        qp = to_qpsolvers(p)
        sol, _ = reference_solution(qp)
        assert np.abs(sol.x - reference(p)).max() < 1e-8
        assert max(residuals(sol)) < 1e-9


def test_qpbenchmark_runs_it_and_the_table(exported, tmp_path):
    """qpbenchmark's own run on the exported set (one solver, default settings), then the
    docs/export.md's table from its results beside torqueopt's run of the same config."""
    pytest.importorskip("qpbenchmark")
    from qpbenchmark.results import Results
    from qpbenchmark.run import run

    from torqueopt_cli.docgen.qpbench import tables

    out, config = exported
    csv = tmp_path / "qpbench.csv"
    test_set = _qpbenchmark_load(out)
    results = Results(str(csv), test_set)
    run(test_set, results, only_settings="default", only_solver="proxqp")
    frame = pd.read_csv(csv)
    assert len(frame) == 10 and frame["found"].all()
    assert (frame["primal_residual"] < test_set.tolerances["default"].primal).all()
    ours = tmp_path / "ours"
    result = runner.invoke(app, ["run", str(config), "-o", str(ours), "-q"])
    assert result.exit_code == 0, result.output
    text = tables(out, csv, [ours])
    assert "| proxqp | 100.0 |" in text  # success rate at default settings
    assert "| proxqp | 100.0 |" in text.split("Default settings, per backend")[1]
    assert "2/2" in text  # torqueopt's runs completed
    assert text.count("measured on CPU: ") == 2


def test_export_from_a_results_directory(exported, tmp_path):
    """A results directory's resolved config.toml reruns the same runs: the same problems
    (bit for bit along daqp; proxqp's θ̈ is not bit-reproducible across processes)."""
    out, config = exported
    results = tmp_path / "res"
    result = runner.invoke(app, ["run", str(config), "-o", str(results), "-q", "--no-timeseries"])
    assert result.exit_code == 0, result.output
    again = tmp_path / "again"
    args = ["export-qps", str(results), "--every", "50", "--out", str(again), "-q"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in (out / "problems").iterdir())
    assert names == sorted(p.name for p in (again / "problems").iterdir())
    for name in names:
        a = qpsolvers.Problem.load(str(out / "problems" / name))
        b = qpsolvers.Problem.load(str(again / "problems" / name))
        for key in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    result = runner.invoke(app, ["export-qps", str(tmp_path), "--out", str(tmp_path / "x")])
    one_error_line(result, "config.toml")


def test_an_export_of_no_problem_has_a_manifest_with_its_header(tmp_path):
    """Torque limits no θ̈ can meet at the first step: the run is infeasible there, nothing
    is exported, and manifest.csv still has its columns (pandas reads it as empty)."""
    from torqueopt_cli.runner.export_qps import MANIFEST_COLUMNS

    config = tmp_path / "none.toml"
    config.write_text(
        'name = "none"\n[simulation]\ndt = 0.05\nduration = 0.1\n'
        "[torque_limits]\nenabled = true\nmax = [0.01, 0.01, 0.01, 0.01, 0.01, 0.01]\n"
        '[[scenarios]]\nname = "line"\ntrajectory = { kind = "line", length = 0.01 }\n'
        '[[methods]]\nname = "qp:daqp"\n'
    )
    out = tmp_path / "set"
    result = runner.invoke(app, ["export-qps", str(config), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    manifest = pd.read_csv(out / "manifest.csv")
    assert list(manifest.columns) == list(MANIFEST_COLUMNS) and manifest.empty
    runs = pd.read_csv(out / "runs.csv")
    assert runs.loc[0, "status"] == "infeasible" and runs.loc[0, "exported"] == 0
