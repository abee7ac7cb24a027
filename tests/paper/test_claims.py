"""The claims table (`paper.claims`): every claim of the paper's Section V, the margin of a
bound, the paper's own (ZOH) run's verdict as its own column, the reference the rk4 runs are
checked against, and how a completed or stopped run is judged."""

from __future__ import annotations

import pandas as pd

from torqueopt_cli.exceptions import COMPLETED, Status
from torqueopt_cli.paper import claims as paper_claims
from torqueopt_cli.paper import experiments as paper_experiments

# --------------------------------------------------------------------------- claims table

# Every claim of the paper's Section V, with the paper figures it must carry.
CLAIM_ROWS = {
    "circle_10cm": ["< 0.09 mm", "< 0.021 mm/s²", "no limit exceeded"],
    "circle_20cm": ["< 0.13 mm"],
    "line_no_limits": ["< 0.13 mm", "< 0.013 mm/s²", "min θ4 < −1.919 rad"],
    "line_limits": [
        "7.37 s",
        "7.73 s",
        "8.13 s",
        "< 0.127 mm",
        "< 0.124 mm/s²",
        "no limit exceeded",
    ],  # fmt: skip
    "line_mu200": ["sooner than μ = 20"],
    "line_mu2_eta08": ["limit avoided"],
}


def _measurement(experiment, dt=1e-3, status="ok", events=None, **row):
    base = {
        "status": status,
        "failure_time_s": float("nan") if status == "ok" else 5.0,
        "dt_s": dt,
        "max_position_error_m": 5e-5,
        "max_acceleration_error_m_s2": 1e-9,
        "limit_violation_rad": 0.0,
        "min_limit_margin_rad": 0.09,
    }
    base.update(row)
    if events is None:
        events = [
            {"joint": 4, "side": "lower", "enter_s": 7.37, "reverse_s": 7.73, "leave_s": 8.13,
             "deepest_rad": -1.83, "margin_rad": 0.09},
        ]  # fmt: skip
    return paper_claims.Measurement(experiment, dt, base, events)


def _runs(dt=1e-3):
    runs = {e: _measurement(e, dt) for e in paper_experiments.EXPERIMENTS}
    runs["line_no_limits"] = _measurement(
        "line_no_limits",
        dt,
        limit_violation_rad=0.417,
        events=[{"joint": 4, "side": "lower", "enter_s": 7.37, "reverse_s": 9.5,
                 "leave_s": float("nan"), "deepest_rad": -2.336, "margin_rad": -0.417}],
    )  # fmt: skip
    runs["line_mu200"] = _measurement(
        "line_mu200",
        dt,
        events=[{"joint": 4, "side": "lower", "enter_s": 7.37, "reverse_s": 7.48,
                 "leave_s": 7.59, "deepest_rad": -1.76, "margin_rad": 0.16}],
    )  # fmt: skip
    return runs


def test_claims_table_has_every_spec_row():
    claims = paper_claims.claims_frame(_runs(), _runs(5e-4), "dual_network")
    assert list(claims.columns) == list(paper_claims.CLAIM_COLUMNS)
    for experiment, figures in CLAIM_ROWS.items():
        rows = claims[claims["experiment"] == experiment]
        assert sorted(rows["paper"]) == sorted(figures), experiment
    assert claims["claim_id"].is_unique
    assert list(dict.fromkeys(claims["experiment"])) == list(paper_experiments.EXPERIMENTS)
    # The synthetic runs state exactly what the paper states: every claim holds.
    assert (claims["reproduced"] == "yes").all(), claims[["claim_id", "measured_dt"]]
    assert (claims["dt2_s"] == 5e-4).all()
    md = paper_claims.claims_markdown(claims)
    for figure in sum(CLAIM_ROWS.values(), []):
        assert figure in md
    assert "15 of 15 claims reproduced" in md


def test_claims_verdicts_not_reproduced_and_not_run():
    at_dt, at_half = _runs(), _runs(5e-4)
    # Holds at dt/2 only: not reproduced, and the note says so.
    at_dt["circle_10cm"] = _measurement("circle_10cm", max_position_error_m=0.124e-3)
    # A run that stopped early reproduces none of its claims.
    at_dt["circle_20cm"] = at_half["circle_20cm"] = _measurement("circle_20cm", status="infeasible")
    # An exit 0.06 s late is outside the 0.05 s tolerance; the signed difference is shown.
    late = [{"joint": 4, "side": "lower", "enter_s": 7.37, "reverse_s": 7.73, "leave_s": 8.19,
             "deepest_rad": -1.83, "margin_rad": 0.09}]  # fmt: skip
    at_dt["line_limits"] = _measurement("line_limits", events=late)
    del at_half["line_mu2_eta08"]
    claims = paper_claims.claims_frame(at_dt, at_half, "dual_network").set_index("claim_id")
    assert claims.loc["circle10_position", "reproduced"] == "no"
    assert claims.loc["circle10_position", "note"] == "holds at dt/2 only"
    assert claims.loc["circle10_position", "measured_dt"] == "0.124 mm (1.4× the bound)"
    assert claims.loc["circle20_position", "reproduced"] == "no"
    assert "run stopped at 5.00 s (infeasible)" in claims.loc["circle20_position", "measured_dt"]
    assert claims.loc["line_leave", "reproduced"] == "no"
    assert "Δ +0.060 s" in claims.loc["line_leave", "measured_dt"]
    assert claims.loc["line_enter", "reproduced"] == "yes"
    assert claims.loc["mu2_avoids", "reproduced"] == "not run"
    none = paper_claims.claims_frame({}, {}, "dual_network")
    assert set(none["reproduced"]) == {"not run"}


