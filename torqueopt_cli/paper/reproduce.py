"""Reproduce Section V of Zhang & Wang's dual-network paper (docs/paper.md).

`reproduce` runs the six experiment configs of ``configs/paper/`` (every
method on identical tasks), reruns the paper's scheme — the dual network —
at half the control period, and turns both into a claims table: each claim
the paper's Section V makes, the paper's figure, the measured figure at dt and at dt/2, and
whether the claim is reproduced.

When is a claim reproduced
==========================

The paper simulates a continuous-time system (robot and network) and does
not state its integrator or step. Its claims are about that system, so the
verdict is taken on a **converged** simulation of it: the claim method with
the rk4 integrator at dt and at dt/2, and a claim is reproduced when it
holds at both. The configs' own runs (explicit Euler at dt = 1 ms, every
method) and their dt/2 rerun are shown beside it, with their own verdict in
the note: where Euler's figure halves with dt it is the integrator's error,
not the scheme's, and the table makes that visible instead of hiding it.
A run that stops early (infeasible step, divergence, …) reproduces none of
its experiment's claims: every claim is about the whole 10 s task.

* Bounds ("max position error < 0.09 mm"): the measured maximum is strictly
  below the paper's bound.
* Event times ("θ4 enters its critical area at 7.37 s"):
  ``|measured − paper| ≤ EVENT_TOLERANCE_S = 0.05 s``. The paper prints two
  decimals, so a strict reading would be ±0.005 s, but that is finer than
  what its unstated numerics determine: the same events move by ≈ 0.016 s
  when dt is halved, and by ≈ 0.03 s between explicit Euler at 1 ms and the
  converged (rk4, or Richardson-extrapolated) solution. A tolerance below
  that spread would test the paper's unknown integrator, not the scheme.
  0.05 s is 0.5 % of the 10 s task and ~7 % of the 0.76 s episode, still
  ten times finer than the effect the μ claims are about (μ = 200 leaves the
  critical area ~0.5 s earlier than μ = 20). The signed difference is always
  printed, so a reader can apply a stricter reading.
* Qualitative claims (limits respected, θ4 beyond θ4⁻, μ = 200 leaves
  sooner): checked exactly on the measured numbers shown.

The tolerance was fixed from the numerical sensitivity above, never from the
distance to the paper's figures; the simulation is never tuned to hit them.
"""

from __future__ import annotations

import copy
import math
import multiprocessing
import os
import shutil
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from torqueopt_cli.core.config import LoadedConfig, load_config, parse_config
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.report.reports import format_sig
from torqueopt_cli.runner.plan import CaseResult, Plan, make_plan, run_plan
from torqueopt_cli.runtime.interrupts import stop_pool, worker_init, workers_starting
from torqueopt_cli.store.atomic import atomic_write_text, write_csv
from torqueopt_cli.store.outdir import MARKER, staging_dir, tree_files, write_marker
from torqueopt_cli.store.provenance import git_commit

#: Where the experiment configs live (``configs/paper`` of the source tree).
#: An installed wheel has its own copy (``torqueopt_cli/paper_configs``); a checkout has
#: the source tree's (the editable install maps the package there).
CONFIG_DIR = Path(__file__).resolve().parents[1] / "paper_configs"
if not CONFIG_DIR.is_dir():
    CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "paper"
#: The experiments of the paper's Section V, in the order of the claims table.
EXPERIMENTS: tuple[str, ...] = (
    "circle_10cm",
    "circle_20cm",
    "line_no_limits",
    "line_limits",
    "line_mu200",
    "line_mu2_eta08",
)
#: The paper's scheme, whose figures the claims are about.
CLAIM_METHOD = "dual_network"
#: Used for the claims when the dual network is not installed (it solves the same QP exactly).
FALLBACK_METHOD = "qp:proxqp"
#: Tolerance on event times for "reproduced", in [s] (see the module docstring).
EVENT_TOLERANCE_S = 0.05
#: Sub-directory of each experiment holding the claim method's dt/2 rerun.
HALF_DT_DIR = "half_dt"
#: Sub-directories of the claim method's converged reruns (rk4 at dt and dt/2).
RK4_DIR = "rk4"
RK4_HALF_DIR = "rk4_half_dt"
#: Methods drawn in the reproduction's figures (the QP backends all give the same solution).
FIGURE_METHODS: tuple[str, ...] = (CLAIM_METHOD, "pseudoinverse", "null_space", "qp:proxqp")
#: The joint the line experiments are about, 1-based.
JOINT = 4

