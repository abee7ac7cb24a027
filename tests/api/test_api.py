"""The Python API (`torqueopt_cli.api`: runs, config, batch, timing, testset, tables, inputs,
held, args, results, figures, sweeps and the package face): the CLI's code and errors."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from conftest import (
    CIRCLE,
    LONG_TOML,
    TINY_TOML,
    _text_config,
    _tiny_config,
    _write,
    _write_args,
    cli,
    one_error_line,
    runner,
    tiny,
)

import torqueopt_cli
import torqueopt_cli as to
from torqueopt_cli import api
from torqueopt_cli import methods as registry
from torqueopt_cli.cli import app
from torqueopt_cli.exceptions import (
    CompareError,
    ConfigError,
    RegistrationError,
    ResultsError,
    TorqueoptError,
    UnknownMethodError,
)
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.runner.memory import run_size
from torqueopt_cli.store.outdir import read_marker
from torqueopt_cli.store.schema import TIMING_COLUMNS

pytestmark = pytest.mark.usefixtures("clean_registry")

ROOT = Path(__file__).resolve().parents[2]


def write_config(path: Path, data: dict) -> Path:
    path.write_text(tomli_w.dumps(data))
    return path


def without_timing(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.drop(columns=[c for c in (*TIMING_COLUMNS, "solve_time_ns") if c in frame])


# --------------------------------------------------------------------------- configs


def test_a_config_from_a_file_or_a_dict_fails_with_the_clis_error(tmp_path):
    bad = tiny(simulation={"dt": -1.0, "duration": 0.1})
    path = write_config(tmp_path / "bad.toml", bad)
    with pytest.raises(ConfigError) as info:
        api.load_config(path)
    line = one_error_line(cli.invoke(app, ["run", str(path), "-q"]))
    assert line == f"error: {info.value}"
    with pytest.raises(ConfigError, match=r"^<dict>: simulation.dt: input should be greater"):
        api.load_config(bad)
    with pytest.raises(ConfigError, match=r"^mine: simulation.dt"):
        api.load_config(bad, name="mine")
    # What `make_plan` checks (the robot's joints, the methods) is checked on load too.
    with pytest.raises(UnknownMethodError, match=r"methods\[0\].name: unknown method"):
        api.load_config(tiny(methods=[{"name": "nope"}]))
    with pytest.raises(ConfigError, match="q0: needs 6 values"):
        api.load_config(tiny(simulation={"q0": [0.0]}))
    with pytest.raises(ConfigError, match="sweep: a config with a .sweep. table"):
        api.load_config(tiny(sweep={"grid": {"simulation.dt": [0.05]}}))
    with pytest.raises(ConfigError, match="config file does not exist"):
        api.load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="expected a TOML file path, a dict or a Config"):
        api.load_config(3)


def test_override_paths_keywords_and_whole_entries_leave_the_original_alone():
    base = api.load_config(tiny(methods=[{"name": "pseudoinverse"}, {"name": "dual_network"}]))
    changed = base.override(
        {"simulation.dt": 0.025, "methods.dual_network.c": 1e-5},
        scenarios__line__trajectory__length=0.02,
        name="changed",
    )
    data = changed.to_dict()
    assert data["simulation"]["dt"] == 0.025 and data["name"] == "changed"
    assert data["methods"][1] == {"name": "dual_network", "c": 1e-5}
    assert data["scenarios"][0]["trajectory"]["length"] == 0.02
    assert changed.plan.methods[1].settings.c == 1e-5
    assert changed.loaded.scenarios[0].steps == 4
    assert base.to_dict() == tiny(methods=[{"name": "pseudoinverse"}, {"name": "dual_network"}])
    whole = base.override(methods=[{"name": "null_space"}])
    assert whole.methods == ["null_space"]
    assert (
        base.override({"scenarios.*.joint_limits.mu": 5.0}).loaded.scenarios[0].joint_limits.mu == 5
    )
    with pytest.raises(ConfigError, match=r"override.simulation.dtt: unknown parameter .*did you "
                       r"mean 'simulation.dt'\?"):  # fmt: skip
        base.override(simulation__dtt=1.0)
    with pytest.raises(ConfigError) as info:
        changed.override({"methods.dual_network.c": "fast"})
    assert str(info.value) == (
        "<dict> (overridden: simulation.dt, methods.dual_network.c, "
        "scenarios.line.trajectory.length, name): methods[1].c: input should be a valid "
        "number (got 'fast')"
    )


# --------------------------------------------------------------------------- runs


def test_run_in_memory_to_a_folder_and_by_the_cli_give_the_same_results(tmp_path):
    data = tiny(methods=[{"name": "pseudoinverse"}, {"name": "dual_network"}])
    tight = {"kind": "line", "length": 0.3, "duration": 0.1}
    limits = {"mu": 1e6, "eta": 0.01}
    data["scenarios"].append({"name": "tight", "trajectory": tight, "joint_limits": limits})
    path = write_config(tmp_path / "tiny.toml", data)
    memory = api.run(path)
    written = api.run(path, out=tmp_path / "api")
    result = cli.invoke(app, ["run", str(path), "--out", str(tmp_path / "cli"), "-q"])
    assert result.exit_code == 0, result.output
    by_cli = api.load_results(tmp_path / "cli")
    assert not memory.events.empty  # `tight` drives joints into their critical areas
    assert memory.path is None and written.path == tmp_path / "api"
    for other in (written, by_cli):
        pd.testing.assert_frame_equal(without_timing(memory.summary), without_timing(other.summary))
        pd.testing.assert_frame_equal(memory.events, other.events)
        assert list(memory.timeseries) == list(other.timeseries)
        for run in memory.timeseries:
            pd.testing.assert_frame_equal(
                without_timing(memory.timeseries[run]), without_timing(other.timeseries[run])
            )
        assert other.config == memory.config
        assert set(other.metadata) == set(memory.metadata)
        assert other.metadata["config_sha256"] == memory.metadata["config_sha256"]
    assert sorted(p.name for p in (tmp_path / "api").iterdir()) == sorted(
        p.name for p in (tmp_path / "cli").iterdir()
    )
    # Counted by verdict: successes, failures, and the runs that ran through but are not
    # successes (pseudoinverse past a limit on `tight`, the cold network's first steps).
    status = list(memory.summary["status"])
    ok, violated, inaccurate = (status.count(s) for s in ("ok", "violated", "inaccurate"))
    failed = 4 - ok - violated - inaccurate
    assert violated >= 1  # pseudoinverse past a limit on `tight`
    apart = "".join(f", {k} {w}" for k, w in ((violated, "violated"), (inaccurate, "inaccurate"))
                    if k)  # fmt: skip
    assert repr(memory) == f"Results('tiny': 4 runs, {ok} ok, {failed} failed{apart}, in memory)"
    assert memory.verdicts == {"ok": ok, "violated": violated, "inaccurate": inaccurate,
                               "failed": failed}  # fmt: skip
    assert type(memory.summary["status"][0]) is str  # not a Status: plain text, as read back
    rows = memory.summary.set_index(["scenario", "method"])
    # one row per recorded instant (a run that stopped: up to the step that failed)
    assert memory.timeseries["line", "dual_network"].shape[0] == 3  # t = 0, 0.05, 0.1
    recorded = memory.timeseries["tight", "dual_network"].shape[0]
    assert recorded == rows.loc[("tight", "dual_network"), "steps"] + 1


def test_run_to_a_folder_keeps_the_clis_safety_rules(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = api.load_config(tiny())
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    for target, force, fragment in [
        (other, True, "is not a torqueopt results directory"),
        (tmp_path, True, "is the working directory"),
    ]:
        with pytest.raises(ResultsError, match=fragment):
            api.run(config, out=target, force=force)
    assert (other / "notes.txt").read_text() == "keep me"
    first = api.run(config, out="out")
    with pytest.raises(ResultsError, match="results directory exists; use --force"):
        api.run(config, out="out")
    again = api.run(config.override({"name": "again"}), out="out", force=True)
    assert first.name == "tiny" and again.name == "again"
    assert (tmp_path / "out" / ".torqueopt-results").is_file()
    with pytest.raises(ResultsError, match="no summary.csv here"):
        api.load_results(other)


def test_in_memory_time_series_can_be_left_out_and_are_held_to_the_memory_limit():
    config = api.load_config(tiny())
    assert dict(api.run(config, timeseries=False).timeseries) == {}
    # A limit the run's records fit in, but not beside its frame kept in memory.
    long = config.override({"simulation.duration": 1.0, "simulation.dt": 1e-4})
    (scenario,) = long.loaded.scenarios
    size = run_size(long.plan, scenario, long.plan.methods[0])
    records, frame = size.bytes(), 8 * size.timeseries_columns() * (size.steps + 1)
    with pytest.raises(ConfigError, match="the time series of 1 runs kept in memory: its records "
                       r"need ~.* GB, above the memory limit"):  # fmt: skip
        api.run(long, max_memory=(records + frame / 2) / 1e9)
    calls = []
    api.run(config, timeseries=False, progress=lambda *run: calls.append(run))
    assert calls == [("line", "pseudoinverse")]


def test_simulate_one_is_the_run_of_its_one_scenario_config():
    one = api.simulate_one(
        trajectory={"kind": "circle", "radius": 0.01, "duration": 1.0},
        method="dual_network", settings={"c": 1e-6, "warm_start": True}, duration=0.1, dt=0.01,
    )  # fmt: skip
    assert one.status == "ok" and one.summary["steps"] == 10
    assert len(one.timeseries) == 11 and "u1" in one.timeseries
    np.testing.assert_array_equal(one.timeseries["q1_rad"], one.record.q[:, 0])
    again = api.run(one.config)
    assert without_timing(again.summary).iloc[0].equals(without_timing(one.summary.to_frame().T)
                                                        .iloc[0])  # fmt: skip
    unbounded = api.simulate_one(joint_limits=False, duration=0.01, dt=0.01)
    assert unbounded.config.loaded.scenarios[0].joint_limits.enabled is False
    for kwargs, message in [
        ({"trajectory": {"kind": "circle", "radius": -0.1}},
         "simulate_one: trajectory.radius: input should be greater than 0 (got -0.1)"),
        ({"method": "dual_network", "settings": {"c": "x"}},
         "simulate_one: method.c: input should be a valid number (got 'x')"),
        ({"simulation": {"q0": [0.0]}}, "simulate_one: simulation.q0: needs 6 values"),
        ({"dt": 0.0}, "simulate_one: simulation.dt: input should be greater than 0"),
        ({"method": "nope"}, "simulate_one: method.name: unknown method"),
        ({"max_memory": -1}, "max_memory: expected a finite number of GB"),
        # Held to the memory limit as `run` is (it ran 800 000 steps toward ~53 GB).
        ({"trajectory": {"kind": "line", "duration": 40000.0}},
         "simulate_one: the run and its time series: its records need ~"),
        ({"duration": 10.0, "max_memory": 0.001},
         "simulate_one: the run and its time series: its records need ~"),
    ]:  # fmt: skip
        with pytest.raises(ConfigError) as info:
            api.simulate_one(**kwargs)
        assert str(info.value).startswith(message), str(info.value)


# --------------------------------------------------------------------------- register_method


class Renamed(InertiaWeightedPseudoinverse):
    name = "renamed_pinv"
    description = "the pseudoinverse under another name"


def test_register_method_checks_as_an_entry_point_does_and_refuses_a_taken_name():
    assert api.register_method(Renamed) is Renamed
    assert registry.get_method_class("renamed_pinv") is Renamed
    assert registry.method_origin("renamed_pinv") == ("registered at runtime (test_api.Renamed)")
    with pytest.raises(RegistrationError) as info:
        api.register_method(Renamed)
    assert str(info.value) == (
        "register_method(Renamed): method 'renamed_pinv' is already registered by "
        "register_method (pass replace=True to replace it, or give the class another name); "
        "not registered"
    )
    api.register_method(type("Renamed", (Renamed,), {}), replace=True)
    assert registry.METHODS["renamed_pinv"] is not Renamed

    class Impostor(InertiaWeightedPseudoinverse):
        name = "pseudoinverse"

    class Spaced(InertiaWeightedPseudoinverse):
        name = "my method"

    for cls, fragment in [
        (Impostor, "method 'pseudoinverse' collides with the built-in 'pseudoinverse'"),
        (Spaced, "method name 'my method' is not letters, digits and _:.-"),
        (dict, "register_method(dict): dict is not a Method subclass"),
    ]:
        with pytest.raises(RegistrationError, match=re.escape(fragment)):
            api.register_method(cls, replace=True)
    assert registry.METHODS["pseudoinverse"] is InertiaWeightedPseudoinverse
    assert issubclass(RegistrationError, TorqueoptError)
    api.unregister_method("renamed_pinv")
    assert "renamed_pinv" not in registry.METHODS
    with pytest.raises(RegistrationError, match="not a method registered with register_method"):
        api.unregister_method("pseudoinverse")


def test_a_registered_method_runs_in_this_process_only(tmp_path):
    api.register_method(Renamed)
    data = tiny(methods=[{"name": "renamed_pinv"}, {"name": "pseudoinverse"}])
    config = api.load_config(data)
    with pytest.raises(ConfigError, match=r"methods \(renamed_pinv\): registered at runtime"):
        api.run(config, jobs=2)
    results = api.run(config, jobs=None)  # chooses one job
    row = results.summary.set_index("method").loc
    assert row["renamed_pinv", "max_position_error_m"] == row["pseudoinverse",
                                                              "max_position_error_m"]  # fmt: skip
    listed = cli.invoke(app, ["list"])
    assert "registered at runtime (test_api.Renamed)" in listed.stdout
    path = write_config(tmp_path / "reg.toml", data)
    assert cli.invoke(app, ["run", str(path), "-o", str(tmp_path / "r"), "-q"]).exit_code == 0


# --------------------------------------------------------------------------- compare


def test_compare_from_results_objects_and_folders_is_the_clis_text(tmp_path):
    path = write_config(tmp_path / "tiny.toml", tiny(methods=[{"name": "pseudoinverse"},
                                                              {"name": "null_space"}]))  # fmt: skip
    folder = tmp_path / "tiny"
    assert cli.invoke(app, ["run", str(path), "-o", str(folder), "-q"]).exit_code == 0
    loaded = api.load_results(folder)
    for fmt in ("markdown", "latex", "csv"):
        args = ["compare", str(folder), "-f", fmt, "--baseline", "pseudoinverse"]
        expected = cli.invoke(app, args).stdout
        assert api.compare(loaded, fmt=fmt, baseline="pseudoinverse") == expected
        assert api.compare(folder, fmt=fmt, baseline="pseudoinverse") == expected
    memory = api.run(api.load_config(tiny(name="other", methods=[{"name": "qp:daqp"}])))
    both = memory.compare(folder, by="method", scenarios=["line"])
    assert "qp:daqp" in both and "null_space" in both
    with pytest.raises(ResultsError, match="is also in"):
        api.compare(loaded, folder)
    with pytest.raises(CompareError, match="fmt: unknown format 'html'"):
        api.compare(loaded, fmt="html")
    with pytest.raises(CompareError, match="by: unknown layout"):
        api.compare(loaded, by="row")
    with pytest.raises(CompareError, match="give at least one"):
        api.compare()


# --------------------------------------------------------------------------- the package


def test_the_api_is_importable_from_the_package_without_loading_it_on_import():
    assert torqueopt_cli.run is api.run and torqueopt_cli.Results is api.Results
    assert set(api.__all__) <= set(dir(torqueopt_cli))
    code = (
        "import sys, torqueopt_cli; assert 'torqueopt_cli.api' not in sys.modules; "
        "assert 'pandas' not in sys.modules; print(torqueopt_cli.simulate_one.__module__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "torqueopt_cli.api.runs"
    with pytest.raises(AttributeError, match="has no attribute 'nothing'"):
        torqueopt_cli.nothing  # noqa: B018


# --------------------------------------------------------------------------- hostile use


def test_one_config_run_from_two_threads_gives_the_serial_numbers():
    # The plan's robot holds Pinocchio's workspace: two threads on it changed the numbers
    # (0.5 % in a torque cost) or raised LinAlgError. They take turns now.
    import threading

    config = api.load_config(ROOT / "configs/circle.toml").override({"simulation.duration": 0.1})
    ref = without_timing(api.run(config).summary)
    out = {}

    def work(i):
        out[i] = without_timing(api.run(config).summary)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 3
    for frame in out.values():
        pd.testing.assert_frame_equal(frame, ref)


def test_a_config_refuses_a_method_class_replaced_or_removed_since_it_was_loaded():
    api.register_method(Renamed)
    config = api.load_config(tiny(methods=[{"name": "renamed_pinv"}]))
    api.register_method(type("Renamed", (Renamed,), {}), replace=True)
    with pytest.raises(
        UnknownMethodError,
        match=r"methods\[0\]\.name: method 'renamed_pinv' "
        r"was registered again \(another class\) after this config was loaded",
    ):
        api.run(config)
    fresh = api.load_config(config.to_dict())
    assert api.run(fresh).summary["status"].tolist() == ["ok"]
    api.unregister_method("renamed_pinv")
    with pytest.raises(UnknownMethodError, match="'renamed_pinv' was unregistered after"):
        api.run(fresh)


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"jobs": 0}, "jobs: expected a whole number ≥ 1 or None (got 0)"),
        ({"jobs": True}, "jobs: expected a whole number"),
        ({"jobs": 1.5}, "jobs: expected a whole number"),
        ({"max_memory": float("nan")}, "max_memory: expected a finite number of GB"),
        ({"max_memory": 0}, "max_memory: expected a finite number of GB ≥ 0.001"),
        ({"max_memory": "1"}, "max_memory: expected"),
        ({"timeseries": "yes"}, "timeseries: expected True, False or None"),
        ({"progress": 3}, "progress: expected a function"),
        ({"out": 3}, "out: expected a path (str or Path), got int"),
        ({"timeseries": False, "timeseries_format": "csv"}, "timeseries_format: timeseries=False"),
    ],
)
def test_run_refuses_bad_arguments_before_anything_runs(kwargs, fragment):
    # max_memory = nan turned the memory refusal off (nan > limit is never true).
    calls = []
    kwargs = {"progress": lambda s, m: calls.append(m), **kwargs}
    with pytest.raises(TorqueoptError) as info:
        api.run(tiny(), **kwargs)
    assert fragment in str(info.value) and not calls


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"robot": 3}, "simulate_one: robot: expected a table"),
        ({"method": 3}, "simulate_one: method: expected a table"),
        ({"trajectory": "line"}, "simulate_one: trajectory: expected a table"),
        ({"simulation": "x"}, "simulate_one: simulation: expected a table"),
        ({"settings": [1]}, "simulate_one: settings: expected a table"),
        ({"plant": True}, "simulate_one: plant: expected a table"),
        ({"criterion": 3}, "simulate_one: criterion: expected a table"),
        ({"settings": {"name": "null_space"}}, "settings.name: give the method's name as"),
        ({"dt": 1e-3, "simulation": {"dt": 5e-4}}, "dt: given twice"),
        ({"duration": 0.02, "simulation": {"duration": 0.01}}, "duration: given twice"),
    ],
)
def test_simulate_one_refuses_malformed_or_conflicting_arguments(kwargs, fragment):
    # settings = {"name": …} ran another method than `method` said; dt and duration given
    # twice resolved one way for dt and the other for duration.
    with pytest.raises(ConfigError) as info:
        api.simulate_one(**kwargs)
    assert fragment in str(info.value)


def test_simulate_one_takes_dt_from_its_simulation_table():
    run = api.simulate_one(simulation={"dt": 5e-4, "duration": 0.01})
    assert run.summary["dt_s"] == 5e-4 and run.summary["steps"] == 20


def test_api_arguments_of_the_wrong_type_raise_the_calls_own_error(tmp_path):
    results = api.run(tiny())
    calls = [
        (lambda: api.load_config(tiny()).override({1: 2}), "override: a path is dotted names"),
        (lambda: api.load_config(tiny()).override({"": 2}), "override: a path is dotted"),
        (lambda: api.load_results(3), "path: expected a path"),
        (lambda: api.compare(3), "results: expected a path"),
        (lambda: api.compare(results, tie_rtol="x"), "tie_rtol: expected a finite number"),
        (lambda: api.compare(results, caption=3), "caption: expected a string"),
        (lambda: api.compare(results, labels=["x"]), "labels: expected a dict"),
        (lambda: api.compare(results, metrics=3), "metrics: expected a name or a list"),
        (lambda: api.plot(results, tmp_path, formats=("jpg",)), "unsupported format 'jpg'"),
        (lambda: api.plot(results, tmp_path, colours={"pseudoinverse": "notacolour"}),
         "colours: 'notacolour' (for pseudoinverse) is not a colour"),
        (lambda: api.plot(results, tmp_path, methods=["nope"]), "no method 'nope' in the"),
        (lambda: api.compare_figure(results, colours={"pseudoinverse": 3}), "colours: expected"),
        (lambda: api.unregister_method(["a"]), "not a method registered with register_method"),
    ]  # fmt: skip
    for call, fragment in calls:
        with pytest.raises(TorqueoptError) as info:
            call()
        assert fragment in str(info.value), (fragment, str(info.value))
    assert not list(tmp_path.iterdir())  # nothing drawn before the refusal


def test_one_name_where_a_list_is_expected_is_a_list_of_one(tmp_path):
    # A str was iterated: metrics="torque_cost" said "'t' is not a numeric summary column".
    results = api.run(tiny())
    assert api.compare(results, metrics="torque_cost") == api.compare(
        results, metrics=["torque_cost"]
    )
    written = api.plot(results, tmp_path, kinds="joints", formats="png")
    assert [p.suffix for p in written] == [".png"] and "joints" in written[0].name


def test_register_method_refuses_a_class_without_a_name_or_a_solve():
    from torqueopt_cli.methods import Method

    nameless = type("Nameless", (InertiaWeightedPseudoinverse,), {})
    nameless.name = Method.name
    with pytest.raises(RegistrationError, match="Nameless has no name of its own"):
        api.register_method(nameless)
    with pytest.raises(RegistrationError, match="'abstract1' is abstract: it does not define"):
        api.register_method(type("Abstract", (Method,), {"name": "abstract1"}))
    with pytest.raises(RegistrationError, match="method name '..' is not letters"):
        api.register_method(type("Dots", (InertiaWeightedPseudoinverse,), {"name": ".."}))


def test_a_config_with_qp_methods_pickles_into_another_process(tmp_path):
    import pickle

    config = api.load_config(tiny(methods=[{"name": "qp:*"}, {"name": "pseudoinverse"}]))
    assert pickle.loads(pickle.dumps(config)).methods == config.methods
    (tmp_path / "c.pkl").write_bytes(pickle.dumps(config))
    code = ("import pickle, sys; c = pickle.load(open(sys.argv[1], 'rb')); "
            "import torqueopt_cli as to; print(to.run(c).summary['status'].tolist())")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path / "c.pkl")], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(["ok"] * len(config.methods))


def test_api_compare_warns_when_results_mix_robots_or_control_periods(tmp_path):
    a = api.run(tiny(), out=tmp_path / "a")
    other = tiny(simulation={"dt": 0.025, "duration": 0.1})
    other["scenarios"][0]["name"] = "line2"
    b = api.run(other, out=tmp_path / "b")
    for inputs in ((a, b), (tmp_path / "a", tmp_path / "b")):
        with pytest.warns(UserWarning, match=r"results mix control periods dt \(0\.05 s vs "
                          r"0\.025 s\); their numbers are not like for like"):  # fmt: skip
            api.compare(*inputs)
        with pytest.warns(UserWarning, match="results mix control periods"):
            api.compare_figure(*inputs)


def test_empty_events_in_memory_are_typed_as_read_back(tmp_path):
    results = api.run(tiny(), out=None)
    back = api.run(tiny(), out=tmp_path / "r")
    assert results.events.empty and back.events.empty
    assert results.events.dtypes.tolist() == back.events.dtypes.tolist()


def test_overriding_a_row_of_qp_star_by_its_label_says_how():
    config = api.load_config(tiny(methods=[{"name": "qp:*"}]))
    row = config.methods[0]
    with pytest.raises(ConfigError, match=re.escape(
        f"override.methods.{row}.accuracy: row '{row}' comes from the 'qp:*' entry: set "
        f"methods.qp:*.accuracy (every backend), or give {row} an entry of its own"
    )):  # fmt: skip
        config.override({f"methods.{row}.accuracy": "high_accuracy"})
    assert config.override({"methods.qp:*.accuracy": "high_accuracy"}).methods[0] == (
        f"{row}-high_accuracy"
    )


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


def test_bench_refuses_a_run_that_is_all_warm_up(tmp_path):
    # A table of dashes with status 'ok': every step was in the 50-step warm-up.
    short = _write(tmp_path, tiny(simulation={"dt": 0.01, "duration": 0.3}))  # 30 steps
    line = one_error_line(runner.invoke(app, ["bench", str(short)]))
    assert "scenarios.line: 30 control steps leave none timed after the 50-step warm-up" in line
    long = _write(tmp_path, tiny(simulation={"dt": 0.01, "duration": 2.0}), "long.toml")
    line = one_error_line(runner.invoke(app, ["bench", str(long), "--steps", "50"]))
    assert line.startswith("error: --steps: 50 control steps leave none timed")
    result = runner.invoke(app, ["bench", str(long), "--steps", "51"])
    assert result.exit_code == 0, result.output
    assert "pseudoinverse" in result.stdout and " — " not in result.stdout.split("medians")[1]


def test_bench_checks_the_memory_of_the_steps_it_times(tmp_path, no_simulation):
    path = _text_config(tmp_path, LONG_TOML.format(duration="", trajectory="4000.0"))
    error = one_error_line(runner.invoke(app, ["bench", str(path), "--max-memory", "10"]))
    assert "scenarios.long × pseudoinverse: its records need ~54.4 GB" in error


def test_two_configs_of_one_name_are_refused_naming_both(tmp_path):
    # It said only "two configs would write the same results directory".
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        _text_config(
            tmp_path / sub, TINY_TOML + "[[methods]]\nname = 'pseudoinverse'\n", name="same.toml"
        )
    a, b = tmp_path / "a" / "same.toml", tmp_path / "b" / "same.toml"
    out = tmp_path / "o"
    error = one_error_line(runner.invoke(app, ["run", str(a), str(b), "-o", str(out), "-q"]))
    assert f"{out / 'same'}: {a} and {b} would both write this results directory" in error
    assert not out.exists()


def test_a_sweep_too_large_for_memory_is_refused_before_it_starts(
    tmp_path, monkeypatch, no_simulation
):
    from torqueopt_cli.sweep import execute as sweep_exec

    path = _text_config(
        tmp_path,
        LONG_TOML.format(duration="", trajectory="200.0")
        + "[sweep.grid]\n'feedback.kp' = [0, 1]\n",
    )
    out = tmp_path / "sw"
    monkeypatch.setattr(sweep_exec, "run_payload", None)  # a case that ran would fail loudly
    args = ["sweep", str(path), "-o", str(out), "-j", "2", "--max-memory", "4"]  # 2.4 GB each
    error = one_error_line(runner.invoke(app, args))
    assert "2 runs at once (--jobs 2) need ~" in error and "(--jobs 1)" in error
    error = one_error_line(runner.invoke(app, [*args[:-2], "--max-memory", "1", "--timeseries"]))
    assert "its records need ~" in error and "leave out --timeseries" in error
    assert not (out / "cases").exists() or not any((out / "cases").iterdir())


def test_simulate_one_takes_a_plant():
    import torqueopt_cli as to

    run = to.simulate_one(duration=0.05, plant={"payload_mass": 1.0})
    assert run.summary["loop"] == "compiled" and run.summary["saturation_time_s"] == 0.0
    assert "tau_applied1_Nm" in run.timeseries.columns
    with pytest.raises(ConfigError, match="plant.mass_scale"):
        to.simulate_one(duration=0.05, plant={"mass_scale": -1.0})


def test_timeseries_format_with_no_timeseries_is_refused(tmp_path):
    cfg = _tiny_config(tmp_path)
    out = tmp_path / "r"
    result = runner.invoke(app, ["run", str(cfg), "-o", str(out), "--timeseries", "csv",
                                 "--no-timeseries"])  # fmt: skip
    assert "--timeseries" in one_error_line(result, "give one of the two")
    assert not out.exists()


def test_timeseries_format_for_a_config_without_timeseries_is_refused(tmp_path):
    """``--timeseries parquet`` with every scenario's ``simulation.timeseries = false`` wrote
    nothing and said nothing; now a one-line error naming the field, before anything runs."""
    off = tiny(simulation={**tiny()["simulation"], "timeseries": False})
    out = tmp_path / "r"
    for fmt in ("parquet", "csv"):
        result = runner.invoke(app, ["run", str(_write(tmp_path, off)), "-o", str(out), "-q",
                                     "--timeseries", fmt])  # fmt: skip
        one_error_line(result, ": simulation.timeseries", f"--timeseries {fmt} would do nothing")
        assert not out.exists()
    # a scenario's own override is named; the API's argument is refused the same way
    data = tiny()
    data["scenarios"][0]["simulation"] = {"timeseries": False}
    with pytest.raises(ConfigError, match=r"scenarios\[0\]\.simulation\.timeseries: .*"
                       "timeseries_format csv would do nothing"):  # fmt: skip
        api.run(data, out=out, timeseries_format="csv")
    assert not out.exists()
    # time series on in one scenario of two: the format applies to its runs
    data["scenarios"].append({**tiny()["scenarios"][0], "name": "other"})
    api.run(data, out=out, timeseries_format="csv")
    assert [f.name for f in (out / "timeseries").iterdir()] == ["other__pseudoinverse.csv"]
    # --timeseries given explicitly on (api: timeseries=True) overrides the config
    api.run(off, out=out, force=True, timeseries=True, timeseries_format="csv")
    assert (out / "timeseries" / "line__pseudoinverse.csv").is_file()


def test_sweep_holds_the_lock_until_its_summary(tmp_path, configs, start_paused):
    out = tmp_path / "sw"
    proc = start_paused(
        _write_args("sweep", configs, out), "torqueopt_cli.sweep.store:SweepStore.write_case"
    )
    for extra in (["--resume"], ["--force"]):
        result = runner.invoke(app, _write_args("sweep", configs, out, *extra))
        assert result.exit_code == 2
        assert "another torqueopt process is writing" in one_error_line(result)
    assert len(list((out / "cases").glob("*.json"))) == 1  # the paused sweep's case is kept
    proc.kill()
    proc.wait()
    result = runner.invoke(app, _write_args("sweep", configs, out, "--resume"))
    assert result.exit_code == 0, result.output
    assert (out / "summary.csv").is_file() and read_marker(out)["kind"] == "sweep"
