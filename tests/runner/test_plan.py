"""Planning and running a config (`runner/`: plan, case, memory, execute): jobs, the memory
budget, the resolved config and the run's metadata."""

from __future__ import annotations

import hashlib
import json
import os
import tomllib

import numpy as np
import pandas as pd
import pytest
from conftest import (
    LONG_TOML,
    PATHS_SMALL,
    ROBOT_TOML,
    SMALL,
    TINY_TOML,
    _chain_urdf,
    _complete,
    _OddMultipliers,
    _text_config,
    _valid_plan,
    _write,
    invoke,
    one_error_line,
    runner,
    tiny,
)

from torqueopt_cli import methods
from torqueopt_cli.cli import app
from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.methods import METHODS
from torqueopt_cli.runner.execute import run_plan
from torqueopt_cli.runner.plan import make_plan
from torqueopt_cli.store.readers import read_summary
from torqueopt_cli.store.schema import SUMMARY_COLUMNS, TIMING_COLUMNS


def test_parallel_run_gives_the_serial_results(small_config, tmp_path):
    """--jobs 2 runs the cases in worker processes: the same rows, order and time series."""
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    assert runner.invoke(app, ["run", str(small_config), "-o", str(serial), "-q"]).exit_code == 0
    result = runner.invoke(app, ["run", str(small_config), "-o", str(parallel), "-q", "-j", "2"])
    assert result.exit_code == 0, result.output
    cols = [c for c in SUMMARY_COLUMNS if c not in TIMING_COLUMNS]
    a, b = pd.read_csv(serial / "summary.csv"), pd.read_csv(parallel / "summary.csv")
    pd.testing.assert_frame_equal(a[cols], b[cols])
    names = sorted(p.name for p in (serial / "timeseries").iterdir())
    assert names == sorted(p.name for p in (parallel / "timeseries").iterdir()) and len(names) == 6
    for name in names:
        x = pd.read_parquet(serial / "timeseries" / name).drop(columns="solve_time_ns")
        y = pd.read_parquet(parallel / "timeseries" / name).drop(columns="solve_time_ns")
        pd.testing.assert_frame_equal(x, y)


def test_automatic_jobs_only_for_large_runs(small_config):
    from torqueopt_cli.core.loading import load_config
    from torqueopt_cli.runner.execute import PARALLEL_MIN_STEPS, auto_jobs, total_steps
    from torqueopt_cli.runner.plan import make_plan

    small = make_plan(load_config(small_config))
    assert total_steps(small) == 6 * 50 < PARALLEL_MIN_STEPS and auto_jobs(small) == 1
    paper = make_plan(load_config("configs/paper/line_limits.toml"))
    assert total_steps(paper) == len(paper.methods) * 10_000 >= PARALLEL_MIN_STEPS
    assert auto_jobs(paper) == min(os.cpu_count() or 1, len(paper.cases))


QP_BACKENDS = [
    n for n in __import__("torqueopt_cli.methods").methods.METHODS if n.startswith("qp:")
]


@pytest.mark.parametrize("name", QP_BACKENDS)
def test_a_misspelt_solver_option_is_a_configone_error_line(tmp_path, name):
    # validate said ok; each run then failed at its first step (HiGHS: silently ignored).
    data = tiny(methods=[{"name": name, "solver_options": {"eps_absolute_typo": 1e-3}}])
    line = one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))
    assert f"methods ({name}).solver_options" in line and "eps_absolute_typo" in line


#: Per backend: an option it has with a value of the wrong type, and one that is right.
WRONG_AND_RIGHT = {
    "osqp": ({"eps_abs": "x"}, {"eps_abs": 1e-8, "polishing": True, "max_iter": 1000}),
    "proxqp": ({"eps_abs": "x"}, {"eps_abs": 1e-9, "check_duality_gap": True}),
    "piqp": ({"eps_abs": "x"}, {"eps_abs": 1e-9, "max_iter": 200}),
    "clarabel": ({"tol_feas": "x"}, {"tol_feas": 1e-9, "max_iter": 100}),
    "highs": ({"time_limit": "x"}, {"time_limit": 10.0}),
    "daqp": ({"primal_tol": "x"}, {"primal_tol": 1e-8}),
    "quadprog": (None, None),  # no options at all
}


