"""The CLI through typer.testing.CliRunner: run, validate, list, bad configs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.store.schema import EVENT_COLUMNS, SUMMARY_COLUMNS, TIMING_COLUMNS

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]

SMALL = """
name = "small"
[simulation]
dt = 0.01
duration = 0.5
[joint_limits]
mu = 20.0
eta = 0.9
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.5 }
[[scenarios]]
name = "circle"
trajectory = { kind = "circle", radius = 0.05, duration = 0.5 }
joint_limits = { enabled = false }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "qp:proxqp"
[[methods]]
name = "qp:daqp"
label = "daqp_fast"
"""


@pytest.fixture
def small_config(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def test_run_writes_every_file(small_config, tmp_path):
    out = tmp_path / "res"
    result = runner.invoke(app, ["run", str(small_config), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "torqueopt summary" in result.stdout
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary.columns) == list(SUMMARY_COLUMNS)
    assert len(summary) == 6 and set(summary["status"]) == {"ok"}
    assert set(summary["method"]) == {"pseudoinverse", "qp:proxqp", "daqp_fast"}
    assert (summary["steps"] == 50).all()
    assert list(pd.read_csv(out / "events.csv").columns) == list(EVENT_COLUMNS)
    ts = pd.read_parquet(out / "timeseries" / "line__qp-proxqp.parquet")
    assert len(ts) == 51 and {"t_s", "q1_rad", "tau6_Nm", "e_x_m"} <= set(ts.columns)
    meta = json.loads((out / "metadata.json").read_text())
    assert {"git_commit", "packages", "config_sha256", "created"} <= set(meta)
    assert "numpy" in meta["packages"]
    assert "[[scenarios]]" in (out / "config.toml").read_text()
    # The resolved config runs again and gives the same numbers (timings aside).
    again = tmp_path / "again"
    result = runner.invoke(app, ["run", str(out / "config.toml"), "--out", str(again), "-q"])
    assert result.exit_code == 0, result.output
    second = pd.read_csv(again / "summary.csv")
    cols = [c for c in SUMMARY_COLUMNS if c not in ("solve_time_median_us", "solve_time_p99_us",
                                                     "wall_time_s")]  # fmt: skip
    pd.testing.assert_frame_equal(summary[cols], second[cols])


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
    from torqueopt_cli.core.config import load_config
    from torqueopt_cli.runner.execute import PARALLEL_MIN_STEPS, auto_jobs, total_steps
    from torqueopt_cli.runner.plan import make_plan

    small = make_plan(load_config(small_config))
    assert total_steps(small) == 6 * 50 < PARALLEL_MIN_STEPS and auto_jobs(small) == 1
    paper = make_plan(load_config("configs/paper/line_limits.toml"))
    assert total_steps(paper) == len(paper.methods) * 10_000 >= PARALLEL_MIN_STEPS
    assert auto_jobs(paper) == min(os.cpu_count() or 1, len(paper.cases))


def test_rerun_never_overwrites(small_config, tmp_path):
    out = tmp_path / "res"
    assert runner.invoke(app, ["run", str(small_config), "--out", str(out), "-q"]).exit_code == 0
    before = (out / "summary.csv").read_bytes()
    result = runner.invoke(app, ["run", str(small_config), "--out", str(out), "-q"])
    assert result.exit_code == 2
    assert "--force" in result.stderr and "Traceback" not in result.output
    assert (out / "summary.csv").read_bytes() == before
    result = runner.invoke(app, ["run", str(small_config), "--out", str(out), "-q", "--force"])
    assert result.exit_code == 0
    assert not list(tmp_path.glob(".res.*"))  # no staging leftovers


def test_validate_and_list(small_config):
    result = runner.invoke(app, ["validate", str(small_config)])
    assert result.exit_code == 0 and "2 scenarios × 3 methods = 6 runs" in result.stdout
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    for word in ("puma560", "panda", "pseudoinverse", "null_space", "qp:proxqp", "clarabel"):
        assert word in result.stdout


def test_list_says_which_backends_run_on_their_native_api():
    from torqueopt_cli.methods.qp import KNOWN_BACKENDS, NATIVE

    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    rows = {}
    for line in result.stdout.splitlines():
        cells = [c.strip() for c in line.split("│")[1:-1]]
        if len(cells) == 4 and cells[0] in KNOWN_BACKENDS:
            rows[cells[0]] = cells[2]  # backend, installed, default API, how to install
    assert set(rows) == set(KNOWN_BACKENDS)
    for backend, api in rows.items():
        assert api.startswith("native" if backend in NATIVE else "qpsolvers"), (backend, api)
    for backend in NATIVE:  # nor does a method's description send it through qpsolvers
        assert f"with {backend} through qpsolvers" not in result.stdout
        assert f"with {backend} on its native API" in result.stdout or backend not in rows


def test_list_shows_each_methods_settings_with_defaults_and_origin():
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    text = result.stdout
    for setting in ("c = 1e-06", "warm_start = false", 'formula = "closed_form"', 'api = "native"'):
        assert setting in text, setting
    assert "built-in" in text


BAD = [
    ("[simulation]\ndt = -1", "simulation.dt"),
    ("[simulation]\ndtt = 1", "did you mean 'dt'"),
    ("[joint_limits]\neta = 1.5", "joint_limits.eta"),
    ("[joint_limits]\nmu = nan", "joint_limits.mu"),
    ("[robot]\nname = 'puma561'", "unknown robot"),
    ("[robot]\nname = 'missing.urdf'\ntip_frame = 'x'", "does not exist"),
    ("[robot]\nname = 'panda'\ntip_frame = 'nope'", "frame not in the model"),
    ("[robot]\nname = 'panda'", "does not straddle 0"),
    ("[[methods]]\nname = 'magic'", "unknown method"),
    ("[[methods]]\nname = 'qp:gurobi'", "not installed"),
    ("[[methods]]\nname = 'null_space'\ntorque_ranges = [1, 2]", "needs 6 values"),
    ("[[methods]]\nname = 'pseudoinverse'\nfoo = 1", "foo"),
    ("x = = 1", "malformed TOML"),
]


@pytest.mark.parametrize("snippet,expected", BAD, ids=[b[1] for b in BAD])
def test_bad_configs_exit_2_with_one_line(tmp_path, snippet, expected):
    base = textwrap.dedent(
        """
        [[scenarios]]
        name = "line"
        trajectory = { kind = "line" }
        """
    )
    if "[[methods]]" not in snippet:
        base += "\n[[methods]]\nname = 'pseudoinverse'\n"
    path = tmp_path / "bad.toml"
    path.write_text(snippet + "\n" + base)
    for command in ("validate", "run"):
        result = runner.invoke(app, [command, str(path), "--out", str(tmp_path / "o")]
                               if command == "run" else [command, str(path)])  # fmt: skip
        assert result.exit_code == 2, (command, result.output)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1, result.stderr
        assert expected in lines[0] and "Traceback" not in result.output
        assert not (tmp_path / "o").exists()


def test_missing_file(tmp_path):
    result = runner.invoke(app, ["validate", str(tmp_path / "none.toml")])
    assert result.exit_code == 2 and "does not exist" in result.stderr


def test_rk4_is_more_accurate_than_euler(tmp_path):
    errors = {}
    for integrator in ("euler", "rk4"):
        text = SMALL.replace("dt = 0.01", f'dt = 0.01\nintegrator = "{integrator}"')
        path = tmp_path / f"{integrator}.toml"
        path.write_text(text)
        out = tmp_path / integrator
        assert runner.invoke(app, ["run", str(path), "--out", str(out), "-q"]).exit_code == 0
        summary = pd.read_csv(out / "summary.csv").set_index(["scenario", "method"])
        errors[integrator] = summary["max_position_error_m"]
    # Euler's local error is O(dt³·θ⃛); RK4's is O(dt⁵): orders of magnitude apart at dt = 10 ms.
    assert (errors["rk4"] < 1e-2 * errors["euler"]).all(), errors


def test_console_entry_usage_errors_are_one_line():
    import subprocess
    import sys

    for args in (["run", "--bogus"], ["compare", "--format", "docx", "x"], ["nosuchcommand"]):
        proc = subprocess.run(
            [sys.executable, "-c", "from torqueopt_cli.cli import main; main()", *args],
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
        assert "Traceback" not in proc.stderr


def test_cartesian_feedback_removes_euler_drift(tmp_path):
    # r̈_d = r̈ − J̇θ̇ + Kp·e + Kd·ė (off by default; not in the paper): the closed loop corrects drift.
    errors = {}
    for name, feedback in (("open", ""), ("closed", "[feedback]\nkp = 400.0\nkd = 40.0\n")):
        path = tmp_path / f"{name}.toml"
        path.write_text(SMALL + feedback)
        out = tmp_path / name
        assert runner.invoke(app, ["run", str(path), "--out", str(out), "-q"]).exit_code == 0
        summary = pd.read_csv(out / "summary.csv").set_index(["scenario", "method"])
        errors[name] = summary["final_position_error_m"]
    assert (errors["closed"] < 0.5 * errors["open"]).all(), errors


# The console entry point in a subprocess, in the environments a shell gives it.
MAIN = [sys.executable, "-c", "from torqueopt_cli.cli import main; main()"]
ONE_METHOD = SMALL.split("[[methods]]")[0] + '[[methods]]\nname = "pseudoinverse"\n'


def _main(args, shell="", **kwargs) -> subprocess.CompletedProcess:
    """`torqueopt ARGS` as a subprocess; `shell`: redirections, e.g. ``>&-`` (fd 1 closed)."""
    cmd = ["sh", "-c", f'exec "$@" {shell}', "sh", *MAIN, *args] if shell else [*MAIN, *args]
    kwargs.setdefault("capture_output", True)
    return subprocess.run(cmd, cwd=ROOT, timeout=300, **kwargs)


@pytest.mark.parametrize("encoding", ["ascii", "latin-1"])
def test_output_the_encoding_cannot_represent_is_escaped(tmp_path, encoding):
    config = tmp_path / "one.toml"
    config.write_text(ONE_METHOD)
    env = {**os.environ, "PYTHONIOENCODING": encoding}
    done = _main(["validate", "configs/paper/line_limits.toml"], env=env)
    assert done.returncode == 0, done.stderr
    expected = "×" if encoding == "latin-1" else "\\xd7"  # "1 scenarios × 12 methods"
    assert f"1 scenarios {expected} 12 methods".encode(encoding) in done.stdout
    done = _main(["run", str(config), "--out", str(tmp_path / "res")], env=env)
    assert done.returncode == 0, done.stderr
    assert b"torqueopt summary" in done.stdout and b"results written to" in done.stderr
    assert (tmp_path / "res" / "summary.csv").is_file()
    done = _main(["compare", str(tmp_path / "res"), "--by", "method", "-s", "line"], env=env)
    assert done.returncode == 0, done.stderr
    assert b"pseudoinverse" in done.stdout and not done.stderr


@pytest.mark.parametrize("closed", [">&-", "2>&-", ">&- 2>&-"])
def test_closed_stdout_or_stderr(tmp_path, closed):
    config = tmp_path / "one.toml"
    config.write_text(ONE_METHOD)
    done = _main(["run", str(config), "--out", str(tmp_path / "res")], shell=closed, text=True)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr + done.stdout
    assert len(pd.read_csv(tmp_path / "res" / "summary.csv")) == 2
    if "2>&-" not in closed:
        assert "results written to" in done.stderr
    if closed == "2>&-":
        assert "torqueopt summary" in done.stdout
    # Errors keep their exit code; with stdout closed, the message is still on stderr.
    done = _main(["validate", str(tmp_path / "none.toml")], shell=closed, text=True)
    assert done.returncode == 2
    if "2>&-" not in closed:
        assert done.stderr.startswith("error: ") and "does not exist" in done.stderr


@pytest.mark.parametrize("args", [["list"], ["--help"]], ids=["list", "help"])
def test_reader_gone_exits_141_silently(args):
    """``torqueopt list | head -1``: the reader closes the pipe before all is written."""
    read, write = os.pipe()
    os.close(read)  # gone before the first write: EPIPE for sure
    try:
        done = _main(args, stdout=write, stderr=subprocess.PIPE, capture_output=False, text=True)
    finally:
        os.close(write)
    assert done.returncode == 141, done.stderr  # 128 + SIGPIPE, as for cat or grep
    assert done.stderr == ""
