"""Results are never lost, and nothing is deleted that torqueopt did not write.

Every destructive case runs inside the test's tmp_path (the working directory and
$HOME are moved there where the case needs them).
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import signal
import stat
import subprocess
from pathlib import Path

import pytest
import tomli_w
from conftest import LONG, one_error_line, tiny
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.core.config import parse_config
from torqueopt_cli.exceptions import ConfigError, ResultsError
from torqueopt_cli.paper import experiments as paper
from torqueopt_cli.runtime import interrupts
from torqueopt_cli.store.outdir import (
    MARKER,
    check_target,
    lock_path,
    read_marker,
    write_marker,
    writer_lock,
)

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent


def _config(tmp_path, filename="tiny.toml", **changes):
    data = tiny(**changes)
    path = tmp_path / filename
    path.write_text(tomli_w.dumps(data))
    return path


# --------------------------------------------------------------------------- names


UNSAFE = [".", "..", ".hidden", "a/b", "a\\b", "a\0b", ""]


@pytest.mark.parametrize("value", UNSAFE)
@pytest.mark.parametrize("field", ["name", "scenario", "label"])
def test_names_must_be_one_safe_path_component(field, value):
    data = tiny()
    where = {"name": "name", "scenario": "scenarios[0].name", "label": "methods[0].label"}[field]
    if field == "name":
        data["name"] = value
    elif field == "scenario":
        data["scenarios"][0]["name"] = value
    else:
        data["methods"][0]["label"] = value
    with pytest.raises(ConfigError) as info:
        parse_config(data, "c.toml")
    assert str(info.value).startswith(f"c.toml: {where}: ")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("filename", ["..toml", ".hidden.toml"])
def test_file_stem_used_as_name_must_be_safe(tmp_path, monkeypatch, filename):
    monkeypatch.chdir(tmp_path)  # results/<name> is relative to the working directory
    path = _config(tmp_path, filename, name=None)
    result = runner.invoke(app, ["run", str(path), "-q"])
    assert result.exit_code == 2
    assert f"{path}: name: no `name` given" in one_error_line(result)


def test_dot_dot_name_with_force_wipes_nothing(tmp_path, monkeypatch):
    # name = ".." made results/<name> the working directory itself.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "other").mkdir(parents=True)
    (tmp_path / "results" / "other" / "summary.csv").write_text("keep")
    for name in (".", ".."):
        path = _config(tmp_path, name=name)
        result = runner.invoke(app, ["run", str(path), "--force", "-q"])
        assert result.exit_code == 2
        assert "name: must be a file or folder name" in one_error_line(result)
    assert (tmp_path / "results" / "other" / "summary.csv").read_text() == "keep"
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["other"]


def test_safe_names_still_accepted():
    data = tiny()
    data["name"] = "a.b-c_1"
    data["scenarios"][0]["name"] = "line.v2"
    data["methods"][0]["label"] = "pinv:fast.1"
    assert parse_config(data, "c.toml").name == "a.b-c_1"


# --------------------------------------------------------------------------- --force

SWEEP = """
name = "tinysweep"
[simulation]
dt = 0.05
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.01, duration = 0.1 }
[[methods]]
name = "pseudoinverse"
[sweep.grid]
"joint_limits.mu" = [20, 200]
"""


@pytest.fixture
def configs(tmp_path):
    """A tiny run config, a tiny sweep config and a one-experiment paper config dir (0.05 s)."""
    cfg = tmp_path / "cfg"
    (cfg / "paper").mkdir(parents=True)
    run = _config(cfg)
    sweep = cfg / "sweep.toml"
    sweep.write_text(SWEEP)
    text = (paper.CONFIG_DIR / "line_limits.toml").read_text(encoding="utf-8")
    text, k = re.subn(r"(?m)^duration = 10\.0", "duration = 0.05", text)
    assert k == 1
    (cfg / "paper" / "line_limits.toml").write_text(text, encoding="utf-8")
    return {"run": run, "sweep": sweep, "paper": cfg / "paper"}


def _write_args(command, configs, out, *extra):
    """Arguments of `command` (run, reproduce or sweep) writing to `out`."""
    if command == "run":
        return ["run", str(configs["run"]), "--out", str(out), "-q", *extra]
    if command == "sweep":
        return ["sweep", str(configs["sweep"]), "--out", str(out), "-q", "-j", "1", *extra]
    return ["reproduce", "--quick", "--configs", str(configs["paper"]), "-e", "line_limits",
            "--no-figures", "--jobs", "1", "--out", str(out), "-q", *extra]  # fmt: skip


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under `root` with its content (None for directories)."""
    return {
        str(p.relative_to(root)): None if p.is_dir() else p.read_bytes()
        for p in sorted(root.rglob("*"))
    }


