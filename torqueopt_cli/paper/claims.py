"""The claims of the paper's Section V and their verdicts: each claim, the paper's figure,
the measured figure per step size and integrator, and the claims table (CSV, Markdown).

When is a claim reproduced
==========================

The paper simulates a continuous-time system (robot and network) and does
not state its integrator or step. Its claims are about that system, so the
verdict is taken with the rk4 integrator: the claim method with rk4 at dt and
at dt/2, and a claim is reproduced when it holds at both. Beside it:

* The paper's own run: the configs' integrator (``integrator = "euler"``: θ̈
  held over the control period and integrated exactly, a zero-order hold on
  θ̈) at dt = 1 ms, and at dt/2; its verdict is its own column (``zoh_verdict``).
  Where its figure halves with dt it is the integration's error, not the
  scheme's, and the table makes that visible instead of hiding it.
* A named reference (`REFERENCE_METHOD` with rk4 at dt/2): the step QP solved
  exactly at every stage (the scheme with a network that settles at once,
  c → 0; a QP backend has no state, so rk4 converges as h⁴ on it: 1.8e-13 m →
  1.0e-14 m on the 10 cm circle). The distance of the rk4 runs to it is shown:
  it is the network's finite-c lag (docs/paper.md, "rk4 at dt/2 and the
  network's lag"), not integration error.

A run that stops early (infeasible step, divergence, …) reproduces none of
its experiment's claims: every claim is about the whole 10 s task. A run that
completed (`exceptions.COMPLETED`: ``ok``, or ``inaccurate``/``violated`` by
its verdict) is measured; its status is shown beside the figure when not ``ok``.

* Bounds ("max position error < 0.09 mm"): the measured maximum is strictly
  below the paper's bound; the figure shows its margin (the share of the bound,
  or the factor above it).
* Event times ("θ4 enters its critical area at 7.37 s"):
  ``|measured − paper| ≤ EVENT_TOLERANCE_S = 0.05 s``. The paper prints two
  decimals, so a strict reading would be ±0.005 s, but that is finer than
  what its unstated numerics determine: the same events move by ≈ 0.016 s
  when dt is halved, and by ≈ 0.03 s between the configs' ZOH update at 1 ms
  and rk4. A tolerance below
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

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import pandas as pd

from torqueopt_cli import methods
from torqueopt_cli.exceptions import COMPLETED, ConfigError, Status
from torqueopt_cli.report.numbers import format_sig
from torqueopt_cli.store.provenance import git_commit

#: The paper's scheme, whose figures the claims are about.
CLAIM_METHOD = "dual_network"
#: Used for the claims when the dual network is not installed (it solves the same QP exactly).
FALLBACK_METHOD = "qp:proxqp"
#: Tolerance on event times for "reproduced", in [s] (see the module docstring).
EVENT_TOLERANCE_S = 0.05
#: The reference the rk4 runs are checked against: the step QP solved exactly (no network
#: state: rk4 converges on it as h⁴), with rk4 at dt·`REFERENCE_DT_FACTOR`. The first of
#: these installed is used. At the configs' dt it is converged already (qp:daqp, circle_10cm:
#: max position error 1.8e-13 m at 1 ms, 1.0e-14 m at 0.5 ms), at half the cost of dt/2
#: (it runs on the Python loop: ~6 s an experiment at 1 ms here).
REFERENCE_METHODS: tuple[str, ...] = ("qp:daqp", "qp:quadprog", "qp:proxqp")
REFERENCE_DT_FACTOR = 1.0


#: The joint the line experiments are about, 1-based.
JOINT = 4

CLAIM_COLUMNS: dict[str, tuple[str, str]] = {
    "experiment": ("", "experiment (config name in configs/paper)"),
    "claim_id": ("", "stable identifier of the claim"),
    "claim": ("", "what the paper reports (Section V)"),
    "paper": ("", "the paper's figure"),
    "measured_dt": (
        "",
        "measured figure of the paper's own run: the configs' integrator "
        "('euler': θ̈ held over dt and integrated exactly, a ZOH) at dt",
    ),
    "measured_dt2": ("", "the same at dt/2"),
    "zoh_verdict": (
        "",
        "the paper's own run's verdict: holds (at dt and dt/2), fails, "
        "holds at dt only, holds at dt/2 only, not run",
    ),
    "measured_rk4": ("", "measured figure with rk4 at dt"),
    "measured_rk4_dt2": ("", "measured figure with rk4 at dt/2"),
    "measured_ref": ("", "the reference's figure (`reference`: the step QP solved exactly, rk4)"),
    "ref_distance": ("", "rk4 at dt and at dt/2 minus the reference, in the figure's unit"),
    "reproduced": ("", "yes: holds with rk4 at dt and dt/2; no; not run"),
    "note": (
        "",
        "why the rk4 verdict differs between the two step sizes, or which method measured",
    ),
    "value_dt": ("SI", "the measured number at dt (m, m/s², rad or s)"),
    "value_dt2": ("SI", "the measured number at dt/2"),
    "value_rk4": ("SI", "the measured number with rk4 at dt"),
    "value_rk4_dt2": ("SI", "the measured number with rk4 at dt/2"),
    "value_ref": ("SI", "the reference's number"),
    "method": ("", "method the claim was measured with"),
    "reference": ("", "the reference run: method, integrator and control period"),
    "dt_s": ("s", "control period of the main run"),
    "dt2_s": ("s", "control period of the rerun"),
}


@dataclass(frozen=True)
class Measurement:
    """The claim method's results for one experiment at one step size.

    Attributes:
        experiment: Experiment name.
        dt: Control period in [s].
        row: The method's summary row (`store.schema.SUMMARY_COLUMNS`).
        events: Its critical-area events (`store.schema.EVENT_COLUMNS`), as dicts.
    """

    experiment: str
    dt: float
    row: dict[str, Any]
    events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def status(self) -> str:
        """The run's status (`exceptions.Status`)."""
        return str(self.row.get("status"))

    @property
    def ok(self) -> bool:
        """True when the run completed the whole task (`exceptions.COMPLETED`: ``ok``, or a
        verdict such as ``inaccurate`` on a run that ran to the end): its figures are
        measured; any other status stopped the run early."""
        return self.status in COMPLETED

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
    scale: float = 1.0
    unit: str = ""


