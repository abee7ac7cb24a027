"""The inputs of a comparison: summary frames combined into one (each run once), and the
warnings when they mix package versions, git commits, robots, control periods or
integrators.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.store.folder import read_results_config


def combine(summaries: list[tuple[str, pd.DataFrame]]) -> pd.DataFrame:
    """Concatenate summary frames, refusing a (scenario, method) run given twice.

    Args:
        summaries: (source path as given, frame from `read_summary`) pairs.

    Returns:
        One frame, rows in input order, with a ``source`` column added.

    Raises:
        ResultsError: Empty summary, or a run present twice (naming both files).
    """
    seen: dict[tuple[str, str], str] = {}
    frames = []
    for source, frame in summaries:
        if frame.empty:
            raise ResultsError(source, "summary has no runs")
        dup = frame.duplicated(["scenario", "method"])
        if dup.any():
            row = frame[dup].iloc[0]
            raise ResultsError(
                source, f"run '{row['scenario']} / {row['method']}' appears twice in this summary"
            )
        for key in zip(frame["scenario"], frame["method"], strict=True):
            if key in seen:
                raise ResultsError(
                    source,
                    f"run '{key[0]} / {key[1]}' is also in {seen[key]}; "
                    "each scenario × method may appear once",
                )
        seen.update(dict.fromkeys(zip(frame["scenario"], frame["method"], strict=True), source))
        frames.append(frame.assign(source=source))
    return pd.concat(frames, ignore_index=True)


def _short_commit(commit: str) -> str:
    dirty = commit.endswith("-dirty")
    base = commit.removesuffix("-dirty")
    return base[:12] + ("-dirty" if dirty else "")


def version_warning(metas: list[tuple[str, dict[str, Any]]]) -> str | None:
    """One line describing mixed package versions or git commits, or None.

    Args:
        metas: (source, metadata.json contents) pairs; empty metadata is skipped.
    """
    known = [(s, m) for s, m in metas if m]
    if len(known) < 2:
        return None
    parts = []
    versions: dict[str, list[str]] = {}
    for _, meta in known:
        packages = meta.get("packages")
        if not isinstance(packages, dict):
            continue
        for name, version in packages.items():
            seen = versions.setdefault(str(name), [])
            if str(version) not in seen:
                seen.append(str(version))
    mixed = [f"{name} {' vs '.join(v)}" for name, v in versions.items() if len(v) > 1]
    if mixed:
        parts.append("package versions (" + ", ".join(mixed) + ")")
    commits: list[str] = []
    for _, meta in known:
        commit = str(meta.get("git_commit", "unknown"))
        if commit not in commits:
            commits.append(commit)
    if len(commits) > 1:
        parts.append("git commits (" + " vs ".join(_short_commit(c) for c in commits) + ")")
    if not parts:
        return None
    return "results mix " + " and ".join(parts) + "; numbers may not be comparable"


#: What a comparison should not mix, as `setup_warning` names it.
SETUP_FIELDS = {"robot": "robots", "dt_s": "control periods dt", "integrator": "integrators"}


def read_config_toml(folder: Path) -> dict:
    """A results folder's config.toml as a dict ({} when missing or unreadable)."""
    try:
        return read_results_config(folder)
    except ResultsError:  # only the integrators come from it: the tables do without
        return {}


def setup_of(frame: pd.DataFrame, meta: dict, cfg: dict) -> dict[str, list[str]]:
    """Robot, control periods and integrators of one input (`setup_warning`).

    dt comes from the summary (per run); the robot from the metadata or the config; the
    integrators from the config (`cfg`: config.toml's data), scenario overrides included.
    """
    setup: dict[str, list[str]] = {
        "dt_s": [f"{float(v):g} s" for v in dict.fromkeys(frame["dt_s"]) if v == v]
    }
    robot = meta.get("robot") or (cfg.get("robot") or {}).get("name")
    if robot:
        setup["robot"] = [str(robot)]
    sim = cfg.get("simulation") if isinstance(cfg.get("simulation"), dict) else None
    if sim is not None:
        default = str(sim.get("integrator", "euler"))
        integrators = [default]
        for sc in cfg.get("scenarios", []):
            own = sc.get("simulation", {}) if isinstance(sc, dict) else {}
            if isinstance(own, dict):
                integrators.append(str(own.get("integrator", default)))
        setup["integrator"] = list(dict.fromkeys(integrators))
    return setup


def setup_warning(setups: list[tuple[str, dict[str, list[str]]]]) -> str | None:
    """One line naming the robots, control periods or integrators the inputs mix, or None.

    Args:
        setups: (source, {field of `SETUP_FIELDS`: values in that source}) pairs; a field
            a source does not know (no config.toml) is left out of the comparison.
    """
    parts = []
    for key, words in SETUP_FIELDS.items():
        seen: list[str] = []
        for _, setup in setups:
            for value in setup.get(key, []):
                if value not in seen:
                    seen.append(value)
        if len(seen) > 1:
            parts.append(f"{words} ({' vs '.join(seen)})")
    if not parts:
        return None
    return "results mix " + ", ".join(parts) + "; their numbers are not like for like"