COMMANDS = ["run", "reproduce", "sweep"]


@pytest.mark.parametrize("command", COMMANDS)
def test_force_refuses_a_folder_torqueopt_did_not_write(tmp_path, configs, command):
    # sweep --force deleted any folder holding a config.toml; run/reproduce any folder at all.
    project = tmp_path / "project"
    (project / "src").mkdir(parents=True)
    (project / "config.toml").write_text("mine")
    (project / "thesis.tex").write_text("years of work")
    (project / "src" / "main.py").write_text("print()")
    before = _tree(project)
    result = runner.invoke(app, _write_args(command, configs, project, "--force"))
    assert result.exit_code == 2
    line = one_error_line(result)
    assert "not a torqueopt results directory (no .torqueopt-results file)" in line
    assert _tree(project) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg", "project"]  # no leftovers


@pytest.mark.parametrize("command", COMMANDS)
def test_force_refuses_a_file(tmp_path, configs, command):
    target = tmp_path / "notes.txt"
    target.write_text("precious")
    result = runner.invoke(app, _write_args(command, configs, target, "--force"))
    assert result.exit_code == 2
    assert "exists and is not a directory" in one_error_line(result)
    assert target.read_text() == "precious"


@pytest.mark.parametrize("command", COMMANDS)
def test_force_never_replaces_cwd_its_parents_or_home(tmp_path, configs, command, monkeypatch):
    # Each of them even carries a marker: the place alone is refused.
    home, work = tmp_path / "home", tmp_path / "home" / "work" / "sub"
    work.mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(work)
    for d in (work, work.parent, home):
        write_marker(d, "run")
        (d / "summary.csv").write_text("keep")
    before = _tree(tmp_path)
    cases = {
        ".": "is the working directory",
        str(work): "is the working directory",
        "..": "is a parent of the working directory",
        "../..": "is a parent of the working directory",
        str(home): "is a parent of the working directory",  # home is above the cwd here
    }
    for out, why in cases.items():
        result = runner.invoke(app, _write_args(command, configs, out, "--force"))
        assert result.exit_code == 2, (out, result.output)
        assert f"{why}; torqueopt never writes results there" in one_error_line(result)
    monkeypatch.chdir(tmp_path)  # home is then no parent of the working directory
    result = runner.invoke(app, _write_args(command, configs, home, "--force"))
    assert result.exit_code == 2
    assert "is the home directory" in one_error_line(result)
    assert _tree(tmp_path) == before


def test_root_is_never_a_target():
    # Checked only (check_target never deletes): no command is pointed at / in a test.
    for force in (False, True):
        with pytest.raises(ResultsError, match="is a parent of the working directory"):
            check_target(Path("/"), force)