# --------------------------------------------------------------------------- margins


def test_a_bound_claim_shows_its_margin():
    # Before: "0.0665 mm", nothing to say how close to the paper's 0.127 mm bound it came.
    runs = _runs()
    runs["line_limits"] = _measurement("line_limits", max_position_error_m=0.0665e-3)
    runs["circle_20cm"] = _measurement("circle_20cm", max_position_error_m=10.6e-3)
    runs["circle_10cm"] = _measurement("circle_10cm", max_position_error_m=7.44e-11)
    claims = paper_claims.claims_frame(runs, runs, "dual_network").set_index("claim_id")
    assert claims.loc["line_position", "measured_dt"] == "0.0665 mm (52 % of the bound)"
    assert claims.loc["circle20_position", "measured_dt"] == "10.6 mm (82× the bound)"
    assert claims.loc["circle10_position", "measured_dt"] == "7.44e-08 mm (1/1.2e+06 of the bound)"
    assert paper_claims.margin_text(0.13e-3, 0.13e-3) == "1× the bound"


# --------------------------------------------------------------------------- ZOH column


def _four(at_dt=None, at_half=None):
    """The paper's own run at dt and dt/2 (given or all holding) and rk4 at both (holding)."""
    return (at_dt or _runs(), at_half or _runs(5e-4), _runs(), _runs(5e-4))


def _frame(at_dt, at_half, rk4, rk4_half):
    return paper_claims.claims_frame(at_dt, at_half, "dual_network", "", rk4, rk4_half)


def test_the_papers_own_run_has_its_own_verdict_column():
    # Before: "yes (Euler: fails (holds at dt/2 only))", a parenthesis in `reproduced`.
    at_dt = _runs()
    at_dt["circle_10cm"] = _measurement("circle_10cm", max_position_error_m=0.124e-3)
    at_dt["circle_20cm"] = _measurement("circle_20cm", max_position_error_m=10.6e-3)
    at_half = _runs(5e-4)
    at_half["circle_20cm"] = _measurement("circle_20cm", 5e-4, max_position_error_m=5.27e-3)
    claims = _frame(*_four(at_dt, at_half))
    by_id = claims.set_index("claim_id")
    assert by_id.loc["circle10_position", "zoh_verdict"] == "holds at dt/2 only"
    assert by_id.loc["circle20_position", "zoh_verdict"] == "fails"
    assert by_id.loc["line_position", "zoh_verdict"] == "holds"
    assert (claims["reproduced"] == "yes").all()  # rk4 holds everywhere
    assert not claims["note"].str.contains("Euler").any()
    md = paper_claims.claims_markdown(claims)
    header = next(line for line in md.splitlines() if line.startswith("| experiment"))
    assert "| ZOH verdict |" in header and "Euler" not in header
    row = next(line for line in md.splitlines() if "| circle_20cm |" in line)
    rk4 = "0.05 mm (38 % of the bound)"
    assert row.endswith(f"| fails | {rk4} | {rk4} | yes |")
    assert "15 of 15 claims reproduced; the paper's own run (ZOH at 1 ms and 0.5 ms) holds 13" in md
    # What the configs' "euler" does is said, not called explicit Euler.
    assert "½dt²θ̈" in md and "explicit Euler" not in md


def test_without_rk4_runs_the_verdict_is_the_papers_own_run():
    at_dt = _runs()
    at_dt["circle_10cm"] = _measurement("circle_10cm", max_position_error_m=0.124e-3)
    claims = paper_claims.claims_frame(at_dt, _runs(5e-4), "dual_network").set_index("claim_id")
    assert claims.loc["circle10_position", "reproduced"] == "no"
    assert claims.loc["circle10_position", "zoh_verdict"] == "holds at dt/2 only"
    assert claims.loc["circle10_position", "measured_rk4"] == "—"


# --------------------------------------------------------------------------- reference


