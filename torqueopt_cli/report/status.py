"""A run's status as a comparison shows it: ``ok``, or its failure and the simulated
time of it (``infeasible @ 3.26 s``), and the note that says why runs failed.
"""

from __future__ import annotations

import math
from typing import Any

import pandas as pd


def status_text(row: dict[str, Any] | pd.Series) -> str:
    """``ok``, or the failure status with its simulated time, e.g. ``infeasible @ 3.26 s``."""
    status = str(row["status"])
    if status == "ok":
        return status
    t = row.get("failure_time_s", float("nan"))
    if t is None or not math.isfinite(float(t)):
        return status
    return f"{status} @ {float(t):.4g} s"


def failure_note(frame: pd.DataFrame) -> str | None:
    """Why the failed runs of `frame` failed: each one's status, time and message; the
    violated and the inaccurate runs apart (they ran the whole task), each with why.

    The message is the one recorded in the run's row (a QP backend's own status, e.g.
    ``highs: Infeasible``, and the LP's verdict on the step's constraints). None when
    every run is ok.
    """
    failed, violated, inaccurate = [], [], []
    for r in frame.to_dict("records"):
        if str(r["status"]) == "ok":
            continue
        message = r.get("message")
        detail = f": {message}" if isinstance(message, str) and message.strip() else ""
        # Ran through, not failures (docs/statuses.md, Status): each kind apart.
        if str(r["status"]) == "inaccurate":
            inaccurate.append(f"{r['scenario']} × {r['method']}{detail}")
        elif str(r["status"]) == "violated":
            violated.append(f"{r['scenario']} × {r['method']}{detail}")
        else:
            failed.append(f"{r['scenario']} × {r['method']}, {status_text(r)}{detail}")
    parts = []
    if failed:
        parts.append("Failed runs: " + "; ".join(failed) + ".")
    if violated:
        parts.append("Runs that broke an enabled limit (the whole task ran, not a success): "
                     + "; ".join(violated) + ".")  # fmt: skip
    if inaccurate:
        parts.append("Inaccurate runs (the whole task ran, past the accuracy profile's "
                     "tolerances): " + "; ".join(inaccurate) + ".")  # fmt: skip
    return " ".join(parts) or None