@pytest.mark.parametrize("command", COMMANDS)
def test_force_replaces_what_torqueopt_wrote(tmp_path, configs, command):
    out = tmp_path / "res"
    for _ in range(2):  # written, then replaced with --force
        result = runner.invoke(app, _write_args(command, configs, out, "--force"))
        assert result.exit_code == 0, result.output
        marker = read_marker(out)
        assert marker is not None and marker["kind"] == command
        assert marker["schema_version"] == 1 and marker["created"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg", "res"]  # no lock, no stage
    if command == "reproduce":  # every experiment directory is marked too
        for sub in ("line_limits", "line_limits/half_dt", "line_limits/rk4"):
            assert read_marker(out / sub)["kind"] == "run"
    # An empty directory holds nothing to lose: --force may replace it as well.
    empty = tmp_path / "empty"
    empty.mkdir()
    assert runner.invoke(app, _write_args(command, configs, empty)).exit_code == 2
    result = runner.invoke(app, _write_args(command, configs, empty, "--force"))
    assert result.exit_code == 0, result.output
    assert read_marker(empty)["kind"] == command


@pytest.mark.parametrize("exchange", [True, False])
def test_force_replaces_in_one_step_where_the_system_can(tmp_path, monkeypatch, exchange):
    # Two renames (out → .old, stage → out) left no `out` to a SIGKILL between them.
    from torqueopt_cli.store import outdir

    cfg = _config(tmp_path)
    out = tmp_path / "res"
    assert runner.invoke(app, ["run", str(cfg), "-o", str(out), "-q"]).exit_code == 0
    first = read_marker(out)["files"]
    if not exchange:  # a system or file system without renameat2's RENAME_EXCHANGE
        monkeypatch.setattr(outdir, "_renameat2", lambda: None)
    real = os.rename
    moved = []

    def rename(src, dst, *args, **kwargs):
        moved.append(Path(src))
        return real(src, dst, *args, **kwargs)

    monkeypatch.setattr(outdir.os, "rename", rename)
    result = runner.invoke(app, ["run", str(cfg), "-o", str(out), "-q", "--force"])
    assert result.exit_code == 0, result.output
    if exchange and outdir._renameat2() is not None:
        assert out not in moved  # never moved away: swapped with the stage
    else:
        assert out in moved
    assert read_marker(out)["files"] == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res", "tiny.toml"]  # nothing left


def test_results_without_marker_are_still_read_but_not_replaced(tmp_path, configs):
    out = tmp_path / "old"
    assert runner.invoke(app, _write_args("run", configs, out)).exit_code == 0
    (out / MARKER).unlink()  # as written before the marker existed
    assert runner.invoke(app, ["compare", str(out)]).exit_code == 0
    assert (
        runner.invoke(app, ["plot", str(out), "--format", "png", "--kind", "joints"]).exit_code == 0
    )
    result = runner.invoke(app, _write_args("run", configs, out, "--force"))
    assert result.exit_code == 2 and "no .torqueopt-results file" in one_error_line(result)


def test_committed_paper_results_carry_the_marker():
    # `torqueopt reproduce --force` regenerates results/paper, as docs/paper.md says.
    root = ROOT / "results" / "paper"
    assert read_marker(root)["kind"] == "reproduce"
    experiments = [p.parent for p in root.rglob("summary.csv")]
    assert len(experiments) == 4 * len(paper.EXPERIMENTS)
    for d in experiments:
        assert read_marker(d)["kind"] == "run", d
    assert check_target(root, force=True) is True


# --------------------------------------------------------------------------- where OUT can be


@pytest.mark.parametrize("command", COMMANDS)
def test_out_under_a_regular_file_is_a_one_line_error(tmp_path, configs, command):
    (tmp_path / "file").write_text("x")
    for out in (tmp_path / "file" / "res", tmp_path / "file" / "deeper" / "res"):
        result = runner.invoke(app, _write_args(command, configs, out))
        assert result.exit_code == 2
        assert f"cannot be created: {tmp_path / 'file'} is not a directory" in one_error_line(
            result
        )
    assert (tmp_path / "file").read_text() == "x"


@pytest.mark.parametrize("command", COMMANDS)
def test_out_in_a_read_only_directory_is_a_one_line_error(tmp_path, configs, command, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if os.geteuid() == 0:  # root may write anyway: answer as the kernel would for a user
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == locked else real(p, m))
    try:
        result = runner.invoke(app, _write_args(command, configs, locked / "res"))
    finally:
        locked.chmod(0o700)
    assert result.exit_code == 2
    assert f"cannot be created: {locked} is not writable" in one_error_line(result)
    assert not any(locked.iterdir())


@pytest.fixture
def umask():
    """Set the process umask for one test."""
    previous = os.umask(0o022)
    try:
        yield os.umask
    finally:
        os.umask(previous)


@pytest.mark.parametrize("mask", [0o027])
@pytest.mark.parametrize("command", COMMANDS)
def test_results_directories_follow_the_umask(tmp_path, configs, command, umask, mask):
    umask(mask)
    out = tmp_path / "res"
    extra = ["--timeseries"] if command == "sweep" else []
    result = runner.invoke(app, _write_args(command, configs, out, *extra))
    assert result.exit_code == 0, result.output
    sub = {
        "run": ["timeseries"],
        "sweep": ["cases", "timeseries"],
        "reproduce": ["line_limits", "line_limits/timeseries", "line_limits/rk4"],
    }[command]
    for d in [out, *(out / s for s in sub)]:
        assert stat.S_IMODE(d.stat().st_mode) == 0o777 & ~mask, d


# --------------------------------------------------------------------------- one writer


def test_writer_lock_is_exclusive_and_removes_its_file(tmp_path):
    out = tmp_path / "res"
    with writer_lock(out):
        assert lock_path(out).is_file()
        with pytest.raises(ResultsError, match="another torqueopt process is writing"):
            with writer_lock(out):
                pass
    assert not lock_path(out).exists()
    lock_path(out).write_text("")  # left by a killed writer: its lock died with it
    with writer_lock(out):
        pass
    assert not lock_path(out).exists()


def test_writer_lock_retries_when_its_file_was_replaced(tmp_path, monkeypatch):
    # The previous holder deletes the lock file just after we opened it: the lock we then
    # get is on a file nobody else will open, so we must lock the one on disk instead.
    out = tmp_path / "res"
    real, calls = fcntl.flock, []

    def flock(fd, op):
        real(fd, op)
        calls.append(fd)
        if len(calls) == 1:
            os.unlink(lock_path(out))
            lock_path(out).write_text("")

    monkeypatch.setattr(fcntl, "flock", flock)
    with writer_lock(out):
        assert len(calls) == 2
        with open(lock_path(out)) as other, pytest.raises(BlockingIOError):
            real(other.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_concurrent_runs_one_out_second_fails_nothing_removed(tmp_path, configs, start_paused):
    config = tmp_path / "long.toml"
    config.write_text(LONG)
    out = tmp_path / "res"
    args = ["run", str(config), "--out", str(out), "-q", "-j", "1"]
    paused = ("torqueopt_cli.runner.case:simulate_scenario", "before")
    # A new OUT: the first writer is paused while simulating, holding the lock.
    first = start_paused(args, *paused)
    second = runner.invoke(app, args)
    assert second.exit_code == 2
    assert one_error_line(second) == (
        f"error: {out}: another torqueopt process is writing this results directory"
    )
    first.kill()
    first.wait()
    assert not out.exists()
    # An existing result, both writers with --force: the loser removes nothing, and neither
    # does the killed winner.
    assert runner.invoke(app, args).exit_code == 0  # the lock the killed run left is harmless
    before = _tree(out)
    first = start_paused([*args, "--force"], *paused)
    for command in COMMANDS:
        result = runner.invoke(app, _write_args(command, configs, out, "--force"))
        assert result.exit_code == 2
        assert "another torqueopt process is writing this results directory" in (
            one_error_line(result)
        )
    assert _tree(out) == before
    first.kill()
    first.wait()
    assert _tree(out) == before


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


# --------------------------------------------------------------------------- signals

SIGNALS = {"SIGINT": (signal.SIGINT, 130, "interrupted"),
           "SIGTERM": (signal.SIGTERM, 143, "terminated")}  # fmt: skip
#: Ctrl-C reaches the whole process group (workers included), `kill` the parent only.
SENT = {"SIGINT-to-group": ("SIGINT", True), "SIGTERM-to-parent": ("SIGTERM", False)}


def _alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie does not)."""
    try:
        stat_line = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat_line.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _workers(pid: int) -> list[int]:
    """The pool worker processes among `pid`'s children (Linux /proc)."""
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    out = []
    for child in map(int, children):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except FileNotFoundError:
            continue
        if b"resource_tracker" not in cmdline:  # the tracker ends by itself after the parent
            out.append(child)
    return out


def _stop(proc, signum: int, group: bool = False) -> str:
    """Send `signum` to the paused process (or its process group, as Ctrl-C does); its
    stderr once it has ended."""
    (os.killpg if group else os.kill)(proc.pid, signum)
    _, stderr = proc.communicate(timeout=120)  # a hang guard, not a timing assertion
    return stderr.decode()


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith(".paused-"))


