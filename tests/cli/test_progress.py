"""What `torqueopt run` prints as it goes (`cli/progress.py`): the progress, the end report,
``-q``."""

from __future__ import annotations

import io
import shlex

import tomli_w
from conftest import CONFIG, LIMITED, run, runner
from rich.console import Console

from torqueopt_cli.cli import app
from torqueopt_cli.cli.progress import RunProgress, shown
from torqueopt_cli.core.loading import parse_config, read_toml
from torqueopt_cli.runner.execute import run_plan
from torqueopt_cli.runner.plan import make_plan


def test_end_report_names_the_failures_and_the_next_commands(tmp_path):
    result, out = run(tmp_path)
    err = result.stderr.splitlines()
    assert any(line.startswith("done in ") and "6 runs" in line for line in err), err
    failed = [line for line in err if line.strip().startswith("failed: ")]
    assert failed and all(line.split("failed: ")[1].startswith("tight / ") for line in failed)
    done = next(line for line in err if line.startswith("done in "))
    assert f"{len(failed)} failed" in done
    assert f"next: torqueopt compare {shlex.quote(str(out))}" in err
    assert any(line.strip() == f"torqueopt plot {shlex.quote(str(out))}" for line in err)
    # Without time series there is nothing to plot.
    again, out2 = run(tmp_path / "b", "--no-timeseries")
    assert f"next: torqueopt compare {shlex.quote(str(out2))}" in again.stderr
    assert "torqueopt plot" not in again.stderr


def test_quiet_prints_nothing(tmp_path):
    result, out = run(tmp_path, "-q")
    assert result.exit_code == 0 and result.stdout == "" and result.stderr == ""
    assert (out / "summary.csv").is_file()


def test_progress_counts_every_step_of_every_run(tmp_path):
    cfg = tmp_path / "p.toml"
    cfg.write_text(CONFIG)
    plan = make_plan(parse_config(read_toml(cfg), str(cfg), cfg))
    terminal = Console(file=io.StringIO(), force_terminal=True, width=100)
    assert shown(terminal, quiet=False) and not shown(terminal, quiet=True)
    assert not shown(Console(file=io.StringIO()), quiet=False)  # not a terminal: nothing drawn
    progress = RunProgress(terminal, plan, jobs=1, enabled=True)
    steps_seen = []

    def on_step(scenario, method, k, n):
        steps_seen.append((scenario, method, k, n))
        progress.on_step(scenario, method, k, n)

    with progress:
        run_plan(plan, None, on_case=progress.on_case, on_step=on_step)
    task = progress.progress.tasks[0]
    assert task.completed == task.total == sum(s.steps + 1 for s in plan.loaded.scenarios) * 3
    assert progress.step_task is None  # short runs: no bar of their own
    assert progress.done_runs == len(plan.cases) == 6
    assert {(s, m) for s, m, _, _ in steps_seen} == set(progress.steps)
    assert all(0 <= k < n for _, _, k, n in steps_seen)


def test_a_long_run_gets_a_bar_of_its_steps(tmp_path, monkeypatch):
    from torqueopt_cli.cli import progress as run_progress

    cfg = tmp_path / "p.toml"
    cfg.write_text(CONFIG)
    plan = make_plan(parse_config(read_toml(cfg), str(cfg), cfg))
    monkeypatch.setattr(run_progress, "LONG_RUN_STEPS", 20)  # these runs: 21 and 101 steps
    terminal = Console(file=io.StringIO(), force_terminal=True, width=100)
    assert RunProgress(terminal, plan, jobs=2, enabled=True).step_task is None  # workers
    progress = RunProgress(terminal, plan, jobs=1, enabled=True)
    assert progress.step_task is not None
    with progress:
        run_plan(plan, None, on_case=progress.on_case, on_step=progress.on_step)
    bar = progress.progress.tasks[1]
    assert bar.total == 101 and 0 < bar.completed < bar.total  # the last run's steps
    assert "null_space" in bar.fields["last"]


def _write(tmp_path, data):
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_the_end_report_counts_inaccurate_runs_apart(tmp_path):
    """run's closing lines: an inaccurate run is not 'failed ... at t = nan s' (it ran the
    whole task) but counted and named apart, with why."""
    loose = {"name": "qp:proxqp", "label": "loose", "accuracy": "high_accuracy",
             "solver_options": {"eps_abs": 1e-2, "eps_duality_gap_abs": 1e-2}}  # fmt: skip
    cfg = _write(tmp_path, {**LIMITED, "methods": [loose, {"name": "pseudoinverse"}]})
    result = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    err = result.stderr.splitlines()
    done = next(line for line in err if line.startswith("done in "))
    assert done.endswith("2 runs, 1 ok, 0 failed, 1 inaccurate"), done
    assert not any("failed: " in line or "nan" in line for line in err), err
    named = [line.strip() for line in err if line.strip().startswith("inaccurate: ")]
    assert len(named) == 1 and named[0].startswith("inaccurate: line / loose: high_accuracy")
    # The metadata and the API's results object count them apart too.
    import json

    from torqueopt_cli.api.results import load_results

    meta = json.loads((tmp_path / "out" / "metadata.json").read_text())
    assert (meta["cases"], meta["failed"], meta["inaccurate"], meta["violated"]) == (2, 0, 1, 0)
    assert repr(load_results(tmp_path / "out")).endswith(
        f"2 runs, 1 ok, 0 failed, 1 inaccurate, {tmp_path / 'out'})"
    )