NOT_RUN = Verdict("not run", float("nan"), None)
Evaluator = Callable[[Mapping[str, Measurement], str], Verdict]


def _stopped(meas: Measurement) -> str:
    t = meas.row.get("failure_time_s")
    when = f" at {float(t):.2f} s" if t is not None and math.isfinite(float(t)) else ""
    return f"run stopped{when} ({meas.row.get('status')})"


def _guard(func: Callable[[Measurement, Mapping[str, Measurement]], Verdict]) -> Evaluator:
    """Wrap an evaluator: experiment missing → not run; a run that is not a success (stopped,
    or completed ``violated``/``inaccurate``: its figure shown with its status) → the claim
    does not hold on it."""

    def evaluate(runs: Mapping[str, Measurement], experiment: str) -> Verdict:
        meas = runs.get(experiment)
        if meas is None:
            return NOT_RUN
        v = func(meas, runs)
        if not meas.ok:
            return Verdict(f"{v.text}; {_stopped(meas)}", v.value,
                           False if v.ok is not None else None, v.scale, v.unit)  # fmt: skip
        if meas.status != Status.OK:  # completed, not a success: measured, never reproducing
            return Verdict(f"{v.text}; run {meas.status}, not a success", v.value,
                           False if v.ok is not None else None, v.scale, v.unit)  # fmt: skip
        return v

    return evaluate


def _below(metric: str, bound: float, scale: float, unit: str) -> Evaluator:
    """Claim "max … < bound" on a summary column (bound in SI units)."""

    def f(meas: Measurement, _runs) -> Verdict:
        value = float(meas.row[metric])
        text = f"{value * scale:.3g} {unit} ({margin_text(value, bound)})"
        return Verdict(text, value, bool(value < bound), scale, unit)

    return _guard(f)


def margin_text(value: float, bound: float) -> str:
    """How a measured maximum stands against its bound: ``52 % of the bound`` (from 1 %),
    ``1/1.2e+06 of the bound`` (below 1 %) or ``1.4× the bound`` (at or above it)."""
    if not (math.isfinite(value) and bound > 0):
        return "no margin"
    ratio = value / bound
    if ratio >= 1:
        return f"{ratio:.2g}× the bound"
    if ratio >= 0.01:
        return f"{100 * ratio:.2g} % of the bound"
    if ratio <= 0:
        return "0 % of the bound"
    return f"1/{1 / ratio:.2g} of the bound"