def test_the_rk4_runs_are_checked_against_a_named_reference():
    at_dt, at_half, rk4, rk4_half = _four()
    rk4["circle_10cm"] = _measurement("circle_10cm", max_position_error_m=7.44e-11)
    rk4_half["circle_10cm"] = _measurement("circle_10cm", 5e-4, max_position_error_m=4.12e-8)
    ref = _runs(5e-4)
    ref["circle_10cm"] = _measurement("circle_10cm", 5e-4, max_position_error_m=1.0e-14)
    label = "`qp:daqp` with rk4 at 0.5 ms"
    claims = paper_claims.claims_frame(at_dt, at_half, "dual_network", "", rk4, rk4_half,
                                       ref, label)  # fmt: skip
    row = claims.set_index("claim_id").loc["circle10_position"]
    assert row["measured_ref"].startswith("1e-11 mm")
    assert row["value_ref"] == 1.0e-14
    # rk4 at dt/2 is further from the reference than rk4 at dt (the network's lag).
    assert row["ref_distance"] == "dt: +7.4e-08 mm; dt/2: +4.1e-05 mm"
    assert (claims["reference"] == label).all()
    md = paper_claims.claims_markdown(claims)
    assert f"**Reference**: {label}" in md
    header = next(line for line in md.splitlines() if line.startswith("| experiment"))
    assert header.endswith("| reference | rk4 − ref. | reproduced |")
    # Event times: the distance in seconds.
    late = [{"joint": 4, "side": "lower", "enter_s": 7.40, "reverse_s": 7.73, "leave_s": 8.10,
             "deepest_rad": -1.83, "margin_rad": 0.09}]  # fmt: skip
    ref["line_limits"] = _measurement("line_limits", 5e-4, events=late)
    claims = paper_claims.claims_frame(at_dt, at_half, "dual_network", "", rk4, rk4_half,
                                       ref, label).set_index("claim_id")  # fmt: skip
    assert claims.loc["line_enter", "ref_distance"] == "dt: -0.03 s; dt/2: -0.03 s"
    # Without a reference the columns are empty and the table has none.
    plain = _frame(*_four())
    assert (plain["reference"] == "").all() and (plain["measured_ref"] == "—").all()
    assert "| reference |" not in paper_claims.claims_markdown(plain)


def test_the_reference_is_an_installed_qp_backend_with_rk4(tmp_path):
    ref = paper_claims.reference_method()
    assert ref in paper_claims.REFERENCE_METHODS
    (ep,), _, _ = paper_experiments.plan_experiments(experiments=["line_limits"], quick=True)
    assert [s.label for s in ep.reference.methods] == [ref]
    sim = ep.reference.loaded.scenarios[0].simulation
    assert sim.integrator == "rk4"
    assert sim.dt == ep.main.loaded.scenarios[0].simulation.dt * paper_claims.REFERENCE_DT_FACTOR
    assert ep.reference_label == f"`{ref}` with rk4 at {1e3 * sim.dt:g} ms"


# --------------------------------------------------------------------------- statuses


def test_a_completed_run_is_measured_with_its_status_shown_and_reproduces_nothing():
    # Before: any status but "ok" was "run stopped", though an `inaccurate` run ran the task.
    for status in [s for s in COMPLETED if s != Status.OK]:
        at_dt, at_half, rk4, rk4_half = _four()
        rk4["line_limits"] = _measurement("line_limits", status=status,
                                          failure_time_s=float("nan"))  # fmt: skip
        meas = rk4["line_limits"]
        assert meas.ok and meas.status == status
        claims = paper_claims.claims_frame(at_dt, at_half, "dual_network", "", rk4, rk4_half)
        by_id = claims.set_index("claim_id")
        text = by_id.loc["line_position", "measured_rk4"]
        assert text == f"0.05 mm (39 % of the bound); run {status}, not a success"
        assert "stopped" not in text
        # measured, but a run that is not a success reproduces nothing
        assert by_id.loc["line_position", "reproduced"] == "no"
        assert by_id.loc["line_enter", "measured_rk4"] == (
            f"7.370 s (Δ +0.000 s); run {status}, not a success"
        )
        # line_mu200's claim compares with line_limits: a completed reference run counts.
        assert by_id.loc["mu200_sooner", "reproduced"] == "yes"


def test_a_stopped_run_is_never_reproduced():
    at_dt, at_half, rk4, rk4_half = _four()
    rk4["line_limits"] = _measurement("line_limits", status=Status.INFEASIBLE)
    claims = paper_claims.claims_frame(at_dt, at_half, "dual_network", "", rk4, rk4_half)
    rows = claims[claims["experiment"] == "line_limits"]
    assert (rows["reproduced"] == "no").all()
    assert rows["measured_rk4"].str.endswith("; run stopped at 5.00 s (infeasible)").all()
    assert rows["note"].eq("rk4 holds at dt/2 only").all()


def test_the_method_table_shows_a_completed_status_without_a_failure_time():
    frame = pd.DataFrame([
        {"method": m, "status": s, "failure_time_s": t, "max_position_error_m": 1e-4,
         "max_acceleration_error_m_s2": 1e-9, "limit_violation_rad": 0.0, "torque_cost": 1.0,
         "peak_torque_Nm": 1.0, "solve_time_median_us": 1.0}
        for m, s, t in (("a", Status.INACCURATE, float("nan")), ("b", Status.INFEASIBLE, 9.67))
    ])  # fmt: skip
    claims = paper_claims.claims_frame(_runs(), _runs(5e-4), "dual_network")
    md = paper_claims.claims_markdown(claims, {"circle_20cm": frame}, header=False)
    assert "| circle_20cm | a | inaccurate | 0.1 |" in md
    assert "| circle_20cm | b | infeasible at 9.67 s | 0.1 |" in md
