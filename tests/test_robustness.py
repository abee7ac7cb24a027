"""Robustness: malformed configs, hard problems with precise statuses, killed runs."""

from __future__ import annotations

import contextlib
import copy
import os
import signal

import numpy as np
import pandas as pd
import pytest
import tomli_w
from conftest import LONG, tiny
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from torqueopt_cli import methods
from torqueopt_cli.cli import app
from torqueopt_cli.core.config import parse_config
from torqueopt_cli.methods.base import Method, StepSolution
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.runner.execute import run_plan
from torqueopt_cli.runner.plan import make_plan
from torqueopt_cli.store.schema import SUMMARY_COLUMNS

runner = CliRunner()

VALID = tiny(
    robot={"name": "puma560"},
    joint_limits={"enabled": True, "mu": 20.0, "eta": 0.9},
    feedback={"kp": 0.0, "kd": 0.0},
)

# (path, invalid values) — each value is invalid for that field by construction.
INVALID_VALUES = [
    (("simulation", "dt"), [0.0, -1e-3, float("nan"), float("inf"), "fast", [1], True]),
    (("simulation", "duration"), [0.0, -5.0, float("nan"), "long"]),
    (("simulation", "integrator"), ["rk5", "", 3]),
    (("simulation", "q0"), [[0.0] * 5, [float("nan")] * 6, "zero", [10.0] * 6]),
    (("simulation", "singularity_threshold"), [-1.0, 1.0, float("nan")]),
    (("joint_limits", "mu"), [0.0, -20.0, float("inf"), float("nan"), "big"]),
    (("joint_limits", "eta"), [0.0, 1.0, 1.5, -0.1, float("nan")]),
    (("joint_limits", "enabled"), ["maybe", 2.5]),
    (("joint_limits", "reference"), ["middle", 0]),
    (("feedback", "kp"), [-1.0, float("nan")]),
    (("robot", "name"), ["puma561", "missing.urdf", "", 7]),
    (("robot", "task"), ["orientation", 3]),
    (("scenarios", 0, "trajectory", "kind"), ["spiral", 1]),
    (("scenarios", 0, "trajectory", "length"), [0.0, -0.3, float("nan")]),
    (("scenarios", 0, "trajectory", "direction"), [[0.0, 0.0, 0.0], [1.0, 1.0], "up"]),
    (("scenarios", 0, "trajectory", "duration"), [0.0, float("inf")]),
    (("scenarios", 0, "trajectory", "timing"), ["cubic"]),
    (("scenarios", 0, "name"), ["", "a b", "x/y"]),
    (("methods", 0, "name"), ["magic", "qp:gurobi", "qp:", ""]),
    (("methods",), [[]]),
    (("scenarios",), [[]]),
]
UNKNOWN_FIELDS = [(), ("robot",), ("simulation",), ("joint_limits",), ("feedback",),
                  ("scenarios", 0), ("scenarios", 0, "trajectory")]  # fmt: skip
REQUIRED = [("scenarios",), ("methods",), ("scenarios", 0, "trajectory"),
            ("scenarios", 0, "name"), ("methods", 0, "name")]  # fmt: skip


def _set(data, path, value):
    for key in path[:-1]:
        data = data[key]
    data[path[-1]] = value


def _delete(data, path):
    for key in path[:-1]:
        data = data[key]
    del data[path[-1]]


@st.composite
def malformed(draw):
    data = copy.deepcopy(VALID)
    kind = draw(st.sampled_from(["value", "value", "value", "unknown", "missing", "toml"]))
    if kind == "value":
        path, values = draw(st.sampled_from(INVALID_VALUES))
        _set(data, path, draw(st.sampled_from(values)))
    elif kind == "unknown":
        path = draw(st.sampled_from(UNKNOWN_FIELDS))
        target = data
        for key in path:
            target = target[key]
        name = draw(st.from_regex(r"[a-z]{2,8}_zz", fullmatch=True))
        target[name] = draw(st.one_of(st.integers(), st.text(max_size=5), st.floats()))
    elif kind == "missing":
        _delete(data, draw(st.sampled_from(REQUIRED)))
    text = tomli_w.dumps(data)
    if kind == "toml":
        cut = draw(st.sampled_from(["= = 1\n", "[simulation\n", "x = [1, 2\n", 'y = "open\n']))
        text = cut + text
    return text