def _within_limits() -> Evaluator:
    """Claim "no joint exceeds its Table I limits"."""

    def f(meas: Measurement, _runs) -> Verdict:
        viol = float(meas.row["limit_violation_rad"])
        margin = float(meas.row["min_limit_margin_rad"])
        if viol > 0:
            return Verdict(f"limit exceeded by {viol:.3g} rad", viol, False, 1.0, "rad")
        return Verdict(f"none exceeded (min margin {margin:.3g} rad)", viol, True, 1.0, "rad")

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
        return Verdict(f"{value:.3f} s (Δ {delta:+.3f} s)", value, bool(ok), 1.0, "s")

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
        text = f"min θ{JOINT} = {deepest:.3f} rad ({past})"
        return Verdict(text, deepest, bool(margin < 0), 1.0, "rad")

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
        return Verdict(text, a, bool(ok), 1.0, "s")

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
        return Verdict(text, deepest, bool(viol <= 0 and margin > 0), 1.0, "rad")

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


def _zoh_verdict(v1: Verdict, v2: Verdict) -> str:
    """The paper's own run's verdict at dt and dt/2, as one cell."""
    verdict, why = _pair_verdict(v1, v2)
    if verdict == "yes":
        return "holds"
    if verdict == "no":
        return why or "fails"
    return verdict


def _distance(ref: Verdict, *runs: tuple[str, Verdict]) -> str:
    """Each run's figure minus the reference's, in the figure's unit (empty without one)."""
    if not math.isfinite(ref.value):
        return ""
    parts = [f"{label}: {(v.value - ref.value) * ref.scale:+.2g} {ref.unit}".rstrip()
             for label, v in runs if math.isfinite(v.value)]  # fmt: skip
    return "; ".join(parts)


_NONE = Verdict("—", float("nan"), None)


def claims_frame(
    at_dt: Mapping[str, Measurement],
    at_half: Mapping[str, Measurement],
    method: str,
    note: str = "",
    at_rk4: Mapping[str, Measurement] | None = None,
    at_rk4_half: Mapping[str, Measurement] | None = None,
    at_ref: Mapping[str, Measurement] | None = None,
    reference: str = "",
) -> pd.DataFrame:
    """The claims table (`CLAIM_COLUMNS`) from the measurements.

    Args:
        at_dt: Claim-method measurements of the paper's own run (the configs' integrator,
            a ZOH on θ̈) at the configs' dt, by experiment.
        at_half: The same at dt/2.
        method: The method the measurements come from.
        note: Added to every row's note (e.g. that a fallback method was used).
        at_rk4: Measurements with rk4 at dt; with `at_rk4_half`, the verdict is taken on
            them; without, on the paper's own run (at dt and dt/2).
        at_rk4_half: Measurements with rk4 at dt/2.
        at_ref: The reference's measurements (`reference_method`, rk4), by experiment.
        reference: What the reference is (method, integrator, dt), for the table.
    """
    rows = []
    with_rk4 = at_rk4 is not None and at_rk4_half is not None
    for c in CLAIMS:
        v1 = c.evaluate(at_dt, c.experiment)
        v2 = c.evaluate(at_half, c.experiment)
        if with_rk4:
            r1 = c.evaluate(at_rk4, c.experiment)
            r2 = c.evaluate(at_rk4_half, c.experiment)
            verdict, why = _pair_verdict(r1, r2)
            why = "rk4 " + why if why else ""
        else:
            r1 = r2 = _NONE
            verdict, why = _pair_verdict(v1, v2)
        ref = c.evaluate(at_ref, c.experiment) if at_ref is not None else _NONE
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
                "zoh_verdict": _zoh_verdict(v1, v2),
                "measured_rk4": r1.text,
                "measured_rk4_dt2": r2.text,
                "measured_ref": ref.text,
                "ref_distance": _distance(ref, ("dt", r1), ("dt/2", r2)),
                "reproduced": verdict,
                "note": why,
                "value_dt": v1.value,
                "value_dt2": v2.value,
                "value_rk4": r1.value,
                "value_rk4_dt2": r2.value,
                "value_ref": ref.value,
                "method": method,
                "reference": reference if at_ref is not None else "",
                "dt_s": m1.dt if m1 else float("nan"),
                "dt2_s": m2.dt if m2 else float("nan"),
            }
        )
    return pd.DataFrame(rows, columns=list(CLAIM_COLUMNS))