@pytest.mark.parametrize("api", ["native", "qpsolvers"])
@pytest.mark.parametrize("backend", sorted(WRONG_AND_RIGHT))
def test_bad_solver_options_are_one_line_naming_the_option_and_the_backend(tmp_path, backend,
                                                                           api):  # fmt: skip
    """OSQP said ``TypeError: (): incompatible function arguments. The following argument
    types are supported:``, proxsuite ``AttributeError: 'Settings' object has no attribute``;
    piqp and HiGHS on qpsolvers' path ignored an unknown option. Every backend now names
    the option and itself, in one line, on either path."""
    name = f"qp:{backend}"

    def line(options):
        data = tiny(methods=[{"name": name, "api": api, "solver_options": options}])
        return one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))

    got = line({"nonsense": 1})
    assert f"methods ({name}).solver_options.nonsense: {backend} has no option 'nonsense'" in got
    wrong, right = WRONG_AND_RIGHT[backend]
    if wrong is None:
        return
    (key,) = wrong
    got = line(wrong)
    assert f"solver_options.{key}: {backend} " in got and "(got 'x')" in got, got
    assert "incompatible function arguments" not in got and "Error:" not in got, got
    data = tiny(methods=[{"name": name, "api": api, "solver_options": right}])
    result = runner.invoke(app, ["validate", str(_write(tmp_path, data))])
    assert result.exit_code == 0, result.output


def test_a_boolean_for_a_number_option_is_refused(tmp_path):
    # pybind took eps_abs = true as a tolerance of 1.0
    data = tiny(methods=[{"name": "qp:proxqp", "solver_options": {"eps_abs": True}}])
    got = one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))
    assert "solver_options.eps_abs: proxqp takes a number for eps_abs, not a boolean" in got


def test_every_profile_s_options_pass_the_option_check():
    """The options torqueopt sets itself (each accuracy profile's, the row defaults) pass:
    a resolved config.toml spells them out and must run again."""
    from torqueopt_cli.methods.accuracy import PROFILES, qp_options
    from torqueopt_cli.methods.qp import DEFAULT_OPTIONS, ROW_OPTIONS
    from torqueopt_cli.methods.qp.options import option_problem

    for backend in WRONG_AND_RIGHT:
        for profile in PROFILES:
            options, rows = qp_options(backend, profile, DEFAULT_OPTIONS, ROW_OPTIONS)
            for key, value in {**options, **rows}.items():
                assert option_problem(backend, key, value) is None, (backend, profile, key)


@pytest.mark.parametrize("method", ["dual_network", "lvi_pdnn", "simplified_dual_network"])
def test_an_initial_state_of_the_wrong_size_names_the_file_and_the_entry(tmp_path, method):
    # It said "methods.dual_network.u0: …", without the config file, unlike every other error.
    path = _text_config(tmp_path, TINY_TOML + f"[[methods]]\nname = '{method}'\nu0 = [1.0, 2.0]\n")
    for args in (["validate"], ["run", "-o", str(tmp_path / "o")]):
        error = one_error_line(runner.invoke(app, [*args, str(path)]))
        assert error.startswith(f"error: {path}: methods ({method}).u0: needs "), error


def test_a_results_config_of_a_relative_urdf_reruns_from_the_results_folder(tmp_path):
    # config.toml kept robot.name = "arm.urdf", relative to the first config's folder, and
    # was read against the results folder: 'URDF file does not exist (got out/arm.urdf)'.
    (tmp_path / "arm.urdf").write_text(_chain_urdf(4, "arm"))
    path = _text_config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task="position"))
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(path), "-o", str(out), "-q"])
    assert result.exit_code == 0, result.output
    written = tomllib.loads((out / "config.toml").read_text(encoding="utf-8"))
    assert written["robot"]["name"] == str((tmp_path / "arm.urdf").resolve())
    again = runner.invoke(app, ["run", str(out / "config.toml"), "-o", str(tmp_path / "o2")])
    assert again.exit_code == 0, again.output
    first, second = (pd.read_csv(d / "summary.csv") for d in (out, tmp_path / "o2"))
    cols = ["max_position_error_m", "peak_torque_Nm", "torque_cost"]
    pd.testing.assert_frame_equal(first[cols], second[cols])


def test_a_run_too_large_for_memory_is_refused_before_it_starts(tmp_path, no_simulation):
    """4000 s at dt = 1e-4 s (4e7 steps, under the step cap): ~84 GB with Parquet time series,
    ~210 GB with CSV."""
    path = _text_config(tmp_path, LONG_TOML.format(duration="", trajectory="4000.0"))
    out = tmp_path / "o"
    error = one_error_line(runner.invoke(app, ["run", str(path), "-o", str(out)]))
    assert "scenarios.long × pseudoinverse: its records need ~84.2 GB" in error
    assert "raise the limit with --max-memory GB" in error and "--no-timeseries" in error
    error = one_error_line(runner.invoke(app, ["run", str(path), "-o", str(out), "--timeseries",
                                               "csv"]))  # fmt: skip
    assert "scenarios.long × pseudoinverse: its records need ~210 GB" in error
    error = one_error_line(
        runner.invoke(app, ["run", str(path), "-o", str(out), "--no-timeseries",
                            "--max-memory", "40"])
    )  # fmt: skip
    assert "need ~52.8 GB, above the memory limit of 40 GB (--max-memory)" in error
    assert "--no-timeseries" not in error
    error = one_error_line(runner.invoke(app, ["validate", str(path), "--max-memory", "60"]))
    assert "~84.2 GB, above the memory limit of 60 GB" in error
    result = runner.invoke(app, ["validate", str(path), "--max-memory", "300"])
    assert result.exit_code == 0, result.output
    assert not out.exists()