@settings(max_examples=500, deadline=None, suppress_health_check=list(HealthCheck))
@given(text=malformed())
def test_malformed_configs_exit_2_with_one_line(tmp_path_factory, text):
    tmp = tmp_path_factory.mktemp("bad")
    path = tmp / "bad.toml"
    path.write_text(text)
    out = tmp / "out"
    result = runner.invoke(app, ["run", str(path), "--out", str(out), "-q"])
    assert result.exit_code == 2, (text, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    assert not out.exists() and not list(tmp.glob(".out*"))


def _plan(extra_scenarios=None, methods_list=None, **top):
    data = copy.deepcopy(VALID)
    data["simulation"] = {"dt": 0.01, "duration": 1.0}
    data["scenarios"][0]["trajectory"] = {"kind": "line", "length": 0.05, "duration": 1.0}
    data["scenarios"] += extra_scenarios or []
    data["methods"] = methods_list or [{"name": "pseudoinverse"}, {"name": "qp:daqp"}]
    data.update(top)
    return make_plan(parse_config(data, "test"))


def _complete(row):
    assert row["status"] == "ok", row
    assert row["steps"] == 100 and np.isfinite(row["max_position_error_m"])


def test_infeasible_ends_only_that_run():
    # μ huge and η tiny: the bounds pin θ̈ near μ(ηθ± − θ) and contradict J θ̈ = r̈_d.
    plan = _plan([{"name": "tight", "trajectory": {"kind": "line", "length": 0.05,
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
    plan = _plan(
        [{"name": "tight", "trajectory": {"kind": "line", "length": 0.05, "duration": 1.0},
          "joint_limits": {"mu": 1e6, "eta": 0.01}}],
        methods_list=[{"name": "dual_network"}, {"name": "pseudoinverse"}],
    )  # fmt: skip
    summary, _ = run_plan(plan, None)
    rows = {(r["scenario"], r["method"]): r for r in summary.to_dict("records")}
    failed = rows[("tight", "dual_network")]
    assert failed["status"] == "no_equilibrium" and 0 < failed["failure_time_s"] < 1.0
    assert "infeasible" in failed["message"]
    _complete(rows[("line", "dual_network")])
    _complete(rows[("tight", "pseudoinverse")])


def test_unreachable_line():
    plan = _plan([{"name": "far", "trajectory": {"kind": "line", "length": 1.5,
                                                 "direction": [1, 0, 0.3], "duration": 1.0}}],
                 joint_limits={"enabled": False})  # fmt: skip
    summary, _ = run_plan(plan, None)
    rows = {(r["scenario"], r["method"]): r for r in summary.to_dict("records")}
    for method in ("pseudoinverse", "qp:daqp"):
        row = rows[("far", method)]
        # Either the path leaves the reach sphere, or the arm stretches to a singularity first.
        assert row["status"] in ("unreachable", "singular"), row
        assert 0 < row["failure_time_s"] < 1.0
        _complete(rows[("line", method)])
    # Reported as unreachable before any singular step when the path jumps out of reach.
    plan = _plan(
        [{"name": "jump", "trajectory": {"kind": "line", "length": 3.0, "direction": [1, 0, 0],
                                          "duration": 1.0, "timing": "linear"}}],
        joint_limits={"enabled": False},
    )  # fmt: skip
    summary, _ = run_plan(plan, None)
    row = summary[summary["scenario"] == "jump"].iloc[0]
    assert row["status"] == "unreachable" and "reach" in row["message"]
    robot = plan.robot
    # The failure time is the first step whose desired point is beyond the reach.
    r0 = robot.tip_position(np.zeros(6))
    t = row["failure_time_s"]
    d_at = np.linalg.norm(r0 + np.array([3.0 * t, 0, 0]) - robot.base_point)
    d_before = np.linalg.norm(r0 + np.array([3.0 * (t - 0.01), 0, 0]) - robot.base_point)
    assert d_before <= robot.reach + 1e-3 < d_at


def test_wrist_singularity_pose_task():
    # θ5 = 0 aligns the PUMA's wrist axes 4 and 6: the 6×6 pose Jacobian loses rank.
    plan = _plan(robot={"name": "puma560", "task": "pose"}, joint_limits={"enabled": False})
    summary, _ = run_plan(plan, None)
    assert set(summary["status"]) == {"singular"}
    assert (summary["failure_time_s"] == 0.0).all()
    assert summary["message"].str.contains("σ_min/σ_max").all()


class _Exploding(Method):
    name = "exploding"
    description = "test plug-in that raises after 0.3 s"

    def solve(self, problem, commit=True):
        if problem.t > 0.3:
            raise RuntimeError("plug-in bug")
        return StepSolution(np.zeros(problem.n))


def test_unexpected_exception_is_an_error_row(monkeypatch):
    monkeypatch.setitem(methods.METHODS, "exploding", _Exploding)
    plan = _plan(methods_list=[{"name": "exploding"}, {"name": "pseudoinverse"}])
    summary, _ = run_plan(plan, None)
    row = summary[summary["method"] == "exploding"].iloc[0]
    assert row["status"] == "error" and "plug-in bug" in row["message"]
    assert row["failure_time_s"] == pytest.approx(0.31)
    assert row["steps"] == 30  # the steps before the failure are kept and measured
    _complete(summary[summary["method"] == "pseudoinverse"].iloc[0])


class _Scribbles(Method):
    """Overwrites its problem's Jacobian and inertia (the loop's records, were they not a
    copy) and returns θ̈ = 0."""

    name = "scribbles"

    def solve(self, problem, commit=True):
        problem.jacobian[:] = 0.0
        problem.inertia[:] = 0.0
        return StepSolution(np.zeros(problem.n))


class _OddMultipliers(InertiaWeightedPseudoinverse):
    """The pseudoinverse's θ̈, with a state and multipliers of the wrong form."""

    name = "odd_multipliers"
    stateful = True
    form = None

    def state_size(self, n, m):
        return 3

    @classmethod
    def state_multipliers(cls, state, n, m):
        return cls.form(len(state), n, m)

    def solve(self, problem, commit=True):
        sol = super().solve(problem, commit)
        sol.state = np.zeros(3)
        return sol


@pytest.mark.parametrize("form", [
    lambda k, n, m: (np.zeros(1), None),
    lambda k, n, m: (np.zeros((k, m)),),
    lambda k, n, m: (np.zeros((k, n)), np.zeros((k, m))),  # y and z swapped
    lambda k, n, m: ("y", "z"),
    lambda k, n, m: np.zeros((k, m + n)),
])  # fmt: skip
def test_a_plug_ins_bad_multipliers_or_scribbles_cost_nothing_but_its_own_numbers(
    monkeypatch, form
):
    """A plug-in that overwrites its problem's arrays changes its own copy only (the records
    stay the loop's: before, a zeroed Jacobian made the optimality conditions raise
    LinAlgError and every row was lost); multipliers not of the form (y (N, m), z (N, n))
    are recovered instead (before: TypeError, every row lost)."""
    monkeypatch.setitem(methods.METHODS, "scribbles", _Scribbles)
    monkeypatch.setitem(methods.METHODS, "odd_multipliers", _OddMultipliers)
    monkeypatch.setattr(_OddMultipliers, "form", staticmethod(form))
    plan = _plan(methods_list=[{"name": "pseudoinverse"}, {"name": "scribbles"},
                               {"name": "odd_multipliers"}])  # fmt: skip
    summary, _ = run_plan(plan, None)
    rows = summary.set_index("method")
    assert (rows["status"] == "ok").all(), rows["message"].tolist()
    # The scribbler's θ̈ = 0 measured against the real problem: a residual, not a crash.
    assert rows.loc["scribbles", "max_primal_residual"] > 1e-6
    for col in ("max_primal_residual", "max_dual_residual"):  # the same θ̈, recovered
        assert rows.loc["odd_multipliers", col] == pytest.approx(
            rows.loc["pseudoinverse", col], rel=1e-3, abs=1e-12
        )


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
    plan = _plan(methods_list=[{"name": "odd_multipliers"}, {"name": "pseudoinverse"}])
    summary, _ = run_plan(plan, None)
    rows = summary.set_index("method")
    assert rows.loc["odd_multipliers", "status"] == "error"
    assert rows.loc["odd_multipliers", "message"] == (
        "odd_multipliers: its optimality conditions could not be measured "
        "(LinAlgError: Singular matrix)"
    )
    assert rows.loc["odd_multipliers", "steps"] == rows.loc["pseudoinverse", "steps"]
    _complete(rows.loc["pseudoinverse"])


def test_strict_exit_code(tmp_path):
    data = copy.deepcopy(VALID)
    data["simulation"] = {"dt": 0.01, "duration": 1.0}
    data["scenarios"][0]["joint_limits"] = {"mu": 1e6, "eta": 0.01}
    data["methods"] = [{"name": "qp:daqp"}]
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(data))
    result = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "a"), "-q"])
    assert result.exit_code == 0
    assert pd.read_csv(tmp_path / "a" / "summary.csv")["status"].iloc[0] == "infeasible"
    result = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "b"), "-q", "--strict"])
    assert result.exit_code == 1