# Paused before the first case (stage and marker written), and after the first time series.
RUN_PAUSES = {
    "simulating": ("torqueopt_cli.runner.case:simulate_scenario", "before", ""),
    "timeseries": ("torqueopt_cli.runner.execute:write_timeseries", "after", "timeseries"),
}


@pytest.mark.parametrize("pause", list(RUN_PAUSES))
@pytest.mark.parametrize("name", list(SIGNALS))
def test_signal_removes_the_partial_run(tmp_path, start_paused, name, pause):
    # SIGTERM left .res.partial-* behind; SIGINT exited 130 without a word.
    signum, code, word = SIGNALS[name]
    config = tmp_path / "long.toml"
    config.write_text(LONG)
    out = tmp_path / "res"
    target, when, match = RUN_PAUSES[pause]
    args = ["run", config, "--out", out, "-q", "-j", "1"]
    proc = start_paused(args, target, when, match=match, stderr=subprocess.PIPE)
    assert any(p.name.startswith(".res.partial-") for p in tmp_path.iterdir())
    stderr = _stop(proc, signum)
    assert proc.returncode == code
    assert stderr.splitlines() == [f"{word}: {out} not written"]
    assert _leftovers(tmp_path) == ["long.toml"]  # no results, no stage, no lock file


@pytest.mark.parametrize("name", list(SIGNALS))
def test_signal_keeps_the_results_it_would_replace(tmp_path, start_paused, name):
    signum, code, word = SIGNALS[name]
    config = tmp_path / "long.toml"
    config.write_text(LONG)
    out = tmp_path / "res"
    args = ["run", config, "--out", out, "-q", "-j", "1"]
    assert runner.invoke(app, list(map(str, args))).exit_code == 0
    before = _tree(out)
    proc = start_paused([*args, "--force"], "torqueopt_cli.runner.case:simulate_scenario", "before",
                        stderr=subprocess.PIPE)  # fmt: skip
    assert _stop(proc, signum).splitlines() == [f"{word}: {out} not replaced"]
    assert proc.returncode == code
    assert _tree(out) == before and _leftovers(tmp_path) == ["long.toml", "res"]