CLAIM_COLUMNS: dict[str, tuple[str, str]] = {
    "experiment": ("", "experiment (config name in configs/paper)"),
    "claim_id": ("", "stable identifier of the claim"),
    "claim": ("", "what the paper reports (Section V)"),
    "paper": ("", "the paper's figure"),
    "measured_dt": ("", "measured figure at the configs' control period dt"),
    "measured_dt2": ("", "measured figure at dt/2"),
    "measured_rk4": ("", "measured figure with rk4 at dt (the converged simulation)"),
    "measured_rk4_dt2": ("", "measured figure with rk4 at dt/2"),
    "reproduced": ("", "yes: holds with rk4 at dt and dt/2 (Euler's verdict in the note); no"),
    "note": ("", "why a verdict differs between the two step sizes, or which method measured"),
    "value_dt": ("SI", "the measured number at dt (m, m/s², rad or s)"),
    "value_dt2": ("SI", "the measured number at dt/2"),
    "value_rk4": ("SI", "the measured number with rk4 at dt"),
    "value_rk4_dt2": ("SI", "the measured number with rk4 at dt/2"),
    "method": ("", "method the claim was measured with"),
    "dt_s": ("s", "control period of the main run"),
    "dt2_s": ("s", "control period of the rerun"),
}


# --------------------------------------------------------------------------- measurements


@dataclass(frozen=True)
class Measurement:
    """The claim method's results for one experiment at one step size.

    Attributes:
        experiment: Experiment name.
        dt: Control period in [s].
        row: The method's summary row (`schema.SUMMARY_COLUMNS`).
        events: Its critical-area events (`schema.EVENT_COLUMNS`), as dicts.
    """

    experiment: str
    dt: float
    row: dict[str, Any]
    events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when the run completed the whole task."""
        return self.row.get("status") == "ok"

    def joint_events(self, joint: int = JOINT, side: str = "lower") -> list[dict[str, Any]]:
        """Episodes of one joint's critical area, in time order."""
        evs = [e for e in self.events if int(e["joint"]) == joint and e["side"] == side]
        return sorted(evs, key=lambda e: float(e["enter_s"]))


def measurement_from_frames(
    experiment: str, summary: pd.DataFrame, events: pd.DataFrame, method: str
) -> Measurement:
    """Pick one method's summary row and events out of a run's frames.

    Raises:
        ConfigError: The method is not among the run's rows.
    """
    rows = summary[summary["method"] == method]
    if rows.empty:
        raise ConfigError(f"{experiment}: methods", f"the claims need method '{method}'")
    row = rows.iloc[0].to_dict()
    evs = events[events["method"] == method].to_dict("records")
    return Measurement(experiment, float(row["dt_s"]), row, evs)


@dataclass(frozen=True)
class Verdict:
    """One claim evaluated on one step size.

    Attributes:
        text: The measured figure as shown in the table.
        value: The measured number in SI units (NaN when there is none).
        ok: Whether the claim holds; None when the experiment was not run.
    """

    text: str
    value: float
    ok: bool | None


NOT_RUN = Verdict("not run", float("nan"), None)
Evaluator = Callable[[Mapping[str, Measurement], str], Verdict]


def _stopped(meas: Measurement) -> str:
    t = meas.row.get("failure_time_s")
    when = f" at {float(t):.2f} s" if t is not None and math.isfinite(float(t)) else ""
    return f"run stopped{when} ({meas.row.get('status')})"


def _guard(func: Callable[[Measurement, Mapping[str, Measurement]], Verdict]) -> Evaluator:
    """Wrap an evaluator: experiment missing → not run; failed run → never reproduced."""

    def evaluate(runs: Mapping[str, Measurement], experiment: str) -> Verdict:
        meas = runs.get(experiment)
        if meas is None:
            return NOT_RUN
        v = func(meas, runs)
        if not meas.ok:
            return Verdict(
                f"{v.text}; {_stopped(meas)}", v.value, False if v.ok is not None else None
            )
        return v

    return evaluate


def _below(metric: str, bound: float, scale: float, unit: str) -> Evaluator:
    """Claim "max … < bound" on a summary column (bound in SI units)."""

    def f(meas: Measurement, _runs) -> Verdict:
        value = float(meas.row[metric])
        return Verdict(f"{value * scale:.3g} {unit}", value, bool(value < bound))

    return _guard(f)


def _within_limits() -> Evaluator:
    """Claim "no joint exceeds its Table I limits"."""

    def f(meas: Measurement, _runs) -> Verdict:
        viol = float(meas.row["limit_violation_rad"])
        margin = float(meas.row["min_limit_margin_rad"])
        if viol > 0:
            return Verdict(f"limit exceeded by {viol:.3g} rad", viol, False)
        return Verdict(f"none exceeded (min margin {margin:.3g} rad)", viol, True)

    return _guard(f)


