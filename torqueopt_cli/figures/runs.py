"""What a figure needs from a results folder: its runs' time series, limits and settings.

A `Run` is one (scenario, method) time series with the robot's joint limits and the
scenario's joint-limit (μ, η, on/off) and trajectory settings. Time series are read from
``timeseries/<scenario>__<method>.parquet`` (or ``.csv``), joint limits from the robot named
in the results' ``config.toml`` and η from its scenarios' ``joint_limits`` (`load_runs`);
results kept in memory (`api.Results`) give theirs to `make_runs`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import ValidationError

from torqueopt_cli.core.config import JointLimitsConfig
from torqueopt_cli.core.limits import critical_boundaries
from torqueopt_cli.core.robots import BUILTIN_ROBOTS, load_robot
from torqueopt_cli.exceptions import ResultsError, TorqueoptError
from torqueopt_cli.store.folder import read_results_config
from torqueopt_cli.store.paths import reading
from torqueopt_cli.store.readers import read_summary
from torqueopt_cli.store.timeseries import read_timeseries, timeseries_file


@dataclass
class Run:
    """One (scenario, method) time series with what is needed to draw it.

    Attributes:
        results_dir: The results directory it comes from.
        scenario: Scenario name.
        method: Method row label.
        frame: The time series (`store.timeseries.timeseries_frame` columns).
        lower: Joint lower limits θ⁻ in [rad].
        upper: Joint upper limits θ⁺ in [rad].
        limits: The scenario's joint-limit settings (μ, η, enabled).
        trajectory: The scenario's trajectory settings.
    """

    results_dir: Path
    scenario: str
    method: str
    frame: pd.DataFrame
    lower: np.ndarray
    upper: np.ndarray
    limits: JointLimitsConfig
    trajectory: dict

    @property
    def n(self) -> int:
        return sum(1 for c in self.frame.columns if c.startswith("q") and c.endswith("_rad")
                   and c[1:-4].isdigit())  # fmt: skip

    @property
    def t(self) -> np.ndarray:
        return self.frame["t_s"].to_numpy()

    def col(self, name: str) -> np.ndarray:
        return self.frame[name].to_numpy()

    @property
    def state_columns(self) -> list[str]:
        return [c for c in self.frame.columns if c.startswith("u") and c[1:].isdigit()]

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Inner edges of the critical areas ηθ⁻, ηθ⁺ in [rad]."""
        return critical_boundaries(self.lower, self.upper, self.limits)

    def limits_label(self) -> str:
        lim = self.limits
        if not lim.enabled:
            return f"limits ignored (η = {lim.eta:g} edges shown)"
        return f"μ = {lim.mu:g}, η = {lim.eta:g}"


def _read_config(results_dir: Path) -> dict:
    """The results' ``config.toml``: its robot table and its scenarios by name.

    Raises:
        ResultsError: Missing, unreadable, or a robot or scenarios entry of the wrong type.
    """
    path = results_dir / "config.toml"
    cfg = read_results_config(results_dir)
    for key in ("robot", "joint_limits"):
        if not isinstance(cfg.get(key, {}), dict):
            raise ResultsError(str(path), f"'{key}' must be a table")
    scenarios = cfg.get("scenarios", [])
    if not isinstance(scenarios, list) or not all(
        isinstance(sc, dict) and isinstance(sc.get("name"), str) for sc in scenarios
    ):
        raise ResultsError(str(path), "'scenarios' must be an array of tables with a name")
    for sc in scenarios:
        for key in ("joint_limits", "trajectory"):
            if not isinstance(sc.get(key, {}), dict):
                raise ResultsError(str(path), f"scenario '{sc['name']}': '{key}' must be a table")
    return cfg


def _robot_limits(results_dir: Path, cfg: dict, meta: dict) -> tuple[np.ndarray, np.ndarray]:
    rc = cfg.get("robot", {})
    name = str(rc.get("name", "puma560"))
    if name not in BUILTIN_ROBOTS and not Path(name).is_absolute():
        base = results_dir
        cfg_path = meta.get("config_path")
        if cfg_path:
            base = Path(cfg_path).parent
        name = str(base / name)
    robot = load_robot(
        name,
        tip_frame=rc.get("tip_frame"),
        task=rc.get("task", "position"),
        rotor_inertia=rc.get("rotor_inertia", True),
    )
    return np.asarray(robot.lower, dtype=float), np.asarray(robot.upper, dtype=float)


