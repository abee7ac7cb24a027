"""Machine info in reports (`store/provenance.py`): the CPU and solver versions recorded and
shown, and `compare`'s warning when results from different machines are put side by side."""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest
from conftest import runner

from torqueopt_cli.cli import app
from torqueopt_cli.store import provenance
from torqueopt_cli.store.provenance import (
    DEFAULT_PROFILE,
    Machine,
    cpu_model,
    current,
    machine_warning,
    of_metadata,
    profiles_of,
)

CONFIG = """
name = "{name}"
[simulation]
dt = 0.05
duration = 0.1
[[scenarios]]
name = "{name}"
trajectory = {{ kind = "line", length = 0.01 }}
[[methods]]
name = "qp:proxqp"
"""


@pytest.fixture(scope="module")
def two_results(tmp_path_factory):
    """Two results directories of this machine (different scenarios, so both compare)."""
    root = tmp_path_factory.mktemp("machine")
    outs = []
    for name in ("a", "b"):
        config = root / f"{name}.toml"
        config.write_text(CONFIG.format(name=name))
        out = root / f"res_{name}"
        result = runner.invoke(app, ["run", str(config), "-o", str(out), "-q"])
        assert result.exit_code == 0, result.output
        outs.append(out)
    return outs


def _edited(src, dst, **fields):
    """A copy of results directory `src` whose metadata.json has `fields` changed."""
    shutil.copytree(src, dst)
    meta = json.loads((dst / "metadata.json").read_text())
    for key, value in fields.items():
        if isinstance(value, dict):
            meta[key] = {**meta[key], **value}
        else:
            meta[key] = value
    (dst / "metadata.json").write_text(json.dumps(meta))
    return dst


def test_metadata_records_the_cpu(two_results):
    meta = json.loads((two_results[0] / "metadata.json").read_text())
    assert meta["cpu_model"] == cpu_model() and meta["cpu_model"]
    machine = of_metadata(meta)
    assert machine.key == current().key
    assert machine.solvers["proxsuite"] == meta["packages"]["proxsuite"]


def test_compare_same_machine_no_warning(two_results):
    result = runner.invoke(app, ["compare", *map(str, two_results)])
    assert result.exit_code == 0, result.output
    assert "different machines" not in result.stderr
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("Measured on")]
    assert len(lines) == 1  # one machine: one line
    assert cpu_model() in lines[0] and "proxsuite" in lines[0]
    assert f"accuracy profile: {DEFAULT_PROFILE}" in lines[0]


def test_compare_warns_on_different_machines(two_results, tmp_path):
    other = _edited(two_results[1], tmp_path / "other", cpu_model="Imaginary CPU 9000",
                    cpu_count=64)  # fmt: skip
    result = runner.invoke(app, ["compare", str(two_results[0]), str(other)])
    assert result.exit_code == 0, result.output
    warnings = [ln for ln in result.stderr.splitlines() if "different machines" in ln]
    assert len(warnings) == 1
    assert warnings[0].startswith("warning: ")
    assert "Imaginary CPU 9000 (64 cores" in warnings[0] and cpu_model() in warnings[0]
    shown = [ln for ln in result.stdout.splitlines() if "Measured on" in ln]
    assert len(shown) == 2 and any("Imaginary CPU 9000" in ln for ln in shown)  # one per input
    latex = runner.invoke(app, ["compare", str(two_results[0]), str(other), "-f", "latex"])
    assert sum(ln.startswith("% measured on") for ln in latex.stdout.splitlines()) == 2


def test_compare_warns_on_different_solver_versions(two_results, tmp_path):
    other = _edited(two_results[1], tmp_path / "older", packages={"proxsuite": "0.0.1"})
    result = runner.invoke(app, ["compare", str(two_results[0]), str(other)])
    assert result.exit_code == 0, result.output
    lines = [ln for ln in result.stderr.splitlines() if "proxsuite" in ln]
    assert len(lines) == 1 and "0.0.1" in lines[0] and lines[0].startswith("warning: ")
    assert "different machines" not in result.stderr


def test_results_without_cpu_model_do_not_warn(two_results, tmp_path):
    """Results written before the CPU was recorded cannot be told apart: no warning."""
    old = _edited(two_results[1], tmp_path / "old")
    meta = json.loads((old / "metadata.json").read_text())
    del meta["cpu_model"]
    (old / "metadata.json").write_text(json.dumps(meta))
    result = runner.invoke(app, ["compare", str(two_results[0]), str(old)])
    assert result.exit_code == 0, result.output
    assert "different machines" not in result.stderr
    assert "unknown CPU" in result.stdout


def test_machine_warning_and_profiles():
    a, b = Machine("X", 2), Machine("X", 8)
    assert machine_warning([("1", a), ("2", a)]) is None
    assert "X (2 cores) vs X (8 cores)" in machine_warning([("1", a), ("2", b)])
    summary = pd.DataFrame({"accuracy": ["high_accuracy", "high_accuracy", "low_accuracy"]})
    assert profiles_of({}, summary) == ("high_accuracy", "low_accuracy")
    assert profiles_of({"accuracy": "mid_accuracy"}) == ("mid_accuracy",)
    assert profiles_of({}) == (DEFAULT_PROFILE,)


def test_bench_prints_the_machine():
    result = runner.invoke(app, ["bench", "--smoke", "--steps", "60"])
    assert result.exit_code == 0, result.output
    line = next(ln for ln in result.stdout.splitlines() if ln.startswith("measured on"))
    assert cpu_model() in line and "solvers:" in line and "accuracy profile" in line


def test_sweep_report_prints_the_machine(tmp_path):
    config = tmp_path / "grid.toml"
    config.write_text(CONFIG.format(name="g") + '[sweep.grid]\n"joint_limits.mu" = [20, 200]\n')
    out = tmp_path / "sweep"
    result = runner.invoke(app, ["sweep", str(config), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["sweep-report", str(out)])
    assert result.exit_code == 0, result.output
    line = next(ln for ln in result.stdout.splitlines() if ln.startswith("measured on"))
    assert cpu_model() in line and "proxsuite" in line


def test_metadata_lists_the_distributions_that_matter(run_dir, monkeypatch):
    import qpsolvers

    packages = json.loads((run_dir / "metadata.json").read_text())["packages"]
    assert next(iter(packages)) == "torqueopt"
    for name in ("numpy", "pin", "pandas", "pyarrow", "numba", "example-robot-data", "tomli-w",
                 "qpsolvers", "rich"):  # fmt: skip
        assert name in packages, name
    for backend in qpsolvers.available_solvers:
        assert provenance.BACKEND_DISTRIBUTIONS.get(backend, backend) in packages, backend
    assert "pytest" not in packages and "ruff" not in packages  # test tools do not count
    assert "python-dateutil" in packages  # a requirement of a requirement (pandas)

    class FakeEntryPoint:  # a plug-in's distribution: here, one that is installed
        dist = provenance.importlib_metadata.distribution("hypothesis")

    def entry_points(group):
        return [FakeEntryPoint()] if group == provenance.PLUGIN_GROUP else []

    monkeypatch.setattr(provenance.importlib_metadata, "entry_points", entry_points)
    provenance.package_versions.cache_clear()
    try:
        assert "hypothesis" in provenance.package_versions()
    finally:
        monkeypatch.undo()
        provenance.package_versions.cache_clear()
