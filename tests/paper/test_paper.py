"""The paper reproduction (`paper/`: experiments, reproduce): the line experiment against
the paper, reproduce (the claims table's verdicts are tests/paper/test_claims.py's)."""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest
from conftest import runner

from torqueopt_cli.cli import app
from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.paper import claims as paper_claims
from torqueopt_cli.paper import experiments as paper_experiments
from torqueopt_cli.runner.case import run_case

CLAIM, CLAIM_NOTE = paper_claims.claim_method()

# Paper, Section V-B (line, Table I limits, μ = 20, η = 0.9).
PAPER_ENTER_S, PAPER_REVERSE_S, PAPER_LEAVE_S = 7.37, 7.73, 8.13
THETA4_LOWER = -1.919  # Table I [rad]


@pytest.fixture(scope="module")
def line_limits():
    """The full line experiment with limits, claim method only, at dt = 1 ms (in memory)."""
    plans, method, _ = paper_experiments.plan_experiments(experiments=["line_limits"], quick=True)
    plan = plans[0].main
    assert [s.label for s in plan.methods] == [method]
    res = run_case(plan, "line_limits", plan.methods[0])
    return plan, res


@pytest.mark.parametrize("method", [CLAIM])
def test_line_limits_events_match_the_paper(line_limits, method):
    _, res = line_limits
    assert res.method == method
    assert res.row["status"] == "ok", res.row["message"]
    assert res.row["steps"] == 10_000
    ev = [e for e in res.events if e["joint"] == 4 and e["side"] == "lower"]
    # The paper describes exactly one episode of θ4 in [θ4⁻, ηθ4⁻] = [−1.919, −1.727].
    assert len(ev) == 1, ev
    e = ev[0]
    assert e["enter_s"] < e["reverse_s"] < e["leave_s"]
    # Tolerance: paper_claims.EVENT_TOLERANCE_S = 0.05 s. The paper's two decimals would mean
    # ±0.005 s, but the event times shift by ≈0.016 s when dt is halved and by ≈0.03 s
    # between Euler at 1 ms and the converged solution (the paper does not state its
    # integrator), so ±0.005 s would test the numerics; 0.05 s still resolves the μ effect
    # (~0.5 s). Entry and reversal are within it (measured 7.369 s and 7.720 s).
    tol = paper_claims.EVENT_TOLERANCE_S
    assert abs(e["enter_s"] - PAPER_ENTER_S) <= tol
    assert abs(e["reverse_s"] - PAPER_REVERSE_S) <= tol
    # The exit is the one event outside the tolerance: measured 8.071 s vs the paper's
    # 8.13 s (the episode is symmetric in our run, 0.35 s in and 0.35 s out; the paper's
    # is 0.36 s / 0.40 s). The claims table reports it as not reproduced; here it is held
    # to 0.1 s (still a small fraction of the 0.76 s episode) so that a regression that
    # changes the episode shows up, and pinned to the measured value to ±5 ms.
    assert abs(e["leave_s"] - PAPER_LEAVE_S) <= 0.1
    assert e["leave_s"] == pytest.approx(8.0715, abs=5e-3)


def test_line_limits_margin_and_errors(line_limits):
    plan, res = line_limits
    ev = next(e for e in res.events if e["joint"] == 4 and e["side"] == "lower")
    robot = plan.robot
    eta = plan.loaded.scenarios[0].joint_limits.eta
    # "No limit exceeded": θ4 turns inside the critical area, strictly before θ4⁻.
    assert robot.lower[3] == pytest.approx(THETA4_LOWER)
    assert THETA4_LOWER < ev["deepest_rad"] < eta * THETA4_LOWER
    assert ev["margin_rad"] > 0.05  # measured 0.093 rad: a clear margin, not a graze
    assert res.row["limit_violation_rad"] == 0.0
    assert res.row["min_limit_margin_rad"] > 0
    # The paper's bounds, taken literally (no tolerance: they are upper bounds).
    assert res.row["max_position_error_m"] < 0.127e-3
    assert res.row["max_acceleration_error_m_s2"] < 0.124e-3


def test_unknown_experiment_is_a_config_error():
    result = runner.invoke(app, ["reproduce", "-e", "nope", "--out", "/nonexistent/x"])
    assert result.exit_code == 2
    assert "unknown experiment" in result.stderr and "\n" not in result.stderr.strip()


# --------------------------------------------------------------------------- reproduce, short


@pytest.fixture
def short_configs(tmp_path):
    """The paper's configs with T cut to 0.2 s (the structure of a run, not its figures)."""
    d = tmp_path / "configs"
    d.mkdir()
    for name in paper_experiments.EXPERIMENTS:
        text = (paper_experiments.CONFIG_DIR / f"{name}.toml").read_text(encoding="utf-8")
        text, k = re.subn(r"(?m)^duration = 10\.0", "duration = 0.2", text)
        assert k == 1
        (d / f"{name}.toml").write_text(text, encoding="utf-8")
    return d


