"""The paper's experiments planned: the configs of ``configs/paper/``, each checked and
turned into its runs (every method at dt, the claim method's reruns at dt/2 and with rk4,
and the reference: the step QP solved exactly, with rk4) before anything runs."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torqueopt_cli.core.config import LoadedConfig
from torqueopt_cli.core.loading import load_config, parse_config
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.paper.claims import (
    CLAIM_METHOD,
    REFERENCE_DT_FACTOR,
    claim_method,
    reference_method,
)
from torqueopt_cli.runner.plan import Plan, make_plan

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


#: Sub-directory of each experiment holding the claim method's dt/2 rerun.
HALF_DT_DIR = "half_dt"
#: Sub-directories of the claim method's converged reruns (rk4 at dt and dt/2).
RK4_DIR = "rk4"
RK4_HALF_DIR = "rk4_half_dt"
#: Sub-directory of the reference run (`claims.reference_method` with rk4).
REF_DIR = "reference"


def _with_methods(loaded: LoadedConfig, raw: dict[str, Any], keep: Callable[[dict], bool]):
    raw = copy.deepcopy(raw)
    raw["methods"] = [m for m in raw["methods"] if keep(m)]
    return parse_config(raw, str(loaded.path), loaded.path)


def _method_label(entry: dict[str, Any]) -> str:
    return str(entry.get("label") or entry["name"])


@dataclass
class ExperimentPlans:
    """The runs of one experiment: every (or the quick) method at dt, the claim method's
    reruns (dt/2; rk4 at dt and dt/2) and the reference (`reference_label` says what)."""

    name: str
    main: Plan
    half: Plan
    rk4: Plan | None = None
    rk4_half: Plan | None = None
    reference: Plan | None = None
    reference_label: str = ""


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

        ref = reference_method()
        ref_dt = loaded.scenarios[0].simulation.dt * REFERENCE_DT_FACTOR
        plans.append(
            ExperimentPlans(
                name,
                make_plan(main),
                _rerun(raw, loaded, entries, HALF_DT_DIR, 0.5, None),
                _rerun(raw, loaded, entries, RK4_DIR, 1.0, "rk4"),
                _rerun(raw, loaded, entries, RK4_HALF_DIR, 0.5, "rk4"),
                _rerun(raw, loaded, [{"name": ref}], REF_DIR, REFERENCE_DT_FACTOR, "rk4")
                if ref
                else None,
                f"`{ref}` with rk4 at {ref_dt * 1e3:g} ms" if ref else "",
            )
        )
    return plans, method, note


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


__all__ = [
    "CONFIG_DIR",
    "EXPERIMENTS",
    "REF_DIR",
    "plan_experiments",
]