def test_runs_at_once_count_together(tmp_path, monkeypatch, no_simulation):
    """-j N holds N runs' records at once: refused past the limit; the default -j fits it."""
    from torqueopt_cli.core.loading import load_config
    from torqueopt_cli.runner import execute as execute_module
    from torqueopt_cli.runner import memory as memory_module

    text = LONG_TOML.format(duration="", trajectory="60.0")
    path = _text_config(tmp_path, text + "[[methods]]\nname = 'null_space'\n")
    plan = make_plan(load_config(path))
    sizes = [b for _, b in memory_module.case_bytes(plan, False)]
    assert len(sizes) == 2 and sizes[0] == sizes[1]
    limit_gb = 1.5 * sizes[0] / 1e9  # one run fits, not two
    args = ["run", str(path), "-o", str(tmp_path / "o"), "--no-timeseries"]
    error = one_error_line(runner.invoke(app, [*args, "-j", "2", "--max-memory", str(limit_gb)]))
    assert "2 runs at once (--jobs 2) need ~" in error
    assert "run at most 1 at once (--jobs 1)" in error
    monkeypatch.setattr(execute_module.os, "cpu_count", lambda: 8)
    assert execute_module.auto_jobs(plan, False, limit_gb) == 1
    assert execute_module.auto_jobs(plan, False, 2 * limit_gb) == 2
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("method", "settings", "task", "timeseries"),
    [
        ("pseudoinverse", {}, "position", True),  # compiled loop
        ("pseudoinverse", {"timeseries_format": "csv"}, "position", True),
        ("pseudoinverse", {}, "position", False),
        ("qp:daqp", {}, "position", True),  # hybrid loop
        ("dual_network", {"warm_start": True}, "position", True),  # method state recorded
        ("pseudoinverse", {"integrator": "rk4"}, "position", False),
        ("pseudoinverse", {"q0": [0.1, 0.5, -0.5, 0.3, 0.5, 0.2]}, "pose", True),  # Python loop
    ],
)
def test_the_memory_estimate_bounds_a_real_run(tmp_path, method, settings, task, timeseries):
    """The estimate is above the peak of a run (records, metrics, time series), by < 35 %:
    the traced Python memory and, for Parquet, the peak of Arrow's memory pool."""
    import tracemalloc

    import pyarrow as pa

    from torqueopt_cli.runner.case import timeseries_format_of
    from torqueopt_cli.runner.execute import _finish_case
    from torqueopt_cli.runner.memory import run_size

    simulation = {"dt": 1e-3, "duration": 2.0, **settings}
    raw = {
        "robot": {"name": "puma560", "task": task},
        "simulation": {k: v for k, v in simulation.items() if k != "warm_start"},
        "joint_limits": {"reference": "midpoint"},
        "scenarios": [{"name": "l", "trajectory": {"kind": "line", "length": 0.02,
                                                   "duration": 2.0}}],
        "methods": [{"name": method, **({"warm_start": True} if "warm_start" in settings
                                        else {})}],
    }  # fmt: skip
    plan = make_plan(parse_config(raw, "cfg"))
    _finish_case(plan, 0, tmp_path, timeseries)  # compiles what it needs first
    default = pa.default_memory_pool()
    pool = pa.proxy_memory_pool(default)  # its own peak, from 0
    pa.set_memory_pool(pool)
    tracemalloc.start()
    try:
        res = _finish_case(plan, 0, tmp_path, timeseries)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        pa.set_memory_pool(default)
    assert res.row["status"] == "ok" and res.row["steps"] == 2000
    sc = plan.loaded.scenarios[0]
    fmt = timeseries_format_of(sc)
    peak += pool.max_memory()  # Arrow's allocations (the Parquet file), outside tracemalloc
    estimate = run_size(plan, sc, plan.methods[0]).bytes(timeseries, fmt)
    assert peak <= estimate <= 1.35 * peak, (peak, estimate)


def test_run_metadata_records_the_urdf_hash(tmp_path):
    (tmp_path / "arm.urdf").write_text(_chain_urdf(4, "arm"))
    path = _text_config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task="position"))
    result = runner.invoke(app, ["run", str(path), "-o", str(tmp_path / "o"), "-q"])
    assert result.exit_code == 0, result.output
    meta = json.loads((tmp_path / "o" / "metadata.json").read_text())
    urdf = (tmp_path / "arm.urdf").resolve()
    assert meta["inputs"] == {str(urdf): hashlib.sha256(urdf.read_bytes()).hexdigest()}


