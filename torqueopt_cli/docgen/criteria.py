"""The criteria table of docs/criteria.md, generated from results (never typed by hand).

    python -m torqueopt_cli.docgen.criteria results/criteria/circle_10cm \\
        results/criteria/circle_20cm [--into docs/criteria.md]

One row per task, criterion and group of methods whose figures agree (to the 4
significant digits shown): torque cost, joint drift, peak joint speed, peak self-motion
speed, the smallest joint-limit margin and the largest position error, with the status
and the loop that ran.
A method that does not follow criteria (its own law) shows as "own law" once per task
when its figures are the same under every criterion. ``--into`` replaces the table
between the ``<!-- criteria-table -->`` markers of that file.
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import pandas as pd

from torqueopt_cli.core.config import CriterionConfig
from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.methods import METHODS
from torqueopt_cli.store.columns import SUMMARY
from torqueopt_cli.store.folder import read_results_config

#: The figures shown, as summary columns.
FIGURES = (
    "torque_cost", "joint_drift_rad", "max_joint_speed_rad_s", "self_motion_speed_rad_s",
    "min_limit_margin_rad", "max_position_error_m",
)  # fmt: skip
MARKER = "<!-- criteria-table -->"
OWN_LAW = "own law (ignored)"


def _criterion_text(spec: dict) -> str:
    """'repetitive (λ₁ = 1, λ₂ = 1 1/s)' and the like, from a scenario's criterion table."""
    c = CriterionConfig(**spec)
    if c.name == "repetitive":
        return f"repetitive (λ₁ = {c.lambda1:g}, λ₂ = {c.lambda2:g} 1/s)"
    if c.name == "damped":
        return f"damped (k = {c.k:g} 1/s)"
    return c.name


def _method_text(method: dict) -> str:
    """A method's row label, with its null-space damping when set."""
    label = method.get("label") or method["name"]
    kd = method.get("null_space_damping")
    return f"{label} (k_d = {kd:g} 1/s)" if kd else label


def _value(column: str, value) -> str:
    """A figure in the column's display unit, 4 significant digits."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    _, factor = SUMMARY[column].display
    return f"{float(value) * factor:.4g}"


def rows_of(results: Path) -> list[dict]:
    """The table rows of one results directory (its summary and resolved config)."""
    config = read_results_config(results)
    summary = pd.read_csv(results / "summary.csv")
    task = config["name"].removeprefix("criteria_")
    criteria = {s["name"]: s.get("criterion", {}) for s in config["scenarios"]}
    methods = {m.get("label") or m["name"]: m for m in config["methods"]}
    groups: dict[tuple, dict] = {}
    for r in summary.to_dict("records"):
        spec = methods.get(r["method"], {"name": r["method"]})  # qp:* ran as qp:<backend>
        follows = getattr(METHODS.get(spec["name"]), "follows_criterion", False)
        criterion = _criterion_text(criteria[r["scenario"]]) if follows else OWN_LAW
        status = r["status"]
        if status != "ok":
            status = f"{status} at {r['failure_time_s']:g} s"
        figures = tuple(_value(c, r.get(c)) for c in FIGURES)
        key = (criterion, status, figures)
        if key not in groups:
            groups[key] = {"task": task, "criterion": criterion, "methods": {}, "status": status,
                           "figures": figures}  # fmt: skip
        groups[key]["methods"].setdefault(_method_text(spec), r.get("loop", ""))
    return list(groups.values())


def _loops(methods: dict[str, str]) -> str:
    """The loop column: the group's most common loop, and the methods that ran another."""
    loops = list(methods.values())
    common = max(loops, key=loops.count)
    others = [f"{m}: {loop}" for m, loop in methods.items() if loop != common]
    return f"{common} ({'; '.join(others)})" if others else common


def table(results: list[Path]) -> str:
    """The markdown table of the given results directories."""
    heads = [SUMMARY[c].header() for c in FIGURES]
    lines = [
        "| task | criterion | methods | status | " + " | ".join(heads) + " | loop |",
        "| --- | --- | --- | --- | " + " | ".join("---:" for _ in heads) + " | --- |",
    ]
    for path in results:
        for r in rows_of(Path(path)):
            lines.append(f"| {r['task']} | {r['criterion']} | {', '.join(r['methods'])} | "
                         f"{r['status']} | " + " | ".join(r["figures"]) +
                         f" | {_loops(r['methods'])} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def replace_in(page: Path, text: str) -> None:
    """Put `text` between the two `MARKER` lines of `page`."""
    body = page.read_text(encoding="utf-8")
    pattern = re.compile(f"({re.escape(MARKER)}\n)(?:.*?\n)?({re.escape(MARKER)})", re.S)
    if not pattern.search(body):
        raise SystemExit(f"error: {page}: no pair of {MARKER} lines to write between")
    page.write_text(pattern.sub(lambda m: m[1] + text.rstrip("\n") + "\n" + m[2], body),
                      encoding="utf-8")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path, help="results directories")
    parser.add_argument("--into", type=Path, help="write the table into this file")
    args = parser.parse_args(argv)
    for path in args.results:
        if not (path / "summary.csv").is_file() or not (path / "config.toml").is_file():
            raise SystemExit(f"error: {path}: not a results directory (summary.csv, config.toml)")
    try:
        text = table(args.results)
    except ResultsError as exc:  # an unreadable config.toml: one line, not a traceback
        raise SystemExit(f"error: {exc}") from None
    if args.into:
        replace_in(args.into, text)
    else:
        print(text, end="")


if __name__ == "__main__":
    main()