def test_reproduce_quick_writes_the_layout(short_configs, tmp_path):
    out = tmp_path / "paper"
    args = ["reproduce", "--quick", "--configs", str(short_configs), "--out", str(out), "-q",
            "-e", "line_limits", "-e", "line_mu200", "--no-figures"]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "claims reproduced" in result.stdout
    claims = pd.read_csv(out / "claims.csv", keep_default_na=False)
    assert list(claims.columns) == list(paper_claims.CLAIM_COLUMNS)
    assert len(claims) == len(paper_claims.CLAIMS)
    ran = claims["experiment"].isin(["line_limits", "line_mu200"])
    assert set(claims.loc[~ran, "reproduced"]) == {"not run"}
    assert set(claims.loc[ran, "reproduced"]) <= {"yes", "no"}
    # 0.2 s is far too short to reach θ4's critical area: those claims must say no.
    assert claims.set_index("claim_id").loc["line_enter", "reproduced"] == "no"
    assert (claims["method"] == CLAIM).all()
    assert (out / "claims.md").read_text(encoding="utf-8").startswith("# Zhang & Wang")
    for exp in ("line_limits", "line_mu200"):
        summary = pd.read_csv(out / exp / "summary.csv")
        assert list(summary["method"]) == [CLAIM]
        assert (out / exp / "timeseries" / f"{exp}__{CLAIM.replace(':', '-')}.parquet").is_file()
        half = pd.read_csv(out / exp / paper_experiments.HALF_DT_DIR / "summary.csv")
        assert half["dt_s"].tolist() == [5e-4] and half["steps"].tolist() == [400]
        assert not (out / exp / paper_experiments.HALF_DT_DIR / "timeseries").exists()
    assert not (out / "figures").exists()
    # The experiments ran in parallel (--jobs defaults to the CPU count); serially the
    # claims are the same.
    serial = tmp_path / "serial"
    serial_args = [*args[:-1], "--no-figures", "--jobs", "1"]
    serial_args[serial_args.index(str(out))] = str(serial)
    assert runner.invoke(app, serial_args).exit_code == 0
    pd.testing.assert_frame_equal(claims, pd.read_csv(serial / "claims.csv", keep_default_na=False))
    # `plot` on the reproduction's tree: per-experiment figures (half_dt/ is not one of the
    # experiments) and, automatically, the joint-4 comparison of the runs that differ in μ.
    drawn = runner.invoke(app, ["plot", str(out), "--kind", "joints", "--format", "png"])
    assert drawn.exit_code == 0, drawn.output
    assert sorted(p.name for p in (out / "figures").iterdir()) == [
        "joint4_comparison.png", "line_limits", "line_mu200"]  # fmt: skip
    assert (out / "figures" / "line_limits" / "line_limits_joints.png").is_file()
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and "--force" in again.stderr


# --------------------------------------------------------------------------- plot


def test_configs_are_the_papers_settings():
    robot = load_robot("puma560")
    plans, method, _ = paper_experiments.plan_experiments()
    by_name = {p.name: p for p in plans}
    assert list(by_name) == list(paper_experiments.EXPERIMENTS)
    expect = {
        "circle_10cm": (True, 20.0, 0.9), "circle_20cm": (True, 20.0, 0.9),
        "line_no_limits": (False, 20.0, 0.9), "line_limits": (True, 20.0, 0.9),
        "line_mu200": (True, 200.0, 0.9), "line_mu2_eta08": (True, 2.0, 0.8),
    }  # fmt: skip
    for name, (enabled, mu, eta) in expect.items():
        p = by_name[name]
        (sc,) = p.main.loaded.scenarios
        lim = sc.joint_limits
        assert (lim.enabled, lim.mu, lim.eta) == (enabled, mu, eta), name
        assert sc.simulation.dt == 1e-3 and sc.simulation.integrator == "euler"
        assert (sc.simulation.duration or sc.trajectory.duration) == 10.0
        assert p.main.robot.name == "puma560" and p.main.loaded.config.robot.rotor_inertia
        labels = [s.label for s in p.main.methods]
        assert method in labels and "pseudoinverse" in labels and "null_space" in labels
        assert any(x.startswith("qp:") for x in labels)
        assert [s.label for s in p.half.methods] == [method]
        assert p.half.loaded.scenarios[0].simulation.dt == 5e-4
        if method == "dual_network":
            spec = next(s for s in p.main.methods if s.label == "dual_network")
            assert spec.settings.c == 1e-6
        if sc.trajectory.kind == "circle":
            assert sc.trajectory.tilt == pytest.approx(math.pi / 6)
        else:
            assert sc.trajectory.length == 0.30
            assert np.allclose(sc.trajectory.direction, (1.0, 1.0, 1.0))
    assert robot.n == 6


def test_reproduce_with_edited_configs_says_it_is_not_the_papers_setup(tmp_path):
    # claims.md said "PUMA 560, T = 10 s" and "reproduced" for a 0.5 s run with μ = 200.
    import shutil

    from torqueopt_cli.paper.experiments import CONFIG_DIR

    cfg = tmp_path / "cfg"
    shutil.copytree(CONFIG_DIR, cfg)
    path = cfg / "line_limits.toml"
    path.write_text(path.read_text().replace("duration = 10.0", "duration = 0.5", 1))
    args = ["reproduce", "--quick", "-e", "line_limits", "--no-figures", "-q"]
    result = runner.invoke(app, [*args, "--configs", str(cfg), "--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    claims = (tmp_path / "a" / "claims.md").read_text()
    assert "T = 0.5 s" in claims and "Not the paper's setup" in claims and "line_limits" in claims
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "b")])
    claims = (tmp_path / "b" / "claims.md").read_text()
    assert "T = 10 s" in claims and "Not the paper's setup" not in claims