def _limits(path: Path, scenario: str, table: dict) -> JointLimitsConfig:
    """A scenario's joint-limit settings from the results' config.toml."""
    try:
        return JointLimitsConfig(**table)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(map(str, first["loc"]))
        raise ResultsError(
            str(path), f"scenario '{scenario}': joint_limits.{field}: {first['msg'].lower()}"
        ) from None


def load_runs(results_dir: str | Path, methods: Iterable[str] | None = None) -> list[Run]:
    """Every run of a results directory that has a time series.

    Args:
        results_dir: A directory written by ``torqueopt run`` (or one experiment of
            ``torqueopt reproduce``).
        methods: Keep only these method labels (default: all).

    Raises:
        ResultsError: Not a results directory, a malformed summary, metadata,
            config or time series, or no time series in it.
    """
    results_dir = Path(results_dir)
    summary_path = results_dir / "summary.csv"
    with reading(results_dir):
        found = summary_path.is_file()
    if not found:
        raise ResultsError(
            str(results_dir), "no summary.csv here (not a torqueopt results directory)"
        )
    methods = None if methods is None else list(methods)
    cfg = _read_config(results_dir)
    summary, meta = read_summary(results_dir)
    folder = results_dir / "timeseries"
    files = {}
    for run in summary[["scenario", "method"]].itertuples(index=False, name=None):
        path = timeseries_file(folder, *run)  # .parquet or .csv
        if path is not None:
            files[run] = path
    runs = make_runs(results_dir, summary, cfg, meta, files, methods)
    if not runs:
        present = list(dict.fromkeys(summary["method"]))
        if methods is not None and not set(methods) & set(present):
            raise ResultsError(str(results_dir), f"no method {', '.join(methods)} in its "
                               f"summary; choose from: {', '.join(present)}")  # fmt: skip
        which = "" if methods is None else f" for methods {', '.join(methods)}"
        raise ResultsError(
            str(results_dir),
            f"no time series{which} in timeseries/ (rerun without --no-timeseries)",
        )
    return runs


def make_runs(
    results_dir: Path,
    summary: pd.DataFrame,
    cfg: dict,
    meta: dict,
    series: Mapping[tuple[str, str], pd.DataFrame | Path],
    methods: Iterable[str] | None = None,
) -> list[Run]:
    """The drawable runs of results read or kept in memory (`api.Results`).

    Args:
        results_dir: The folder (a name only, for results in memory: titles, groups).
        summary: The summary (its rows set the order).
        cfg: The resolved config (robot, scenarios' joint limits and trajectories).
        meta: The metadata (``config_path``: where a relative URDF path starts).
        series: Time series by (scenario, method): frames, or files to read.
        methods: Keep only these method labels, in this order (default: all).

    Raises:
        ResultsError: The robot cannot be loaded, or a malformed time series or setting.
    """
    try:
        lower, upper = _robot_limits(results_dir, cfg, meta)
    except TorqueoptError as exc:
        raise ResultsError(
            str(results_dir / "config.toml"), f"cannot load the robot: {exc}"
        ) from None
    scenarios = {s["name"]: s for s in cfg.get("scenarios", [])}
    wanted = None if methods is None else list(methods)
    runs = []
    for run in summary[["scenario", "method"]].itertuples(index=False, name=None):
        scenario, method = run
        if (wanted is not None and method not in wanted) or run not in series:
            continue
        frame = series[run]
        if isinstance(frame, Path):
            frame = read_timeseries(frame, len(lower))
        sc = scenarios.get(scenario, {})
        limits = _limits(
            results_dir / "config.toml",
            scenario,
            sc.get("joint_limits", cfg.get("joint_limits", {})),
        )
        runs.append(
            Run(
                results_dir, scenario, method, frame, lower, upper, limits, sc.get("trajectory", {})
            )
        )
    if wanted is not None:  # keep the requested order (it sets the drawing order)
        runs.sort(key=lambda r: (r.scenario, wanted.index(r.method)))
    return runs


def _results_dirs(root: Path) -> list[Path]:
    """`root` itself when it is a results directory, else its result sub-directories."""
    with reading(root):
        if (root / "summary.csv").is_file():
            return [root]
        if not root.is_dir():
            raise ResultsError(str(root), "no such directory")
        subs = sorted(
            p
            for p in root.iterdir()
            if p.is_dir() and not p.name.startswith(".") and (p / "summary.csv").is_file()
        )  # fmt: skip (hidden: `outdir`'s)
    if not subs:
        raise ResultsError(str(root), "no summary.csv here or in its sub-directories "
                           "(not a torqueopt results directory)")  # fmt: skip
    return subs


__all__ = [
    "Run",
    "load_runs",
    "make_runs",
]