def test_the_default_memory_limit_honours_a_cgroup_limit(tmp_path, monkeypatch):
    """In a container or batch job limited below the RAM, half of that limit is the default."""
    from torqueopt_cli.runner import memory as memory_module

    v2, v1 = tmp_path / "memory.max", tmp_path / "memory.limit_in_bytes"
    v2.write_text("max\n")  # cgroup v2 without a limit
    v1.write_text("3000000000\n")
    monkeypatch.setattr(memory_module, "CGROUP_LIMITS", (str(v2), str(v1), str(tmp_path / "no")))
    assert memory_module.memory_limit() == (1.5e9, "the default: half of the 3 GB of memory")
    assert memory_module.memory_limit(20.0) == (20e9, "--max-memory")


def test_timeseries_names_of_two_runs_never_collide(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(PATHS_SMALL + '[[methods]]\nname = "pseudoinverse"\nlabel = "qp-daqp"\n')
    res = invoke("run", cfg, "--out", tmp_path / "r", "-q")
    one_error_line(res, "qp:daqp", "qp-daqp", "same time series file")
    assert not (tmp_path / "r").exists()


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


def test_infeasible_ends_only_that_run():
    # μ huge and η tiny: the bounds pin θ̈ near μ(ηθ± − θ) and contradict J θ̈ = r̈_d.
    plan = _valid_plan([{"name": "tight", "trajectory": {"kind": "line", "length": 0.05,
                                                   "duration": 1.0},
                   "joint_limits": {"mu": 1e6, "eta": 0.01}}])  # fmt: skip
    summary, _ = run_plan(plan, None)
    rows = {(r["scenario"], r["method"]): r for r in summary.to_dict("records")}
    failed = rows[("tight", "qp:daqp")]
    assert failed["status"] == "infeasible" and 0 <= failed["failure_time_s"] < 1.0
    assert failed["message"]
    _complete(rows[("line", "qp:daqp")])
    _complete(rows[("line", "pseudoinverse")])
    assert rows[("tight", "pseudoinverse")]["status"] == "ok"  # ignores the bounds


def test_no_equilibrium_ends_only_that_run():
    # The same contradictory bounds: the dual network has no resting point and says so.
    plan = _valid_plan(
        [{"name": "tight", "trajectory": {"kind": "line", "length": 0.05, "duration": 1.0},
          "joint_limits": {"mu": 1e6, "eta": 0.01}}],
        # warm: a cold network's first step is not the QP's answer (`inaccurate`: not _complete)
        methods_list=[{"name": "dual_network", "warm_start": True}, {"name": "pseudoinverse"}],
    )  # fmt: skip
    summary, _ = run_plan(plan, None)
    rows = {(r["scenario"], r["method"]): r for r in summary.to_dict("records")}
    failed = rows[("tight", "dual_network")]
    assert failed["status"] == "no_equilibrium" and 0 < failed["failure_time_s"] < 1.0
    assert "infeasible" in failed["message"]
    _complete(rows[("line", "dual_network")])
    _complete(rows[("tight", "pseudoinverse")])


def test_conditions_that_cannot_be_measured_are_that_rows_error(monkeypatch):
    import torqueopt_cli.runner.case as case_module

    real = case_module.run_conditions

    def fails_for_one(rec, *args, **kwargs):
        if rec.state is not None:  # the stateful plug-in's run only
            raise np.linalg.LinAlgError("Singular matrix")
        return real(rec, *args, **kwargs)

    monkeypatch.setattr(case_module, "run_conditions", fails_for_one)
    monkeypatch.setitem(methods.METHODS, "odd_multipliers", _OddMultipliers)
    monkeypatch.setattr(_OddMultipliers, "form", staticmethod(lambda k, n, m: None))
    plan = _valid_plan(methods_list=[{"name": "odd_multipliers"}, {"name": "pseudoinverse"}])
    summary, _ = run_plan(plan, None)
    rows = summary.set_index("method")
    assert rows.loc["odd_multipliers", "status"] == "error"
    assert rows.loc["odd_multipliers", "message"] == (
        "odd_multipliers: its optimality conditions could not be measured "
        "(LinAlgError: Singular matrix)"
    )
    assert rows.loc["odd_multipliers", "steps"] == rows.loc["pseudoinverse", "steps"]
    _complete(rows.loc["pseudoinverse"])


def test_results_columns_are_stable():
    plan = _valid_plan()
    summary, events = run_plan(plan, None)
    assert list(summary.columns) == list(SUMMARY_COLUMNS)