def _event_time(key: str, paper_s: float, what: str) -> Evaluator:
    """Claim "θ4's <what> happens at paper_s" on the first joint-4 lower episode."""

    def f(meas: Measurement, _runs) -> Verdict:
        evs = meas.joint_events()
        if not evs:
            return Verdict(f"θ{JOINT} never enters its critical area", float("nan"), False)
        value = float(evs[0][key])
        if not math.isfinite(value):
            return Verdict(f"no {what} in the episode", value, False)
        delta = value - paper_s
        ok = abs(delta) <= EVENT_TOLERANCE_S
        return Verdict(f"{value:.3f} s (Δ {delta:+.3f} s)", value, bool(ok))

    return _guard(f)


def _beyond_limit() -> Evaluator:
    """Claim "θ4 goes beyond θ4⁻" (limits ignored)."""

    def f(meas: Measurement, _runs) -> Verdict:
        evs = meas.joint_events()
        if not evs:
            return Verdict(f"θ{JOINT} stays outside its critical area", float("nan"), False)
        deepest = min(float(e["deepest_rad"]) for e in evs)
        margin = min(float(e["margin_rad"]) for e in evs)
        past = f"{-margin:.3g} rad past θ{JOINT}⁻" if margin < 0 else f"{margin:.3g} rad short"
        return Verdict(f"min θ{JOINT} = {deepest:.3f} rad ({past})", deepest, bool(margin < 0))

    return _guard(f)


def _leaves_sooner(reference: str) -> Evaluator:
    """Claim "leaves the critical area sooner than in `reference`"."""

    def f(meas: Measurement, runs: Mapping[str, Measurement]) -> Verdict:
        ref = runs.get(reference)
        if ref is None:
            return Verdict(f"{reference} not run", float("nan"), None)
        mine, theirs = meas.joint_events(), ref.joint_events()
        if not mine or not theirs:
            return Verdict(f"θ{JOINT} has no critical-area episode", float("nan"), False)
        a, b = float(mine[0]["leave_s"]), float(theirs[0]["leave_s"])
        if not math.isfinite(a):
            return Verdict("never leaves", a, False)
        text = f"leaves at {a:.3f} s vs {b:.3f} s ({reference})"
        ok = math.isfinite(b) and a < b and ref.ok
        return Verdict(text, a, bool(ok))

    return _guard(f)


def _avoids_limit() -> Evaluator:
    """Claim "θ4 avoids its limit" (and no other joint exceeds its own)."""

    def f(meas: Measurement, _runs) -> Verdict:
        viol = float(meas.row["limit_violation_rad"])
        evs = meas.joint_events()
        if evs:
            deepest = min(float(e["deepest_rad"]) for e in evs)
            margin = min(float(e["margin_rad"]) for e in evs)
            text = f"min θ{JOINT} = {deepest:.3f} rad ({margin:.3g} rad from θ{JOINT}⁻)"
        else:
            deepest, margin = float("nan"), float("inf")
            text = f"θ{JOINT} never enters its critical area"
        if viol > 0:
            text += f"; a limit is exceeded by {viol:.3g} rad"
        else:
            text += "; no limit exceeded"
        return Verdict(text, deepest, bool(viol <= 0 and margin > 0))

    return _guard(f)


@dataclass(frozen=True)
class Claim:
    """One claim of the paper's Section V (a row of the claims table).

    Attributes:
        experiment: Experiment the claim is measured on.
        key: Stable identifier.
        claim: What the paper reports.
        paper: The paper's figure, as printed.
        evaluate: Measured figure and verdict from the runs of one step size.
    """

    experiment: str
    key: str
    claim: str
    paper: str
    evaluate: Evaluator