PARALLEL = {  # (command, where the parent pauses once its workers are started)
    "run": "torqueopt_cli.runner.execute:as_completed",
    "reproduce": "torqueopt_cli.paper.reproduce:as_completed",
}


@pytest.mark.parametrize("sent", list(SENT))
@pytest.mark.parametrize("command", list(PARALLEL))
def test_signal_stops_the_workers(tmp_path, configs, start_paused, command, sent):
    # The workers may still be starting: one that saw Ctrl-C first would print a traceback.
    name, group = SENT[sent]
    signum, code, word = SIGNALS[name]
    config = tmp_path / "long.toml"
    config.write_text(LONG)
    out = tmp_path / "res"
    if command == "run":
        args = ["run", config, "--out", out, "-q", "-j", "2"]
    else:
        args = _write_args("reproduce", configs, out)
        args[args.index("--jobs") + 1] = "2"
    proc = start_paused(args, PARALLEL[command], "after", stderr=subprocess.PIPE,
                        start_new_session=True)  # fmt: skip
    workers = _workers(proc.pid)
    assert len(workers) == 2 and all(map(_alive, workers))
    assert _stop(proc, signum, group).splitlines() == [f"{word}: {out} not written"]
    assert proc.returncode == code
    assert not any(map(_alive, workers))
    assert not any(p.name.startswith(".res") for p in tmp_path.iterdir()) and not out.exists()