# Where the run is killed: while simulating (nothing written), after the first time series,
# and with every file but the summary in place (the summary is written last).
KILL_POINTS = {
    "simulating": ("torqueopt_cli.runner.case:simulate_scenario", "before", ""),
    "timeseries": ("torqueopt_cli.runner.execute:write_timeseries", "after", "timeseries"),
    "before-summary": ("torqueopt_cli.runner.execute:write_csv", "before", "summary.csv"),
}


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_killed_run_leaves_nothing_compare_reads(tmp_path, point, start_paused):
    config = tmp_path / "long.toml"
    config.write_text(LONG)
    out = tmp_path / "res"
    target, when, match = KILL_POINTS[point]
    args = ["run", config, "--out", out, "-q", "-j", "1"]
    proc = start_paused(args, target, when, match=match)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    leftovers = list(tmp_path.glob(".res.partial-*"))
    assert len(leftovers) == 1  # SIGKILL cannot be handled: the staging folder stays, hidden
    for candidate in [out, *leftovers]:
        result = runner.invoke(app, ["compare", str(candidate)])
        assert result.exit_code == 2, result.output
    for partial in leftovers:  # no half-written file under its final name
        files = list(partial.rglob("*.csv")) + list(partial.rglob("*.parquet"))
        assert len(files) == {"simulating": 0, "timeseries": 1, "before-summary": 5}[point]
        for f in files:  # every file present is complete (written by rename)
            pd.read_csv(f) if f.suffix == ".csv" else pd.read_parquet(f)
        assert not (partial / "summary.csv").exists()