CLAIMS: tuple[Claim, ...] = (
    Claim("circle_10cm", "circle10_position", "max position error", "< 0.09 mm",
          _below("max_position_error_m", 0.09e-3, 1e3, "mm")),
    Claim("circle_10cm", "circle10_acceleration", "max acceleration error", "< 0.021 mm/s²",
          _below("max_acceleration_error_m_s2", 0.021e-3, 1e3, "mm/s²")),
    Claim("circle_10cm", "circle10_limits", "θ stays within the Table I limits",
          "no limit exceeded", _within_limits()),
    Claim("circle_20cm", "circle20_position", "max position error", "< 0.13 mm",
          _below("max_position_error_m", 0.13e-3, 1e3, "mm")),
    Claim("line_no_limits", "line_free_position", "max position error", "< 0.13 mm",
          _below("max_position_error_m", 0.13e-3, 1e3, "mm")),
    Claim("line_no_limits", "line_free_acceleration", "max acceleration error", "< 0.013 mm/s²",
          _below("max_acceleration_error_m_s2", 0.013e-3, 1e3, "mm/s²")),
    Claim("line_no_limits", "line_free_beyond", "θ4 goes beyond θ4⁻ = −1.919 rad (inapplicable)",
          "min θ4 < −1.919 rad", _beyond_limit()),
    Claim("line_limits", "line_enter", "θ4 enters its critical area [−1.919, −1.727] rad",
          "7.37 s", _event_time("enter_s", 7.37, "entry")),
    Claim("line_limits", "line_reverse", "θ̇4 changes sign inside the critical area",
          "7.73 s", _event_time("reverse_s", 7.73, "velocity reversal")),
    Claim("line_limits", "line_leave", "θ4 leaves the critical area",
          "8.13 s", _event_time("leave_s", 8.13, "exit")),
    Claim("line_limits", "line_position", "max position error", "< 0.127 mm",
          _below("max_position_error_m", 0.127e-3, 1e3, "mm")),
    Claim("line_limits", "line_acceleration", "max acceleration error", "< 0.124 mm/s²",
          _below("max_acceleration_error_m_s2", 0.124e-3, 1e3, "mm/s²")),
    Claim("line_limits", "line_limits", "no joint limit exceeded", "no limit exceeded",
          _within_limits()),
    Claim("line_mu200", "mu200_sooner", "μ = 200: θ4 leaves the critical area sooner than μ = 20",
          "sooner than μ = 20", _leaves_sooner("line_limits")),
    Claim("line_mu2_eta08", "mu2_avoids",
          "μ = 2, η = 0.8: θ4 avoids its limit with the wider critical area [−1.919, −1.535] rad",
          "limit avoided", _avoids_limit()),
)  # fmt: skip


def _pair_verdict(v1: Verdict, v2: Verdict) -> tuple[str, str]:
    if v1.ok is None or v2.ok is None:
        return "not run", ""
    if v1.ok and v2.ok:
        return "yes", ""
    if v1.ok:
        return "no", "holds at dt only"
    if v2.ok:
        return "no", "holds at dt/2 only"
    return "no", ""


def claims_frame(
    at_dt: Mapping[str, Measurement],
    at_half: Mapping[str, Measurement],
    method: str,
    note: str = "",
    at_rk4: Mapping[str, Measurement] | None = None,
    at_rk4_half: Mapping[str, Measurement] | None = None,
) -> pd.DataFrame:
    """The claims table (`CLAIM_COLUMNS`) from the measurements.

    Args:
        at_dt: Claim-method measurements at the configs' dt (Euler), by experiment.
        at_half: The same at dt/2.
        method: The method the measurements come from.
        note: Added to every row's note (e.g. that a fallback method was used).
        at_rk4: Measurements with rk4 at dt; with `at_rk4_half`, the verdict is
            taken on them (the converged simulation) and Euler's goes in the note.
        at_rk4_half: Measurements with rk4 at dt/2.
    """
    rows = []
    converged = at_rk4 is not None and at_rk4_half is not None
    for c in CLAIMS:
        v1 = c.evaluate(at_dt, c.experiment)
        v2 = c.evaluate(at_half, c.experiment)
        euler, euler_why = _pair_verdict(v1, v2)
        if converged:
            r1 = c.evaluate(at_rk4, c.experiment)
            r2 = c.evaluate(at_rk4_half, c.experiment)
            verdict, why = _pair_verdict(r1, r2)
            why = "rk4 " + why if why else ""
            if euler != "not run":
                shown = (
                    "holds" if euler == "yes" else f"fails ({euler_why})" if euler_why else "fails"
                )
                why = "; ".join(x for x in (why, f"Euler: {shown}") if x)
        else:
            r1 = r2 = Verdict("—", float("nan"), None)
            verdict, why = euler, euler_why
        why = "; ".join(x for x in (why, note) if x)
        m1, m2 = at_dt.get(c.experiment), at_half.get(c.experiment)
        rows.append(
            {
                "experiment": c.experiment,
                "claim_id": c.key,
                "claim": c.claim,
                "paper": c.paper,
                "measured_dt": v1.text,
                "measured_dt2": v2.text,
                "measured_rk4": r1.text,
                "measured_rk4_dt2": r2.text,
                "reproduced": verdict,
                "note": why,
                "value_dt": v1.value,
                "value_dt2": v2.value,
                "value_rk4": r1.value,
                "value_rk4_dt2": r2.value,
                "method": method,
                "dt_s": m1.dt if m1 else float("nan"),
                "dt2_s": m2.dt if m2 else float("nan"),
            }
        )
    return pd.DataFrame(rows, columns=list(CLAIM_COLUMNS))


