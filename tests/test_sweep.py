"""`torqueopt sweep`: grid expansion, executors, kill and resume, random tasks, report."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.core.config import JointLimitsConfig, parse_config
from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.store.readers import read_summary
from torqueopt_cli.store.schema import SUMMARY_COLUMNS, TIMING_COLUMNS
from torqueopt_cli.sweep.plan import CASE_ID_LENGTH, load_sweep, plan_sweep
from torqueopt_cli.sweep.store import report_frame
from torqueopt_cli.sweep.tasks import reach_bound, task_bounds, task_path

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent

BASE = """
name = "tiny"
[robot]
name = "puma560"
[simulation]
dt = 0.01
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.3 }
[[scenarios]]
name = "circle"
trajectory = { kind = "circle", radius = 0.03, duration = 0.3 }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "qp:daqp"
"""
GRID = (
    BASE
    + """
[sweep.grid]
"joint_limits.mu" = [20, 200]
"scenarios.line.trajectory.length" = [0.05, 0.1]
"""
)
RANDOM = """
name = "rand"
[robot]
name = "puma560"
[simulation]
dt = 0.01
[[methods]]
name = "pseudoinverse"
[sweep.random]
count = 8
seed = 3
duration = [0.3, 0.5]
"""
PSEUDO_AND_QP = 'name = "pseudoinverse"\n[[methods]]\nname = "qp:daqp"'


def toml_raw(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


def write(tmp_path, text: str, name: str = "sweep.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def summary_rows(out) -> pd.DataFrame:
    frame = pd.read_csv(out / "summary.csv", keep_default_na=False)
    return frame.drop(columns=list(TIMING_COLUMNS))


def sweep(*args: str):
    result = runner.invoke(app, ["sweep", *map(str, args)])
    assert result.exit_code == 0, result.output
    return result


# --------------------------------------------------------------------------- expansion


def test_grid_cross_product_labels_and_ids():
    plan = plan_sweep(toml_raw(GRID), "grid.toml")
    # 4 grid points × 2 scenarios × 2 methods; the circle ignores the line length, so its
    # cases for length 0.05 and 0.1 are the same and run once.
    assert plan.grid_points == 4 and len(plan.cases) == 12 and plan.duplicates == 4
    assert plan.param_columns == ["joint_limits.mu", "scenarios.line.trajectory.length"]
    ids = [c.case_id for c in plan.cases]
    assert len(set(ids)) == len(ids)
    assert all(len(i) == CASE_ID_LENGTH and int(i, 16) >= 0 for i in ids)
    rows = {(c.scenario_label, c.method_label) for c in plan.cases}
    assert ("line[joint_limits.mu=200,trajectory.length=0.1]", "qp:daqp") in rows
    assert ("circle[joint_limits.mu=20]", "pseudoinverse") in rows
    circle = next(c for c in plan.cases if c.scenario == "circle")
    assert circle.params == {"joint_limits.mu": 20}
    assert circle.config["joint_limits"]["mu"] == 20
    # The id is the digest of the stored case config, which runs on its own.
    for case in plan.cases:
        assert parse_config(case.config, "case").digest()[:CASE_ID_LENGTH] == case.case_id
    # Stable: the same settings give the same ids, whatever the sweep's name.
    renamed = plan_sweep(toml_raw(GRID.replace('name = "tiny"', 'name = "other"')), "x.toml")
    assert [c.case_id for c in renamed.cases] == ids


def test_method_paths_apply_to_their_entries_only():
    text = BASE + '\n[sweep.grid]\n"methods.qp:daqp.api" = ["native", "qpsolvers"]\n'
    plan = plan_sweep(toml_raw(text), "m.toml")
    labels = sorted({c.method_label for c in plan.cases})
    assert labels == ["pseudoinverse", "qp:daqp[api=native]", "qp:daqp[api=qpsolvers]"]
    assert plan.duplicates == 2  # pseudoinverse × 2 scenarios, run once


@pytest.mark.parametrize("path", sorted((ROOT / "configs" / "sweeps").glob("*.toml")))
def test_shipped_sweep_configs_expand(path):
    plan = load_sweep(path)
    assert plan.cases and len({c.case_id for c in plan.cases}) == len(plan.cases)


def test_nested_grid_table_equals_dotted_keys():
    nested = BASE + "\n[sweep.grid]\njoint_limits.mu = [20, 200]\n"
    dotted = BASE + '\n[sweep.grid]\n"joint_limits.mu" = [20, 200]\n'
    ids = [[c.case_id for c in plan_sweep(toml_raw(t), "x").cases] for t in (nested, dotted)]
    assert ids[0] == ids[1]


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ('[sweep.grid]\n"joint_limits.muu" = [1]', "did you mean 'joint_limits.mu'"),
        ('[sweep.grid]\n"scenarios.lin.trajectory.length" = [0.1]', "scenarios.line.trajectory"),
        (
            '[sweep.grid]\n"methods.pseudo.x" = [1]',
            "sweep.grid.methods.pseudo.x: unknown parameter",
        ),
        ('[sweep.grid]\n"joint_limits.mu" = [-1]', "joint_limits.mu: input should be greater"),
        ('[sweep.grid]\n"joint_limits.mu" = 3', "sweep.grid.joint_limits.mu: input should be"),
        ('[sweep.grid]\n"joint_limits.mu" = []', "sweep.grid.joint_limits.mu"),
        ("[sweep]\nrando = 1", "sweep.rando: unknown field; did you mean 'random'"),
        ("[sweep.random]\ncount = 2\nmargin = 0.7", "sweep.random.margin"),
        ("[sweep.random]\ncount = 2\nlength = [0.3, 0.1]", "sweep.random.length"),
        ("[sweep.random]\ncount = 2", "remove the [[scenarios]]"),
    ],
)
def test_bad_sweep_tables(table, expected):
    with pytest.raises(ConfigError) as info:
        plan_sweep(toml_raw(BASE + "\n" + table + "\n"), "bad.toml")
    assert expected in str(info.value)
    assert "\n" not in str(info.value)


def test_cli_errors_are_one_line(tmp_path):
    bad = write(tmp_path, BASE + '\n[sweep.grid]\n"joint_limits.muu" = [1]\n')
    result = runner.invoke(app, ["sweep", str(bad), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "did you mean 'joint_limits.mu'" in result.stderr
    cfg = write(tmp_path, GRID, "grid.toml")
    (tmp_path / "notres").mkdir()
    (tmp_path / "notres" / "precious.txt").write_text("keep me")
    for extra, message in [
        (["--out", tmp_path / "notres", "--force"], "not a torqueopt results directory"),
        (["--out", tmp_path / "notres", "--resume"], "not a sweep results directory"),
        (["--out", tmp_path / "x", "--resume", "--force"], "exclude each other"),
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler needs --executor dask"),
    ]:
        result = runner.invoke(app, ["sweep", str(cfg), *map(str, extra)])
        assert result.exit_code == 2 and message in result.stderr, result.output
    assert (tmp_path / "notres" / "precious.txt").exists()


# --------------------------------------------------------------------------- execution


def test_executors_give_the_serial_rows(tmp_path):
    cfg = write(tmp_path, GRID)
    outs = {
        "serial": ["--jobs", "1"],
        "local": ["--jobs", "2"],
        "dask": ["--jobs", "2", "--executor", "dask"],
    }
    for name, args in outs.items():
        sweep(cfg, "--out", tmp_path / name, "-q", *args)
    ref = summary_rows(tmp_path / "serial")
    assert len(ref) == 12 and list(ref.columns[: len(SUMMARY_COLUMNS) - 3]) == [
        c for c in SUMMARY_COLUMNS if c not in TIMING_COLUMNS
    ]
    assert list(ref.columns[-3:]) == [
        "joint_limits.mu",
        "scenarios.line.trajectory.length",
        "case_id",
    ]
    assert (ref["status"] == "ok").any()
    ref_events = pd.read_csv(tmp_path / "serial" / "events.csv", keep_default_na=False)
    for name in ("local", "dask"):
        pd.testing.assert_frame_equal(summary_rows(tmp_path / name), ref)
        events = pd.read_csv(tmp_path / name / "events.csv", keep_default_na=False)
        pd.testing.assert_frame_equal(events, ref_events)
    # The results directory is one that `compare` reads.
    frame, meta = read_summary(tmp_path / "serial")
    assert meta["cases"] == 12 and meta["sweep"]["grid_points"] == 4
    result = runner.invoke(app, ["compare", str(tmp_path / "local")])
    assert result.exit_code == 0, result.output
    assert "line[joint_limits.mu=20,trajectory.length=0.05]" in result.stdout
    # Without --resume or --force an existing OUT is an error.
    result = runner.invoke(app, ["sweep", str(cfg), "--out", str(tmp_path / "serial")])
    assert result.exit_code == 2 and "--resume" in result.stderr


def test_killed_sweep_resumes_to_the_uninterrupted_rows(tmp_path, start_paused):
    text = RANDOM.replace("count = 8", "count = 30").replace("[0.3, 0.5]", "[2.0, 3.0]")
    text = text.replace('name = "pseudoinverse"', PSEUDO_AND_QP)
    cfg = write(tmp_path, text)
    out = tmp_path / "killed"
    # Paused in the main process right after its 4th case file; the workers go on meanwhile.
    proc = start_paused(
        ["sweep", cfg, "--out", out, "--jobs", "2", "-q"],
        "torqueopt_cli.sweep.store:SweepStore.write_case", "after", nth=4,
        start_new_session=True,  # its own process group: SIGKILL reaches every worker
    )  # fmt: skip
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    written = len(list((out / "cases").glob("*.json")))
    assert 4 <= written < 60
    assert not (out / "summary.csv").exists()
    result = runner.invoke(app, ["sweep-report", str(out)])
    assert result.exit_code == 2 and "--resume" in result.stderr
    sweep(cfg, "--out", out, "--resume", "--jobs", "2", "-q")
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["cases_reused"] >= written and meta["cases_run"] == 60 - meta["cases_reused"]
    sweep(cfg, "--out", tmp_path / "whole", "--jobs", "1", "-q")
    resumed = summary_rows(out)
    assert resumed["case_id"].is_unique and len(resumed) == 60
    pd.testing.assert_frame_equal(resumed, summary_rows(tmp_path / "whole"))
    # Resuming a finished sweep runs nothing and gives the same rows again.
    sweep(cfg, "--out", out, "--resume", "-q")
    assert json.loads((out / "metadata.json").read_text())["cases_run"] == 0
    pd.testing.assert_frame_equal(summary_rows(out), resumed)


# --------------------------------------------------------------------------- random tasks


def test_random_tasks_reproducible_and_within_bounds():
    plan = plan_sweep(toml_raw(RANDOM), "rand.toml")
    again = plan_sweep(toml_raw(RANDOM), "rand.toml")
    assert [c.config for c in plan.cases] == [c.config for c in again.cases]
    other = plan_sweep(toml_raw(RANDOM.replace("seed = 3", "seed = 4")), "rand.toml")
    assert {c.case_id for c in plan.cases}.isdisjoint(c.case_id for c in other.cases)
    # Task i does not depend on the number of tasks (one spawned generator per task).
    more = plan_sweep(toml_raw(RANDOM.replace("count = 8", "count = 12")), "rand.toml")
    assert [c.case_id for c in more.cases[:8]] == [c.case_id for c in plan.cases]
    robot = load_robot("puma560")
    lo, hi = task_bounds(robot, JointLimitsConfig(), 0.2)
    bound = reach_bound(robot, 0.9)
    kinds = set()
    for case in plan.cases:
        sc = case.config["scenarios"][0]
        q0 = np.array(sc["simulation"]["q0"])
        assert np.all((q0 >= lo) & (q0 <= hi))
        assert np.all((q0 > 0.9 * robot.lower) & (q0 < 0.9 * robot.upper))  # outside ηθ±
        traj = sc["trajectory"]
        assert 0.3 <= traj["duration"] <= 0.5
        path = task_path(robot, q0, traj, 513)
        assert np.linalg.norm(path - robot.base_point, axis=1).max() <= bound + 1e-6
        kinds.add(traj["kind"])
        assert case.params["task_kind"] == traj["kind"]
    assert kinds == {"line", "circle"}


def test_random_tasks_run_ok(tmp_path):
    # The default task sizes, 4–6 s motions: every sampled task is followed to the end.
    text = RANDOM.replace("[0.3, 0.5]", "[4.0, 6.0]") + "\n[joint_limits]\nenabled = false\n"
    text = text.replace('name = "pseudoinverse"', PSEUDO_AND_QP)
    out = tmp_path / "rand"
    result = sweep(write(tmp_path, text), "--out", out, "--jobs", "1")
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 16 and (summary["status"] == "ok").all(), summary[["status", "message"]]
    assert set(summary["task_kind"]) == {"line", "circle"}
    assert "100.0 %" in result.stdout  # the end-of-sweep report


# --------------------------------------------------------------------------- report


def test_report_aggregates():
    summary = pd.DataFrame(
        {
            "method": ["a", "a", "a", "b", "b"],
            "status": ["ok", "ok", "infeasible", "ok", "singular"],
            "max_position_error_m": [1e-3, 3e-3, 9.0, 2e-3, 5.0],
            "solve_time_median_us": [10.0, 30.0, 1.0, 5.0, 1.0],
            "joint_limits.mu": [2, 20, 2, 2, 20],
        }
    )
    frame = report_frame(summary).set_index("method")
    assert frame.loc["a", "runs"] == 3 and frame.loc["a", "ok"] == 2
    assert frame.loc["a", "success_rate"] == pytest.approx(2 / 3)
    assert frame.loc["a", "max_position_error_median_m"] == pytest.approx(2e-3)
    assert frame.loc["a", "max_position_error_worst_m"] == pytest.approx(3e-3)
    assert frame.loc["a", "solve_time_median_us"] == pytest.approx(20.0)
    assert frame.loc["a", "solve_time_p90_us"] == pytest.approx(28.0)
    assert frame.loc["a", "failures"] == "infeasible×1"
    assert frame.loc["b", "success_rate"] == 0.5
    split = report_frame(summary, ["joint_limits.mu"])
    assert len(split) == 4 and list(split.columns[:2]) == ["method", "joint_limits.mu"]


def test_timeseries_kept_on_request(tmp_path):
    cfg = write(tmp_path, BASE + "\n[sweep]\n")
    sweep(cfg, "--out", tmp_path / "plain", "-q", "-j", "1")
    assert not (tmp_path / "plain" / "timeseries").exists()
    sweep(cfg, "--out", tmp_path / "ts", "-q", "-j", "2", "--timeseries")
    summary = pd.read_csv(tmp_path / "ts" / "summary.csv")
    assert len(summary) == 4
    for case_id, status in zip(summary["case_id"], summary["status"], strict=True):
        frame = pd.read_parquet(tmp_path / "ts" / "timeseries" / f"{case_id}.parquet")
        assert "tau1_Nm" in frame.columns and (status != "ok" or len(frame) == 31)


def test_report_command(tmp_path):
    cfg = write(tmp_path, GRID)
    out = tmp_path / "g"
    sweep(cfg, "--out", out, "-j", "1", "-q")
    result = runner.invoke(
        app, ["sweep-report", str(out), "--by", "joint_limits.mu", "--csv", str(tmp_path / "r.csv")]
    )
    assert result.exit_code == 0, result.output
    frame = pd.read_csv(tmp_path / "r.csv")
    assert len(frame) == 4 and frame["runs"].sum() == 12
    result = runner.invoke(app, ["sweep-report", str(out), "--by", "joint_limits.muu"])
    assert result.exit_code == 2 and "did you mean 'joint_limits.mu'" in result.stderr


LIMITS = """
[torque_limits]
enabled = true
[velocity_limits]
enabled = true
max = [4.0, 4.0, 4.0, 8.0, 8.0, 8.0]
"""
MU_GRID = '[sweep.grid]\n"joint_limits.mu" = [20]\n'


def test_cases_keep_the_limit_families_and_a_grid_varies_them():
    # The cases once dropped [velocity_limits], [acceleration_limits] and [torque_limits]: a
    # sweep ran without the limits its config set.
    raw = toml_raw(BASE + LIMITS)
    raw["sweep"] = {"grid": {"velocity_limits.kappa": [10.0, 20.0]}}
    plan = plan_sweep(raw, "limits.toml")
    assert len(plan.cases) == 8  # 2 κ × 2 scenarios × 2 methods
    by_kappa = {}
    for case in plan.cases:
        sc = parse_config(case.config, "case").scenarios[0]  # a case runs on its own
        assert sc.torque_limits.enabled and sc.velocity_limits.enabled
        assert not sc.acceleration_limits.enabled
        by_kappa.setdefault(sc.velocity_limits.kappa, set()).add(case.case_id)
    assert sorted(by_kappa) == [10.0, 20.0] and not set.intersection(*by_kappa.values())
    # families that are off leave the case ids as they were before families existed
    plain = plan_sweep(toml_raw(BASE + MU_GRID), "a.toml").cases
    off = plan_sweep(toml_raw(BASE + "[torque_limits]\nenabled = false\n" + MU_GRID), "a.toml")
    assert [c.case_id for c in off.cases] == [c.case_id for c in plain]
    # a family that is off still carries its limits (the metrics' τmax, a plant's saturation)
    raw = toml_raw(BASE)
    raw["sweep"] = {"grid": {"torque_limits.max": [[10.0] * 6, [500.0] * 6]}}
    cases = plan_sweep(raw, "tmax.toml").cases
    assert len(cases) == 8 and len({c.case_id for c in cases}) == 8
    seen = {tuple(parse_config(c.config, "case").scenarios[0].torque_limits.max) for c in cases}
    assert seen == {(10.0,) * 6, (500.0,) * 6}