@pytest.mark.parametrize("sent", list(SENT))
def test_signal_stops_a_sweep_and_keeps_its_cases(tmp_path, configs, start_paused, sent):
    name, group = SENT[sent]
    signum, code, word = SIGNALS[name]
    out = tmp_path / "sw"
    args = _write_args("sweep", configs, out)
    args[args.index("-j") + 1] = "2"
    proc = start_paused(args, "torqueopt_cli.sweep.store:SweepStore.write_case", "after",
                        stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
    workers = _workers(proc.pid)
    assert workers and all(map(_alive, workers))
    assert _stop(proc, signum, group).splitlines() == [
        f"{word}: 1 of 2 cases saved in {out}; run the same command with --resume to finish"
    ]
    assert proc.returncode == code
    assert not any(map(_alive, workers))
    assert len(list((out / "cases").glob("*.json"))) == 1 and not (out / "summary.csv").exists()
    assert not lock_path(out).exists()
    result = runner.invoke(app, _write_args("sweep", configs, out, "--resume"))
    assert result.exit_code == 0, result.output


@pytest.fixture
def handlers():
    """`interrupts.install` in this process, the previous handlers restored afterwards."""
    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    interrupts.install()
    yield
    for s, handler in previous.items():
        signal.signal(s, handler)
    interrupts._state.update(signum=None, deferring=0, note="")


def test_signal_during_the_final_renames_waits_for_them(handlers):
    with pytest.raises(interrupts.Interrupted) as info:
        with interrupts.deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            done = True  # reached: the handler held the signal back
    assert done and info.value.signum == signal.SIGTERM
    os.kill(os.getpid(), signal.SIGINT)  # a second signal while cleaning up: ignored
    assert interrupts.received() == signal.SIGTERM


# --------------------------------------------------------------------------- --resume

SWEEP_TABLE = '[sweep.grid]\n"joint_limits.mu" = [20]\n'
NOT_A_SWEEP = {
    # The hostile tester's folder: --resume replaced config.toml, then --force deleted it all.
    "user-files": {"config.toml": "mine", "thesis.tex": "thesis"},
    "extra-file": {"config.toml": SWEEP_TABLE, "thesis.tex": "thesis"},
    "hidden-dir": {"config.toml": SWEEP_TABLE, ".git/HEAD": "ref: refs/heads/main"},
    "config-not-toml": {"config.toml": "mine = "},
    "config-no-sweep": {"config.toml": 'name = "tinysweep"\n'},
    "foreign-case": {"config.toml": SWEEP_TABLE, "cases/notes.json": "[1, 2]"},
    "file-in-cases": {"config.toml": SWEEP_TABLE, "cases/notes.txt": "mine"},
    "summary-is-dir": {"config.toml": SWEEP_TABLE, "summary.csv/data.txt": "mine"},
}


@pytest.mark.parametrize("files", NOT_A_SWEEP.values(), ids=NOT_A_SWEEP)
def test_resume_refuses_an_unmarked_folder_no_sweep_wrote(tmp_path, configs, files):
    project = tmp_path / "proj"
    (project / "cases").mkdir(parents=True)
    for name, text in files.items():
        (project / name).parent.mkdir(parents=True, exist_ok=True)
        (project / name).write_text(text)
    before = _tree(tmp_path)
    result = runner.invoke(app, _write_args("sweep", configs, project, "--resume"))
    assert result.exit_code == 2, result.output
    assert one_error_line(result).startswith(f"error: {project}: ")
    assert _tree(tmp_path) == before  # no marker planted: --force still refuses it
    result = runner.invoke(app, _write_args("sweep", configs, project, "--force"))
    assert result.exit_code == 2 and "no .torqueopt-results file" in one_error_line(result)
    assert _tree(tmp_path) == before


def test_resume_completes_a_sweep_written_before_the_marker(tmp_path, configs):
    out = tmp_path / "old"
    assert runner.invoke(app, _write_args("sweep", configs, out, "--timeseries")).exit_code == 0
    (out / MARKER).unlink()
    (out / "summary.csv").unlink()
    next((out / "cases").glob("*.json")).unlink()
    (out / ".summary.csv.0123456789abcdef.tmp").write_text("left by a killed sweep")
    result = runner.invoke(app, _write_args("sweep", configs, out, "--resume", "--timeseries"))
    assert result.exit_code == 0, result.output
    assert read_marker(out)["kind"] == "sweep"
    assert json.loads((out / "metadata.json").read_text())["cases_run"] == 1


@pytest.mark.parametrize("marked", [True, False], ids=["marked", "unmarked"])
def test_resume_refuses_the_sweep_of_another_config(tmp_path, configs, marked):
    out = tmp_path / "sw"
    assert runner.invoke(app, _write_args("sweep", configs, out)).exit_code == 0
    if not marked:
        (out / MARKER).unlink()
    other = tmp_path / "cfg" / "other.toml"
    other.write_text(SWEEP.replace('name = "tinysweep"', 'name = "other"'))
    before = _tree(tmp_path)
    result = runner.invoke(app, ["sweep", str(other), "--out", str(out), "-q", "--resume"])
    assert result.exit_code == 2, result.output
    line = one_error_line(result)
    assert "'tinysweep'" in line and "'other'" in line and "another --out" in line
    assert _tree(tmp_path) == before
    # The same sweep with a grown grid resumes: only the new case runs.
    grown = SWEEP.replace("[20, 200]", "[20, 200, 2000]")
    configs["sweep"].write_text(grown)
    result = runner.invoke(app, _write_args("sweep", configs, out, "--resume"))
    assert result.exit_code == 0, result.output
    assert json.loads((out / "metadata.json").read_text())["cases_run"] == 1
    assert "2000" in (out / "config.toml").read_text()


@pytest.mark.parametrize("sub", ["cases", "timeseries"])
def test_resume_never_writes_through_a_symlinked_subfolder(tmp_path, configs, sub):
    out = tmp_path / "sw"
    assert runner.invoke(app, _write_args("sweep", configs, out, "--timeseries")).exit_code == 0
    next((out / "cases").glob("*.json")).unlink()  # one case to run again
    elsewhere = tmp_path / "elsewhere"
    (out / sub).rename(elsewhere)
    (out / sub).symlink_to(elsewhere)
    before = _tree(tmp_path)
    result = runner.invoke(app, _write_args("sweep", configs, out, "--resume", "--timeseries"))
    assert result.exit_code == 2, result.output
    line = one_error_line(result)
    assert f"{out / sub}: " in line and "symbolic link" in line
    assert _tree(tmp_path) == before


# --------------------------------------------------------------------------- a hostile user's


def test_force_keeps_the_users_own_files_in_a_results_folder(tmp_path):
    # --force replaced the folder whole: a notes file and a folder of the user's were gone.
    cfg = _config(tmp_path)
    out = tmp_path / "keep"
    assert runner.invoke(app, ["run", str(cfg), "-o", str(out), "-q"]).exit_code == 0
    assert sorted(read_marker(out)["files"]) == sorted(
        p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and p.name != MARKER
    )
    drawn = runner.invoke(app, ["plot", str(out)])  # figures/: torqueopt's own, replaced
    assert drawn.exit_code == 0, drawn.output
    assert runner.invoke(app, ["run", str(cfg), "-o", str(out), "-q", "--force"]).exit_code == 0
    (out / "notes.txt").write_text("mine")
    (out / "mine").mkdir()
    (out / "mine" / "data").write_text("x")
    result = runner.invoke(app, ["run", str(cfg), "-o", str(out), "-q", "--force"])
    line = one_error_line(result, "holds files torqueopt did not write (mine/data, notes.txt)")
    assert "move them out first" in line
    assert (out / "notes.txt").read_text() == "mine" and (out / "mine" / "data").is_file()


@pytest.mark.parametrize(
    "target",
    ["timeseries/line__pseudoinverse.parquet", ".torqueopt-results", "events.csv", "new.md"],
)
def test_output_files_are_never_written_inside_a_results_folder(tmp_path, target):
    cfg = _config(tmp_path)
    out = tmp_path / "r"
    other = tmp_path / "other"
    for folder in (out, other):
        assert runner.invoke(app, ["run", str(cfg), "-o", str(folder), "-q"]).exit_code == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for args in (["compare", str(out), "-o", str(out / target)],
                 ["compare", str(other), "-o", str(out / target)],
                 ["compare", str(other), "--plot", str(out / "x.png")]):  # fmt: skip
        result = runner.invoke(app, args)
        one_error_line(result, f"is inside the torqueopt results folder {out}")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_parent_folder_read_by_compare_and_plot_skips_hidden_partial_trees(tmp_path):
    # A run killed before its final rename leaves .NAME.partial-…: compare read it as results.
    import shutil

    cfg = _config(tmp_path)
    parent = tmp_path / "res"
    assert runner.invoke(app, ["run", str(cfg), "-o", str(parent / "good"), "-q"]).exit_code == 0
    shutil.copytree(parent / "good", parent / ".good.partial-deadbeef")
    shutil.copytree(parent / "good", parent / ".good.old-deadbeef")
    result = runner.invoke(app, ["compare", str(parent), "--format", "csv"])
    assert result.exit_code == 0, result.output
    assert "partial" not in result.stdout and "old-" not in result.stdout
    drawn = runner.invoke(app, ["plot", str(parent), "--kind", "path", "-o", str(tmp_path / "f")])
    assert drawn.exit_code == 0, drawn.output
    assert not [p for p in (tmp_path / "f").rglob("*") if "partial" in str(p) or "old-" in str(p)]


def test_timeseries_format_with_no_timeseries_is_refused(tmp_path):
    cfg = _config(tmp_path)
    out = tmp_path / "r"
    result = runner.invoke(app, ["run", str(cfg), "-o", str(out), "--timeseries", "csv",
                                 "--no-timeseries"])  # fmt: skip
    assert "--timeseries" in one_error_line(result, "give one of the two")
    assert not out.exists()


@pytest.mark.parametrize("suffix", ["..", "../"])
def test_a_results_folder_named_through_dotdot_is_refused(tmp_path, suffix):
    # 'x/..' names x's parent by its child: its lock and staging siblings went inside x.
    cfg = _config(tmp_path)
    (tmp_path / "x").mkdir()
    before = _tree(tmp_path)
    for force in ([], ["--force"]):
        result = runner.invoke(app, ["run", str(cfg), "-o", f"{tmp_path / 'x'}/{suffix}", "-q",
                                     *force])  # fmt: skip
        one_error_line(result, "give the results folder by its own name")
    assert _tree(tmp_path) == before


def test_force_after_plot_of_a_reproduce_folder_and_its_experiment_alone(tmp_path, configs):
    # plot writes figures/<experiment>/… into a reproduce folder, and an experiment's reruns
    # (half_dt/, rk4/, …) are moved in after its own marker was written: --force refused
    # both as files torqueopt did not write.
    from torqueopt_cli.store.outdir import foreign_files

    out = tmp_path / "rq"
    assert runner.invoke(app, _write_args("reproduce", configs, out)).exit_code == 0
    exp = out / "line_limits"
    assert "half_dt/summary.csv" in read_marker(exp)["files"]
    assert foreign_files(exp, read_marker(exp)) == []
    drawn = runner.invoke(app, ["plot", str(out), "--kind", "path", "--format", "png"])
    assert drawn.exit_code == 0, drawn.output
    assert list((out / "figures" / "line_limits").glob("*.png"))
    alone = runner.invoke(app, ["plot", str(exp), "--kind", "path", "--format", "pdf"])
    assert alone.exit_code == 0, alone.output
    assert list((exp / "figures").glob("*.pdf"))
    result = runner.invoke(app, _write_args("reproduce", configs, out, "--force"))
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize(
    ("own", "refused"),
    [
        ("figures/x.svg", True),  # plot writes PNG and PDF only
        ("notes/figures/photo.png", True),  # not plot's folder
        ("figures/a/b/deep.png", True),
        ("figures/drafts/thesis_fig3.pdf", True),  # not a name plot writes
        ("figures/line_path.png", False),
        ("figures/joint4_comparison.pdf", False),
        ("__pycache__/torqueopt_steps.cpython-311.pyc", False),  # an export's module imported
        (".DS_Store", False),
        ("timeseries/.DS_Store", False),
    ],
)
def test_force_tells_the_users_files_from_what_torqueopt_and_the_system_add(tmp_path, own, refused):
    cfg = _config(tmp_path)
    out = tmp_path / "r"
    assert runner.invoke(app, ["run", str(cfg), "-o", str(out), "-q"]).exit_code == 0
    (out / own).parent.mkdir(parents=True, exist_ok=True)
    (out / own).write_text("mine")
    result = runner.invoke(app, ["run", str(cfg), "-o", str(out), "-q", "--force"])
    if refused:
        one_error_line(result, f"holds files torqueopt did not write ({own})")
        assert (out / own).read_text() == "mine"
    else:
        assert result.exit_code == 0, result.output
        assert not (out / own).exists()
