"""`torqueopt plot` (`figures/`: plots, runs, curves, scenario, comparison; `api/drawing.py`):
the files it writes, where, and its one-line errors."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pandas as pd
import pytest
from conftest import copy_of, edit_summary, invoke, one_error_line, runner

from torqueopt_cli.cli import app
from torqueopt_cli.paper import claims as paper_claims

CLAIM, CLAIM_NOTE = paper_claims.claim_method()


SHORT = """
name = "{name}"
[simulation]
dt = 0.005
duration = 0.3
[joint_limits]
mu = {mu}
eta = 0.9
[[scenarios]]
name = "line"
trajectory = {{ kind = "line", length = 0.05, duration = 0.3 }}
[[methods]]
name = "{claim}"
[[methods]]
name = "pseudoinverse"
"""


KINDS = ("path", "errors", "joints", "joint_rates", "torques")


@pytest.fixture
def small_results(tmp_path):
    """Two short results directories of one task that differ in μ."""
    root = tmp_path / "res"
    for name, mu in (("mu20", 20.0), ("mu200", 200.0)):
        cfg = tmp_path / f"{name}.toml"
        cfg.write_text(SHORT.format(name=name, mu=mu, claim=CLAIM))
        result = runner.invoke(app, ["run", str(cfg), "--out", str(root / name), "-q"])
        assert result.exit_code == 0, result.output
    return root


def test_plot_writes_png_and_pdf(small_results, tmp_path):
    figs = tmp_path / "figs"
    result = runner.invoke(app, ["plot", str(small_results / "mu20"), "--out", str(figs)])
    assert result.exit_code == 0, result.output
    kinds = KINDS + (("dual",) if CLAIM == "dual_network" else ())
    for kind in kinds:
        for ext in ("png", "pdf"):
            path = figs / f"line_{kind}.{ext}"
            assert path.is_file() and path.stat().st_size > 1000, path
    assert (figs / "line_joints.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (figs / "line_joints.pdf").read_bytes()[:5] == b"%PDF-"
    assert not list(figs.glob("joint4_comparison.*"))  # one results dir: no comparison


def test_plot_tree_draws_the_joint4_comparison(small_results, tmp_path):
    figs = tmp_path / "figs"
    args = ["plot", str(small_results), "--out", str(figs), "-m", "pseudoinverse", "-m", CLAIM,
            "--format", "png", "--kind", "joints"]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert (figs / "joint4_comparison.png").is_file()
    assert (figs / "mu200" / "line_joints.png").is_file()
    assert not list(figs.rglob("*.pdf"))
    assert not list(figs.rglob("*_path.png"))  # only the kinds asked for
    # Forced on a single directory, there is nothing to compare: a one-line error.
    bad = runner.invoke(app, ["plot", str(small_results / "mu20"), "--joint4-comparison"])
    assert bad.exit_code == 2 and "differ in their joint-limit settings" in bad.stderr


def test_plot_without_timeseries_is_a_one_line_error(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SHORT.format(name="c", mu=20.0, claim="qp:proxqp"))
    out = tmp_path / "r"
    ran = runner.invoke(app, ["run", str(cfg), "--out", str(out), "-q", "--no-timeseries"])
    assert ran.exit_code == 0, ran.output
    result = runner.invoke(app, ["plot", str(out)])
    assert result.exit_code == 2
    err = result.stderr.strip()
    assert err.startswith("error:") and "no time series" in err and "\n" not in err
    missing = runner.invoke(app, ["plot", str(tmp_path / "nowhere")])
    assert missing.exit_code == 2 and "\n" not in missing.stderr.strip()


def test_plot_of_a_method_not_in_the_results_names_those_that_are(tmp_path):
    # It said "no time series for methods nope (rerun without --no-timeseries)".
    cfg = tmp_path / "c.toml"
    cfg.write_text(SHORT.format(name="c", mu=20.0, claim="qp:proxqp"))
    out = tmp_path / "r"
    assert runner.invoke(app, ["run", str(cfg), "--out", str(out), "-q"]).exit_code == 0
    result = runner.invoke(app, ["plot", str(out), "-m", "nope", "-o", str(tmp_path / "f")])
    assert result.exit_code == 2
    err = result.stderr.strip()
    assert "no method nope in its summary; choose from: " in err and "qp:proxqp" in err
    assert "--no-timeseries" not in err and "\n" not in err


#: Crafted scenario and method values of a results directory ("ABS" is made absolute).
CRAFTED = ["../../x", "ABS", "a/b", "..", ".", ".hidden", "-rf", "a\nb"]


def files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file() or p.is_symlink()}


def _old_timeseries_name(scenario: str, method: str) -> str:
    return f"{scenario}__{method.replace(':', '-')}.csv"


def test_plot_writes_only_inside_its_figures_folder(results, tmp_path):
    """Crafted scenario and method values (``../../x``, an absolute path, ``a/b``, ``..``)
    in summary.csv: every figure is written inside RESULTS/figures under a safe name."""
    from torqueopt_cli.store.timeseries import timeseries_name

    res = copy_of(results, tmp_path / "deep" / "er", "res")
    source = res / "timeseries" / "line__pseudoinverse.csv"
    names = [str(tmp_path / "abs") if n == "ABS" else n for n in CRAFTED]
    frame = pd.read_csv(res / "summary.csv", dtype=str, keep_default_na=False)
    rows = []
    for i, name in enumerate(names):
        row = frame.iloc[0].copy()
        row["scenario"], row["method"] = name, names[-1 - i]
        rows.append(row)
        # The time series where the reader looks for it, and where it used to look.
        for ts in (
            timeseries_name(name, row["method"], "csv"),
            _old_timeseries_name(name, row["method"]),
        ):
            target = Path(os.path.normpath(res / "timeseries" / ts))
            if target.is_relative_to(tmp_path) and not target.exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(source, target)
    pd.DataFrame(rows).to_csv(res / "summary.csv", index=False)
    before = files_under(tmp_path)
    result = invoke("plot", res, "--format", "png", "--kind", "joints")
    assert result.exit_code == 0, (result.output, result.exception)
    new = files_under(tmp_path) - before
    figures = res / "figures"
    assert new and all(p.parent == figures for p in new), sorted(map(str, new))
    assert len(new) == len(names)  # one figure per crafted scenario, none lost to a collision
    for p in new:
        assert not p.name.startswith((".", "-")) and "\n" not in p.name


def test_plot_refuses_a_figures_link_that_leads_out_of_the_results(results, tmp_path):
    res = copy_of(results, tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (res / "figures").symlink_to(elsewhere, target_is_directory=True)
    one_error_line(invoke("plot", res), "figures", "resolves outside")
    assert not list(elsewhere.iterdir())
    (res / "figures").unlink()
    (res / "figures").mkdir()
    (res / "figures" / "line_path.png").symlink_to(elsewhere / "line_path.png")
    one_error_line(invoke("plot", res, "--format", "png"), "line_path.png", "outside")
    assert not list(elsewhere.iterdir())


def test_names_with_dollars_are_drawn_as_text(results, tmp_path):
    """Matplotlib would parse ``$…$`` in a name as mathtext and fail on bad TeX."""
    from torqueopt_cli.store.timeseries import timeseries_name

    res = copy_of(results, tmp_path)
    edit_summary(res, 0, "method", "a$\\frac{$b")
    edit_summary(res, 1, "scenario", "$\\nosuchmacro$")
    ts = res / "timeseries"
    shutil.copy(ts / "line__pseudoinverse.csv", ts / timeseries_name("line", "a$\\frac{$b", "csv"))
    shutil.copy(ts / "line__qp-daqp.csv", ts / timeseries_name("$\\nosuchmacro$", "qp:daqp", "csv"))
    result = invoke("plot", res, "--format", "png", "--kind", "joints")
    assert result.exit_code == 0, (result.output, result.exception)
    result = invoke("compare", res, "--plot", tmp_path / "scatter.png")
    assert result.exit_code == 0, (result.output, result.exception)
