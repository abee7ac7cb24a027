"""Results format: Parquet and CSV time series (bit-exact), the schema version and its
documentation, the packages in metadata.json, and a rerun from the written config.toml."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import one_error_line
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from torqueopt_cli.api import load_results
from torqueopt_cli.cli import app
from torqueopt_cli.docgen import schema as schema_doc
from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.methods import METHODS, get_method_class
from torqueopt_cli.store import columns, provenance, schema
from torqueopt_cli.store.folder import expand_results
from torqueopt_cli.store.readers import read_summary
from torqueopt_cli.store.schema import TIMING_COLUMNS
from torqueopt_cli.store.timeseries import (
    TIMESERIES_FORMATS,
    read_timeseries,
    timeseries_columns,
    write_timeseries,
)

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]

SMALL = """
name = "small"
[simulation]
dt = 0.02
duration = 0.2
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.2 }
[[methods]]
name = "dual_network"
[[methods]]
name = "qp:proxqp"
"""


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def bits(column: pd.Series) -> np.ndarray:
    """The exact content of a column: float64 as its bit pattern, int64 as is."""
    values = column.to_numpy()
    return values.view(np.uint64) if values.dtype == np.float64 else values


def assert_bit_identical(a: pd.DataFrame, b: pd.DataFrame, nan_bits: bool = True) -> None:
    """Same columns, dtypes and values bit for bit (a NaN's bits too unless `nan_bits` is
    false: CSV writes every NaN as an empty field)."""
    assert list(a.columns) == list(b.columns) and list(a.dtypes) == list(b.dtypes)
    for col in a.columns:
        x, y = bits(a[col]), bits(b[col])
        if not nan_bits and a[col].dtype == np.float64:
            nan = np.isnan(a[col].to_numpy())
            assert np.array_equal(nan, np.isnan(b[col].to_numpy())), col
            x, y = x[~nan], y[~nan]
        assert np.array_equal(x, y), col


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("fmt")
    (root / "small.toml").write_text(SMALL)
    res = invoke("run", root / "small.toml", "--out", root / "res", "-q")
    assert res.exit_code == 0, res.output
    return root / "res"


floats = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True, width=64)


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.lists(floats, min_size=2, max_size=2), min_size=1, max_size=12),
       fmt=st.sampled_from(TIMESERIES_FORMATS))  # fmt: skip
def test_time_series_round_trip_bit_for_bit(tmp_path_factory, values, fmt):
    """Every float64 (NaN, ±0, ±inf, subnormals) and int64 comes back exactly, either format."""
    cols = timeseries_columns(1)
    rows = len(values)
    data = {c: np.array([v[i % 2] for v in values], dtype=float) for i, c in enumerate(cols)}
    data["t_s"] = np.arange(rows) * 0.001  # a time must be finite
    data["solve_time_ns"] = np.arange(rows, dtype=np.int64) * 7919
    frame = pd.DataFrame(data)
    path = tmp_path_factory.mktemp("ts") / f"x.{fmt}"
    write_timeseries(path, frame)
    assert_bit_identical(read_timeseries(path, 1), frame, nan_bits=fmt == "parquet")


def test_run_writes_parquet_and_both_formats_read_the_same(run_dir, tmp_path):
    files = sorted(p.name for p in (run_dir / "timeseries").iterdir())
    assert files == ["line__dual_network.parquet", "line__qp-proxqp.parquet"]
    # The same series as CSV (older results, --timeseries csv) reads back identically.
    as_csv = tmp_path / "csv"
    shutil.copytree(run_dir, as_csv)
    for path in sorted((as_csv / "timeseries").iterdir()):
        write_timeseries(path.with_suffix(".csv"), pd.read_parquet(path))
        path.unlink()
    a, b = load_results(run_dir), load_results(as_csv)
    assert list(a.timeseries) == list(b.timeseries) == [("line", "dual_network"),
                                                        ("line", "qp:proxqp")]  # fmt: skip
    for run in a.timeseries:
        assert_bit_identical(a.timeseries[run], b.timeseries[run])
        assert len(a.timeseries[run]) == 11
    for folder in (run_dir, as_csv):  # plot and compare --plot read either
        copy = tmp_path / f"plot_{folder.name}"
        shutil.copytree(folder, copy)
        assert invoke("plot", copy, "--format", "png", "--kind", "joints").exit_code == 0
        assert (copy / "figures" / "line_joints.png").is_file()


def test_csv_on_request_from_the_command_line_and_the_config(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL.replace("[[scenarios]]", 'timeseries_format = "csv"\n[[scenarios]]', 1))
    assert invoke("run", cfg, "-o", tmp_path / "a", "-q").exit_code == 0
    assert {p.suffix for p in (tmp_path / "a" / "timeseries").iterdir()} == {".csv"}
    # The option wins over the config.
    assert invoke("run", cfg, "-o", tmp_path / "b", "-q", "--timeseries", "parquet").exit_code == 0
    assert {p.suffix for p in (tmp_path / "b" / "timeseries").iterdir()} == {".parquet"}
    one_error_line(invoke("run", cfg, "-o", tmp_path / "c", "--timeseries", "xml"),
                   "--timeseries", "'xml'", "parquet or csv")  # fmt: skip
    assert not (tmp_path / "c").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace("[[scenarios]]", 'timeseries_format = "hdf"\n[[scenarios]]', 1))
    one_error_line(invoke("run", bad, "-o", tmp_path / "d"), "simulation.timeseries_format")


def test_malformed_parquet_is_a_one_line_error(run_dir, tmp_path):
    res = tmp_path / "res"
    shutil.copytree(run_dir, res)
    path = res / "timeseries" / "line__qp-proxqp.parquet"
    path.write_bytes(b"PAR1 not really parquet")
    one_error_line(invoke("plot", res), "line__qp-proxqp.parquet", "not a readable Parquet file")
    frame = pd.read_parquet(run_dir / "timeseries" / "line__qp-proxqp.parquet")
    frame["q2_rad"] = "abc"
    frame.to_parquet(path)
    one_error_line(invoke("plot", res), "line__qp-proxqp.parquet", "column 'q2_rad'")
    with pytest.raises(ResultsError, match="column 'q2_rad'"):
        load_results(res).timeseries["line", "qp:proxqp"]


@pytest.mark.parametrize("version", [None, 1, 2])
def test_schema_versions_read(run_dir, tmp_path, version):
    res = tmp_path / "res"
    shutil.copytree(run_dir, res)
    meta = json.loads((res / "metadata.json").read_text())
    assert meta["schema_version"] == schema.SCHEMA_VERSION == 2
    if version is None:  # results written before the field existed
        del meta["schema_version"]
    else:
        meta["schema_version"] = version
    (res / "metadata.json").write_text(json.dumps(meta))
    assert len(read_summary(res)[0]) == 2
    assert invoke("compare", res).exit_code == 0


def test_committed_results_are_read(tmp_path):
    """The committed results/paper (schema 1, CSV time series written by the previous main)."""
    for folder in expand_results([ROOT / "results" / "paper"]):
        loaded = load_results(folder)
        assert loaded.metadata.get("schema_version", 1) in schema.READABLE_SCHEMA_VERSIONS
        assert len(loaded.summary)


@pytest.mark.parametrize("version", [3, 99])
def test_newer_schema_is_refused_in_one_line(run_dir, tmp_path, version):
    res = tmp_path / "res"
    shutil.copytree(run_dir, res)
    meta = json.loads((res / "metadata.json").read_text())
    meta["schema_version"] = version
    (res / "metadata.json").write_text(json.dumps(meta))
    for command in (("compare", res), ("plot", res)):
        one_error_line(invoke(*command), str(res / "metadata.json"), f"version {version}",
                       "versions 1–2", "newer")  # fmt: skip
    with pytest.raises(ResultsError, match=f"version {version} is newer"):
        load_results(res)


def test_the_documented_schema_is_the_declared_one():
    text = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    assert schema_doc.check(text) == [], (
        "run: python -m torqueopt_cli.docgen.schema docs/results.md"
    )
    assert schema_doc.rewrite(text) == text


def test_every_time_series_column_is_declared(run_dir):
    """The columns runs write match `columns.TIMESERIES`, and every required pattern occurs."""
    seen = set()
    for run, frame in load_results(run_dir).timeseries.items():
        for col in frame.columns:
            pattern = columns.timeseries_column(col)
            seen.add(pattern)
            declared = columns.TIMESERIES[pattern]
            assert declared.kind != "int" or frame[col].dtype == np.int64, (run, col)
            if pattern == "<state>":
                assert run[1] == "dual_network", col  # only a stateful method has more
    required = {k for k, c in columns.TIMESERIES.items() if not c.optional}
    assert required <= seen and "<state>" in seen and "xi_lower<i>_rad_s2" in seen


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


def test_resolved_settings_are_a_fixed_point_for_every_method():
    """Validating a method's resolved settings and resolving again changes nothing."""
    for name in METHODS:
        cls = get_method_class(name, "test")
        resolved = cls.resolved_settings(cls.Settings())
        assert cls.resolved_settings(cls.Settings.model_validate(resolved)) == resolved, name