def _dt_label(dt: float) -> str:
    if not math.isfinite(dt):
        return "—"
    return f"{dt * 1e3:g} ms"


def setup_of(exp_plans: list[ExperimentPlans]) -> tuple[str, list[str]]:
    """What the experiments ran (robot, simulated time) and which differ from the paper's.

    Returns:
        A phrase such as ``PUMA 560, T = 10 s`` measured from the plans, and the
        experiments whose config is not the shipped one (`CONFIG_DIR`, compared by the
        digest of the resolved config): their verdicts compare other runs with the paper.
    """
    robots = sorted({ep.main.robot.name for ep in exp_plans})
    durations = sorted({sc.duration for ep in exp_plans for sc in ep.main.loaded.scenarios})
    names = {"puma560": "PUMA 560"}
    shown = ", ".join(names.get(r, r) for r in robots)
    times = " / ".join(f"{d:g}" for d in durations)
    changed = []
    for ep in exp_plans:
        shipped = CONFIG_DIR / f"{ep.name}.toml"
        path = ep.main.loaded.path
        if path is not None and shipped.is_file() and Path(path).resolve() != shipped.resolve():
            if load_config(path).digest() != load_config(shipped).digest():
                changed.append(ep.name)
    return f"{shown}, T = {times} s", changed


