"""The command line's contract (`cli/`: common, streams, run, bench, main): exit codes, one
``error:`` line and no traceback, the streams and their encodings, the console entry point."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest
import tomli_w
from conftest import CLI_SMALL, VALID, _write, runner, tiny
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torqueopt_cli.cli import app
from torqueopt_cli.store.schema import EVENT_COLUMNS, SUMMARY_COLUMNS, TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[2]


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
    cols = [c for c in SUMMARY_COLUMNS if c not in TIMING_COLUMNS]
    pd.testing.assert_frame_equal(summary[cols], second[cols])


def test_validate_and_list(small_config):
    result = runner.invoke(app, ["validate", str(small_config)])
    assert result.exit_code == 0 and "2 scenarios × 3 methods = 6 runs" in result.stdout
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    for word in ("puma560", "panda", "pseudoinverse", "null_space", "qp:proxqp", "clarabel"):
        assert word in result.stdout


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


# The console entry point in a subprocess, in the environments a shell gives it.
MAIN = [sys.executable, "-c", "from torqueopt_cli.cli import main; main()"]
ONE_METHOD = CLI_SMALL.split("[[methods]]")[0] + '[[methods]]\nname = "pseudoinverse"\n'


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


def test_paths_are_printed_as_written_not_as_markup(tmp_path):
    # 'res[old]' was printed as 'res' (rich markup), a different directory.
    path = _write(tmp_path, tiny())
    out = tmp_path / "res[old]"
    result = runner.invoke(app, ["run", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"results written to {out}" in result.stderr
    assert out.is_dir()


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
