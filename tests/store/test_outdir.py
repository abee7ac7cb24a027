"""Results folders (`store/outdir.py`): results are never lost, and nothing is deleted that
torqueopt did not write.

Every destructive case runs inside the test's tmp_path (the working directory and
$HOME are moved there where the case needs them)."""

from __future__ import annotations

import fcntl
import os
import signal
import stat
from pathlib import Path

import pandas as pd
import pytest
from conftest import (
    LONG,
    _tiny_config,
    _tree,
    _write_args,
    one_error_line,
    runner,
)

from torqueopt_cli.cli import app
from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.paper import experiments as paper
from torqueopt_cli.store.outdir import (
    MARKER,
    check_target,
    lock_path,
    read_marker,
    write_marker,
    writer_lock,
)

ROOT = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------- --force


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

    cfg = _tiny_config(tmp_path)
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
    # main, half_dt, rk4, rk4_half_dt and the claims' reference, per experiment
    assert len(experiments) == 5 * len(paper.EXPERIMENTS)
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


# --------------------------------------------------------------------------- a hostile user's


def test_force_keeps_the_users_own_files_in_a_results_folder(tmp_path):
    # --force replaced the folder whole: a notes file and a folder of the user's were gone.
    cfg = _tiny_config(tmp_path)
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


@pytest.mark.parametrize("suffix", ["..", "../"])
def test_a_results_folder_named_through_dotdot_is_refused(tmp_path, suffix):
    # 'x/..' names x's parent by its child: its lock and staging siblings went inside x.
    cfg = _tiny_config(tmp_path)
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
    cfg = _tiny_config(tmp_path)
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