# A process that makes a pool the way torqueopt does (spawned workers, `worker_init` told
# the main pid), gives a worker a 10-minute task, prints the worker's pid and waits.
_POOL_OWNER = """
import multiprocessing, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from torqueopt_cli.runtime.interrupts import worker_init

if __name__ == "__main__":
    main_pid = int(sys.argv[1]) if sys.argv[1] != "self" else os.getpid()
    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=worker_init, initargs=(main_pid,))
    pool.submit(time.sleep, 600)
    while not pool._processes:
        time.sleep(0.01)
    time.sleep(0.5)  # the initializer has run (a spawned worker imports first)
    print(*pool._processes, flush=True)
    time.sleep(600)
"""


def _gone(pid: int, within: float) -> bool:
    import time

    import psutil

    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("main", ["parent", "other", "zombie"])
def test_workers_end_when_the_main_process_is_killed(tmp_path, main):
    # A SIGKILLed run cannot stop its pool: its workers computed on for minutes, unread.
    # 'parent': the pool's maker is killed (its workers are re-parented); 'other': the main
    # process is not the pool's parent (a forkserver's workers); 'zombie': that process is
    # killed and not yet reaped (its pid still answers a signal).
    import subprocess
    import sys

    script = tmp_path / "owner.py"
    script.write_text(_POOL_OWNER)
    other = subprocess.Popen(["sleep", "600"]) if main != "parent" else None
    owner = subprocess.Popen(
        [sys.executable, str(script), str(other.pid) if other else "self"],
        stdout=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    worker = None
    try:
        worker = int(owner.stdout.readline().split()[0])
        assert not _gone(worker, within=1.5)  # alive while its main process is
        victim = other or owner
        victim.kill()
        if main != "zombie":
            victim.wait()
        assert _gone(worker, within=30.0)
    finally:
        for proc in (owner, other):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        if worker is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker, signal.SIGKILL)


def test_results_columns_are_stable():
    plan = _plan()
    summary, events = run_plan(plan, None)
    assert list(summary.columns) == list(SUMMARY_COLUMNS)


class _Huge(Method):
    """A plug-in returning a finite but absurd θ̈ (it ignores its problem)."""

    name = "huge_qdd_test"
    description = "returns θ̈ = value on every joint"
    uses_bounds = False
    value = 1e200

    def reset(self, n, m):
        pass

    def solve(self, problem, commit=True):
        return StepSolution(np.full(problem.n, self.value), 0)


@pytest.mark.parametrize(
    ("value", "status"), [(1e200, "diverged"), (1e140, "ok")], ids=["overflows", "huge"]
)
def test_a_finite_but_absurd_acceleration_is_measured_or_stops_as_diverged(value, status):
    # θ̈ = 1e200 gave status ok with NaN torques (a ValueError traceback from the optimality
    # conditions' NNLS for a longer run); θ̈ = 1e140: an infinite RMS torque of finite torques.
    from torqueopt_cli import api

    cls = type("Huge", (_Huge,), {"value": value})
    api.register_method(cls, replace=True)
    try:
        data = tiny(simulation={"dt": 0.05, "duration": 0.3}, methods=[{"name": cls.name}])
        row = api.run(data).summary.iloc[0]
    finally:
        api.unregister_method(cls.name)
    assert row["status"] == status, row["message"]
    if status == "diverged":
        assert "torques τ = Hθ̈ + b overflowed at t = 0.05 s" in row["message"]
        assert row["failure_time_s"] == 0.05
    for col in ("rms_torque_Nm", "peak_torque_Nm", "max_joint_speed_rad_s"):
        assert np.isfinite(row[col]), (col, row[col])
    assert row["rms_torque_Nm"] <= row["peak_torque_Nm"]
    if status == "ok":
        assert row["torque_cost"] == np.inf  # ½τᵀH⁻¹τ ~ 1e558: beyond float, not NaN