def _dt_label(dt: float) -> str:
    if not math.isfinite(dt):
        return "—"
    return f"{dt * 1e3:g} ms"


#: What the configs' integrator (``integrator = "euler"``) does, for the table's header.
ZOH_UPDATE = (
    "θ̈ held over the control period and integrated exactly, θ += dt·θ̇ + ½dt²θ̈, "
    "θ̇ += dt·θ̈ (a zero-order hold on θ̈)"
)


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
    refs = [r for r in claims.get("reference", pd.Series(dtype=str)) if r]
    reference = refs[0] if refs else ""
    lines = []
    if header:
        lines += [
            "# Zhang & Wang, dual neural network: reproduction of Section V",
            "",
            f"Generated by `torqueopt reproduce` on "
            f"{datetime.now(UTC).isoformat(timespec='seconds')} (commit {git_commit()}).",
            f"Claims measured with `{method}`; {ran}. **The paper's own run** is the configs' "
            f'integrator (`integrator = "euler"`: {ZOH_UPDATE}) at dt = {d1}, every method; '
            f"the claim method is rerun with it at dt/2 (**ZOH** columns, their verdict in "
            "**ZOH verdict**) and with rk4 at dt and dt/2.",
            f"**Reproduced** = the claim holds with rk4 at both {d1} and {d2}. Event times "
            f"within ±{EVENT_TOLERANCE_S:g} s of the paper's; a bound's figure shows its "
            "margin (see `torqueopt_cli/paper/claims.py`).",
        ]
        if reference:
            lines += [
                f"**Reference**: {reference}, the step QP solved exactly at every stage (the "
                "scheme with a network that settles at once); **rk4 − ref.** is each rk4 "
                "run's figure minus the reference's: the network's finite-c lag, which grows "
                'as the step shrinks (docs/paper.md, "rk4 at dt/2 and the network\'s lag").',
            ]
        lines.append("")
        if changed:
            lines += [
                f"**Not the paper's setup:** the configs of {', '.join(changed)} differ from "
                "the shipped `configs/paper` ones; their verdicts compare those runs with the "
                "paper's figures and do not reproduce the paper.",
                "",
            ]
    cols = ["experiment", "claim", "paper", f"ZOH, {d1}", f"ZOH, {d2}", "ZOH verdict",
            f"rk4, {d1}", f"rk4, {d2}"]  # fmt: skip
    if reference:
        cols += ["reference", "rk4 − ref."]
    cols.append("reproduced")
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in claims.to_dict("records"):
        verdict = r["reproduced"]
        if r["note"]:
            verdict = f"{verdict} ({r['note']})"
        cells = [r["experiment"], r["claim"], r["paper"], r["measured_dt"], r["measured_dt2"],
                 r["zoh_verdict"], r["measured_rk4"], r["measured_rk4_dt2"]]  # fmt: skip
        if reference:
            cells += [r["measured_ref"], r["ref_distance"]]
        cells.append(verdict)
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
    n_yes = int((claims["reproduced"] == "yes").sum())
    n_zoh = int((claims["zoh_verdict"] == "holds").sum())
    lines += [
        "",
        f"{n_yes} of {len(claims)} claims reproduced; the paper's own run (ZOH at {d1} and "
        f"{d2}) holds {n_zoh} of them.",
        "",
    ]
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
                if status not in COMPLETED:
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


def claim_method() -> tuple[str, str]:
    """The method to measure the claims with, and a note when it is the fallback."""
    if CLAIM_METHOD in methods.METHODS:
        return CLAIM_METHOD, ""
    return FALLBACK_METHOD, f"{CLAIM_METHOD} not installed: measured with {FALLBACK_METHOD}"


def reference_method() -> str | None:
    """The first installed of `REFERENCE_METHODS` (None: no reference run)."""
    return next((m for m in REFERENCE_METHODS if m in methods.METHODS), None)


__all__ = [
    "CLAIMS",
    "CLAIM_COLUMNS",
    "CLAIM_METHOD",
    "EVENT_TOLERANCE_S",
    "REFERENCE_DT_FACTOR",
    "REFERENCE_METHODS",
    "Claim",
    "Measurement",
    "Verdict",
    "claims_frame",
    "claims_markdown",
    "margin_text",
    "reference_method",
]