def test_rerun_from_the_written_config_is_the_same_run(tmp_path):
    """config.toml spells out every default, so a run from it gives the same summary."""
    cfg = tmp_path / "all.toml"
    methods = "".join(f'[[methods]]\nname = "{m}"\n' for m in METHODS)
    cfg.write_text(SMALL.split("[[methods]]")[0] + methods + '[[methods]]\nname = "dual_network"\n'
                   'label = "dn_c5"\nc = 1e-5\n')  # fmt: skip
    first, second = tmp_path / "first", tmp_path / "second"
    assert invoke("run", cfg, "-o", first, "-q", "--no-timeseries").exit_code == 0
    written = tomllib.loads((first / "config.toml").read_text())
    entries = {m.get("label", m["name"]): m for m in written["methods"]}
    assert entries["dual_network"]["c"] == 1e-6 and "tol" in entries["dual_network"]
    assert entries["dn_c5"]["c"] == 1e-5 and entries["dn_c5"]["name"] == "dual_network"
    assert entries["qp:proxqp"]["solver_options"]["eps_abs"] == 1e-10
    assert entries["qp:osqp"]["solver_options"]["max_iter"] == 200000
    res = invoke("run", first / "config.toml", "-o", second, "-q", "--no-timeseries")
    assert res.exit_code == 0, res.output
    assert (second / "config.toml").read_text() == (first / "config.toml").read_text()
    a, _ = read_summary(first)
    b, _ = read_summary(second)
    keep = [c for c in a.columns if c not in TIMING_COLUMNS]
    pd.testing.assert_frame_equal(a[keep], b[keep])


def test_a_plant_runs_columns_are_declared(tmp_path):
    cfg = tmp_path / "plant.toml"
    cfg.write_text(SMALL.replace('[[methods]]\nname = "dual_network"\n', "")
                   + "[plant]\nenabled = true\npayload_mass = 1.0\n")  # fmt: skip
    assert invoke("run", cfg, "-o", tmp_path / "r", "-q").exit_code == 0
    frame = load_results(tmp_path / "r").timeseries["line", "qp:proxqp"]
    patterns = {columns.timeseries_column(c) for c in frame.columns}
    assert "tau_applied<i>_Nm" in patterns and "<state>" not in patterns