def claims_markdown(
    claims: pd.DataFrame,
    summaries: Mapping[str, pd.DataFrame] | None = None,
    header: bool = True,
    setup: tuple[str, list[str]] | None = None,
) -> str:
    """The claims table (and, given the summaries, every method's figures) as Markdown.

    Args:
        setup: `setup_of` the experiments (default: the paper's, as shipped).
    """
    ran, changed = setup or ("PUMA 560, T = 10 s", [])
    dt = claims["dt_s"].dropna()
    dt2 = claims["dt2_s"].dropna()
    d1 = _dt_label(float(dt.iloc[0])) if len(dt) else "dt"
    d2 = _dt_label(float(dt2.iloc[0])) if len(dt2) else "dt/2"
    method = claims["method"].iloc[0] if len(claims) else CLAIM_METHOD
    lines = []
    if header:
        lines += [
            "# Zhang & Wang, dual neural network: reproduction of Section V",
            "",
            f"Generated by `torqueopt reproduce` on "
            f"{datetime.now(UTC).isoformat(timespec='seconds')} (commit {git_commit()}).",
            f"Claims measured with `{method}`; {ran}. The configs run every "
            f"method with explicit Euler at dt = {d1}; the claim method is rerun at dt/2 and "
            "with rk4 at dt and dt/2.",
            f"**Reproduced** = the claim holds in the converged simulation (rk4 at both {d1} and "
            f"{d2}); Euler's verdict is in parentheses. Event times within "
            f"±{EVENT_TOLERANCE_S:g} s of the paper's (see `torqueopt_cli/paper/reproduce.py`).",
            "",
        ]
        if changed:
            lines += [
                f"**Not the paper's setup:** the configs of {', '.join(changed)} differ from "
                "the shipped `configs/paper` ones; their verdicts compare those runs with the "
                "paper's figures and do not reproduce the paper.",
                "",
            ]
    lines += [
        f"| experiment | claim | paper | Euler, {d1} | Euler, {d2} | rk4, {d1} | rk4, {d2} "
        "| reproduced |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in claims.to_dict("records"):
        verdict = r["reproduced"]
        if r["note"]:
            verdict = f"{verdict} ({r['note']})"
        cells = [r["experiment"], r["claim"], r["paper"], r["measured_dt"], r["measured_dt2"],
                 r["measured_rk4"], r["measured_rk4_dt2"], verdict]  # fmt: skip
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
    n_yes = int((claims["reproduced"] == "yes").sum())
    lines += ["", f"{n_yes} of {len(claims)} claims reproduced.", ""]
    if summaries:
        lines += [
            f"## Every method on the same tasks (dt = {d1})",
            "",
            "| experiment | method | status | max pos. err. [mm] | max acc. err. [mm/s²] "
            "| limit viol. [rad] | ∫½τᵀH⁻¹τ dt [J·s] | peak τ [N·m] | solve median [µs] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for exp, frame in summaries.items():
            for r in frame.to_dict("records"):
                status = r["status"]
                if status != "ok":
                    status = f"{status} at {float(r['failure_time_s']):.2f} s"
                cells = [
                    exp,
                    r["method"],
                    status,
                    format_sig(r["max_position_error_m"], 1e3),
                    format_sig(r["max_acceleration_error_m_s2"], 1e3),
                    format_sig(r["limit_violation_rad"]),
                    format_sig(r["torque_cost"]),
                    format_sig(r["peak_torque_Nm"]),
                    format_sig(r["solve_time_median_us"]),
                ]
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


# --------------------------------------------------------------------------- running


def claim_method() -> tuple[str, str]:
    """The method to measure the claims with, and a note when it is the fallback."""
    from torqueopt_cli.methods import METHODS

    if CLAIM_METHOD in METHODS:
        return CLAIM_METHOD, ""
    return FALLBACK_METHOD, f"{CLAIM_METHOD} not installed: measured with {FALLBACK_METHOD}"


def _with_methods(loaded: LoadedConfig, raw: dict[str, Any], keep: Callable[[dict], bool]):
    raw = copy.deepcopy(raw)
    raw["methods"] = [m for m in raw["methods"] if keep(m)]
    return parse_config(raw, str(loaded.path), loaded.path)


def _method_label(entry: dict[str, Any]) -> str:
    return str(entry.get("label") or entry["name"])


@dataclass
class ExperimentPlans:
    """The two runs of one experiment: every (or the quick) method at dt, the claim at dt/2."""

    name: str
    main: Plan
    half: Plan
    rk4: Plan | None = None
    rk4_half: Plan | None = None


def _rerun(
    raw: dict[str, Any],
    loaded: LoadedConfig,
    entries: list[dict[str, Any]],
    suffix: str,
    dt_factor: float,
    integrator: str | None,
) -> Plan:
    """The claim method alone, at dt·`dt_factor` and optionally another integrator."""
    variant = copy.deepcopy(raw)
    variant["name"] = f"{loaded.name}_{suffix}"
    variant["methods"] = copy.deepcopy(entries)
    for i, sc in enumerate(loaded.scenarios):
        sim = dict(variant["scenarios"][i].get("simulation", {}))
        sim["dt"] = sc.simulation.dt * dt_factor
        if integrator:
            sim["integrator"] = integrator
        variant["scenarios"][i]["simulation"] = sim
    return make_plan(parse_config(variant, str(loaded.path), loaded.path))


def plan_experiments(
    config_dir: Path = CONFIG_DIR,
    experiments: list[str] | None = None,
    quick: bool = False,
) -> tuple[list[ExperimentPlans], str, str]:
    """Load and check every experiment before anything runs.

    Args:
        config_dir: Directory of the ``<experiment>.toml`` configs.
        experiments: Subset to run (default all of `EXPERIMENTS`).
        quick: Run only the claim method at dt (for tests and CI).

    Returns:
        The plans, the claim method and a note (non-empty for the fallback).

    Raises:
        ConfigError: Unknown experiment, missing or invalid config, claim method absent.
    """
    names = list(experiments) if experiments else list(EXPERIMENTS)
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise ConfigError(
            "--experiment", f"unknown experiment; choose from {', '.join(EXPERIMENTS)}", unknown[0]
        )
    method, note = claim_method()
    plans = []
    for name in names:
        loaded = load_config(Path(config_dir) / f"{name}.toml")
        raw = loaded.raw
        source = str(loaded.path)
        if method != CLAIM_METHOD:  # the dual network is absent: drop it, the fallback stands in
            raw = copy.deepcopy(raw)
            raw["methods"] = [m for m in raw["methods"] if m.get("name") != CLAIM_METHOD]
            if not any(m.get("name") in (method, "qp:*") for m in raw["methods"]):
                raw["methods"].append({"name": method})
            loaded = parse_config(raw, source, loaded.path)
        entries = [m for m in raw["methods"] if _method_label(m) == method]
        if not entries and any(m.get("name") == "qp:*" for m in raw["methods"]):
            entries = [{"name": method}]
        if not entries:
            raise ConfigError(f"{source}: methods", f"the claims need method '{method}'")
        main = loaded
        if quick:
            main = _with_methods(loaded, {**raw, "methods": entries}, lambda m: True)

        plans.append(
            ExperimentPlans(
                name,
                make_plan(main),
                _rerun(raw, loaded, entries, HALF_DT_DIR, 0.5, None),
                _rerun(raw, loaded, entries, RK4_DIR, 1.0, "rk4"),
                _rerun(raw, loaded, entries, RK4_HALF_DIR, 0.5, "rk4"),
            )
        )
    return plans, method, note


@dataclass
class Reproduction:
    """What `reproduce` produced.

    Attributes:
        out: The results directory.
        claims: The claims table (`CLAIM_COLUMNS`).
        summaries: Each experiment's summary at dt (every method run).
        figures: Figure files written.
    """

    out: Path
    claims: pd.DataFrame
    summaries: dict[str, pd.DataFrame]
    figures: list[Path] = field(default_factory=list)


#: The runs of one experiment: "main" (every method at dt) and the claim method's reruns.
RUN_KINDS = ("main", HALF_DT_DIR, RK4_DIR, RK4_HALF_DIR)
#: Reruns are written here inside the staging tree, then moved under their experiment.
_RERUN_STAGE = ".reruns"


def _plan_of(ep: ExperimentPlans, kind: str) -> Plan | None:
    return {"main": ep.main, HALF_DT_DIR: ep.half, RK4_DIR: ep.rk4, RK4_HALF_DIR: ep.rk4_half}[kind]


def case_count(plans: list[ExperimentPlans]) -> int:
    """Number of simulations `reproduce` will run (for progress bars)."""
    return sum(len(_plan_of(ep, kind).cases) for ep, kind in _tasks(plans))


def _tasks(exp_plans: list[ExperimentPlans]) -> list[tuple[ExperimentPlans, str]]:
    """(experiment, run kind) pairs, the costliest first, so that the short ones fill the end.

    Measured on 2 cores: a main run (every method, its time series and figures) ~25 s; the
    claim method's reruns at dt/2, rk4 and rk4 at dt/2 ~0.6, 1.3 and 2.5 s.
    """
    cost = {"main": 40, HALF_DT_DIR: 1, RK4_DIR: 2, RK4_HALF_DIR: 4}
    tasks = [(ep, kind) for ep in exp_plans for kind in RUN_KINDS if _plan_of(ep, kind)]
    return sorted(tasks, key=lambda task: -cost[task[1]])


def _run_task(
    ep: ExperimentPlans,
    kind: str,
    method: str,
    stage: Path,
    figure_methods: list[str] | None,
    tick: Callable | None,
) -> tuple[str, str, pd.DataFrame, Measurement]:
    """One run of one experiment; the main run also draws the experiment's figures."""
    plan = _plan_of(ep, kind)
    if kind == "main":
        summary, events = run_plan(plan, stage / ep.name, on_case=tick)
        if figure_methods is not None:
            from torqueopt_cli.figures.plots import plot_tree

            plot_tree(
                stage / ep.name, stage / "figures" / ep.name, methods=figure_methods,
                comparison=False,
            )  # fmt: skip
    else:
        where = stage / _RERUN_STAGE / ep.name / kind
        where.parent.mkdir(parents=True, exist_ok=True)
        summary, events = run_plan(plan, where, on_case=tick, timeseries=False)
    return ep.name, kind, summary, measurement_from_frames(ep.name, summary, events, method)


def _run_task_in_worker(
    config_dir: Path, name: str, kind: str, quick: bool, method: str, stage: Path,
    figure_methods: list[str] | None,
) -> tuple[str, str, pd.DataFrame, Measurement]:  # fmt: skip
    (ep,), _, _ = plan_experiments(config_dir, [name], quick)
    return _run_task(ep, kind, method, stage, figure_methods, None)


def reproduce(
    out: Path,
    *,
    force: bool = False,
    quick: bool = False,
    experiments: list[str] | None = None,
    config_dir: Path = CONFIG_DIR,
    figures: bool = True,
    on_case: Callable[[str, CaseResult | None], None] | None = None,
    plans: tuple[list[ExperimentPlans], str, str] | None = None,
    jobs: int = 1,
) -> Reproduction:
    """Run the experiments and write the results, the claims table and the figures.

    Layout: ``out/<experiment>/`` (a results directory with every method at
    dt), ``out/<experiment>/half_dt/`` (the claim method at dt/2, without time
    series), ``out/claims.md``, ``out/claims.csv``, ``out/figures/``. The tree
    is built in a hidden sibling and renamed into place at the end.

    Args:
        out: Results directory.
        force: Replace `out` if it is a torqueopt results directory (`outdir.check_target`).
        quick: Only the claim method (dt and dt/2).
        experiments: Subset of `EXPERIMENTS`; the other claims show "not run".
        config_dir: Directory of the experiment configs.
        figures: Draw the figures (`plots.plot_tree`).
        on_case: Progress callback, called with the experiment name and each case
            (with None for the case when experiments run in worker processes).
        plans: Result of `plan_experiments` when the caller already made it.
        jobs: Worker processes; above 1, experiments run in parallel (one per process).

    Raises:
        ConfigError: A config is invalid (nothing has run then).
        ResultsError: `out` may not be written (`outdir.check_target`), or another
            torqueopt process is writing it.
    """
    exp_plans, method, note = plans or plan_experiments(config_dir, experiments, quick)
    at_dt: dict[str, Measurement] = {}
    at_half: dict[str, Measurement] = {}
    at_rk4: dict[str, Measurement] = {}
    at_rk4_half: dict[str, Measurement] = {}
    summaries: dict[str, pd.DataFrame] = {}
    written: list[Path] = []

    def collect(name: str, summary: pd.DataFrame, measured: dict[str, Measurement]) -> None:
        summaries[name] = summary
        for key, into in (("main", at_dt), (HALF_DT_DIR, at_half), (RK4_DIR, at_rk4),
                          (RK4_HALF_DIR, at_rk4_half)):  # fmt: skip
            if key in measured:
                into[name] = measured[key]

    chosen = [m if m != CLAIM_METHOD else method for m in FIGURE_METHODS]
    figure_methods = chosen if figures else None
    tasks = _tasks(exp_plans)
    measured: dict[str, dict[str, Measurement]] = {ep.name: {} for ep in exp_plans}
    with staging_dir(Path(out), force, kind="reproduce") as stage:
        if jobs > 1 and len(tasks) > 1:
            # Runs are independent: one per worker process at a time, the costliest first,
            # each re-planned there from the same configs (Pinocchio models do not cross
            # process boundaries). A main run draws its experiment's figures in its worker.
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(
                max_workers=min(jobs, len(tasks)),
                mp_context=context,
                initializer=worker_init,
                initargs=(os.getpid(),),
            ) as pool:
                try:
                    with workers_starting():
                        futures = {
                            pool.submit(
                                _run_task_in_worker, config_dir, ep.name, kind, quick, method,
                                stage, figure_methods,
                            ): (ep, kind)
                            for ep, kind in tasks
                        }  # fmt: skip
                    for future in as_completed(futures):
                        ep, kind = futures[future]
                        name, kind, summary, meas = future.result()
                        measured[name][kind] = meas
                        if kind == "main":
                            summaries[name] = summary
                        if on_case:
                            for _ in range(len(_plan_of(ep, kind).cases)):
                                on_case(name, None)
                except BaseException:  # an interrupt, a failed run: end the others now
                    stop_pool(pool)
                    raise
        else:
            for ep, kind in tasks:

                def tick(res, name=ep.name):
                    if on_case:
                        on_case(name, res)

                name, kind, summary, meas = _run_task(ep, kind, method, stage, figure_methods,
                                                      tick)  # fmt: skip
                measured[name][kind] = meas
                if kind == "main":
                    summaries[name] = summary
        summaries = {ep.name: summaries[ep.name] for ep in exp_plans}  # table order
        reruns = stage / _RERUN_STAGE
        for ep in exp_plans:
            collect(ep.name, summaries[ep.name], measured[ep.name])
            for kind in RUN_KINDS[1:]:
                if (reruns / ep.name / kind).exists():
                    os.replace(reruns / ep.name / kind, stage / ep.name / kind)
            if (stage / ep.name / MARKER).is_file():  # its reruns are its files too (--force)
                write_marker(stage / ep.name, "run", tree_files(stage / ep.name))
        shutil.rmtree(reruns, ignore_errors=True)
        claims = claims_frame(at_dt, at_half, method, note, at_rk4, at_rk4_half)
        write_csv(stage / "claims.csv", claims)
        setup = setup_of(exp_plans)
        atomic_write_text(stage / "claims.md", claims_markdown(claims, summaries, setup=setup))
        if figures:
            from torqueopt_cli.figures.plots import plot_tree

            # Per-experiment figures were drawn with their runs; what is left is the
            # joint comparison across experiments (Fig 9).
            written = [p for p in (stage / "figures").rglob("*") if p.is_file()]
            written += plot_tree(stage, stage / "figures", methods=chosen, comparison=None,
                                 kinds=[])  # fmt: skip
    out = Path(out)
    figs = [out / p.relative_to(stage) for p in written]
    return Reproduction(out, claims, summaries, figs)


__all__ = [
    "CLAIMS",
    "CLAIM_COLUMNS",
    "CLAIM_METHOD",
    "CONFIG_DIR",
    "EVENT_TOLERANCE_S",
    "EXPERIMENTS",
    "Claim",
    "Measurement",
    "Reproduction",
    "Verdict",
    "claims_frame",
    "claims_markdown",
    "plan_experiments",
    "reproduce",
]
