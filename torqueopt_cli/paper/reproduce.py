"""Reproduce Section V of Zhang & Wang's dual-network paper (docs/paper.md).

`reproduce` runs the six experiment configs of ``configs/paper/`` (every
method on identical tasks), reruns the paper's scheme — the dual network —
at half the control period and with rk4 at dt and dt/2, runs the reference (the step
QP solved exactly, rk4), and turns them into a claims table: each claim the paper's
Section V makes, the paper's figure, the measured figures, and whether the claim is
reproduced.

The experiments are planned in `paper.experiments`, the claims judged in `paper.claims`;
here they run (in this process or in worker processes) and the folder is written.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from torqueopt_cli.figures.plots import plot_tree
from torqueopt_cli.paper.claims import (
    CLAIM_METHOD,
    Measurement,
    claims_frame,
    claims_markdown,
    measurement_from_frames,
)
from torqueopt_cli.paper.experiments import (
    CONFIG_DIR,
    HALF_DT_DIR,
    REF_DIR,
    RK4_DIR,
    RK4_HALF_DIR,
    ExperimentPlans,
    plan_experiments,
    setup_of,
)
from torqueopt_cli.runner.case import CaseResult
from torqueopt_cli.runner.execute import run_plan
from torqueopt_cli.runner.plan import Plan
from torqueopt_cli.runtime.interrupts import stop_pool, worker_init, workers_starting
from torqueopt_cli.store.atomic import atomic_write_text, write_csv
from torqueopt_cli.store.outdir import MARKER, staging_dir, tree_files, write_marker

#: Methods drawn in the reproduction's figures (the QP backends all give the same solution).
FIGURE_METHODS: tuple[str, ...] = (CLAIM_METHOD, "pseudoinverse", "null_space", "qp:proxqp")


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
RUN_KINDS = ("main", HALF_DT_DIR, RK4_DIR, RK4_HALF_DIR, REF_DIR)
#: Reruns are written here inside the staging tree, then moved under their experiment.
_RERUN_STAGE = ".reruns"


def _plan_of(ep: ExperimentPlans, kind: str) -> Plan | None:
    return {"main": ep.main, HALF_DT_DIR: ep.half, RK4_DIR: ep.rk4, RK4_HALF_DIR: ep.rk4_half,
            REF_DIR: ep.reference}[kind]  # fmt: skip


def case_count(plans: list[ExperimentPlans]) -> int:
    """Number of simulations `reproduce` will run (for progress bars)."""
    return sum(len(_plan_of(ep, kind).cases) for ep, kind in _tasks(plans))


def _tasks(exp_plans: list[ExperimentPlans]) -> list[tuple[ExperimentPlans, str]]:
    """(experiment, run kind) pairs, the costliest first, so that the short ones fill the end.

    Measured on 2 cores: a main run (every method, its time series and figures) ~25 s; the
    claim method's reruns at dt/2, rk4 and rk4 at dt/2 ~0.6, 1.3 and 2.5 s; the reference
    (a QP backend with rk4 at dt/2, on the Python loop) ~11 s.
    """
    cost = {"main": 40, HALF_DT_DIR: 1, RK4_DIR: 2, RK4_HALF_DIR: 4, REF_DIR: 15}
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
            plot_tree(
                stage / ep.name, stage / "figures" / ep.name, methods=figure_methods,
                comparison=False,
            )  # fmt: skip
    else:
        where = stage / _RERUN_STAGE / ep.name / kind
        where.parent.mkdir(parents=True, exist_ok=True)
        summary, events = run_plan(plan, where, on_case=tick, timeseries=False)
    if kind == REF_DIR:  # the reference's own (single) method, not the claim method
        method = str(summary["method"].iloc[0])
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
    dt), ``out/<experiment>/half_dt/``, ``rk4/``, ``rk4_half_dt/`` (the claim method at
    dt/2, with rk4 at dt and dt/2, without time series), ``out/<experiment>/reference/``
    (the reference: `claims.reference_method` with rk4), ``out/claims.md``,
    ``out/claims.csv``, ``out/figures/``. The tree is built in a hidden sibling and renamed
    into place at the end.

    Args:
        out: Results directory.
        force: Replace `out` if it is a torqueopt results directory (`outdir.check_target`).
        quick: Only the claim method (dt and dt/2).
        experiments: Subset of `EXPERIMENTS`; the other claims show "not run".
        config_dir: Directory of the experiment configs.
        figures: Draw the figures (`figures.plots.plot_tree`).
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
    at_ref: dict[str, Measurement] = {}
    summaries: dict[str, pd.DataFrame] = {}
    written: list[Path] = []

    def collect(name: str, summary: pd.DataFrame, measured: dict[str, Measurement]) -> None:
        summaries[name] = summary
        for key, into in (("main", at_dt), (HALF_DT_DIR, at_half), (RK4_DIR, at_rk4),
                          (RK4_HALF_DIR, at_rk4_half), (REF_DIR, at_ref)):  # fmt: skip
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
        reference = next((ep.reference_label for ep in exp_plans if ep.reference), "")
        claims = claims_frame(at_dt, at_half, method, note, at_rk4, at_rk4_half,
                              at_ref if reference else None, reference)  # fmt: skip
        write_csv(stage / "claims.csv", claims)
        setup = setup_of(exp_plans)
        atomic_write_text(stage / "claims.md", claims_markdown(claims, summaries, setup=setup))
        if figures:
            # Per-experiment figures were drawn with their runs; what is left is the
            # joint comparison across experiments (Fig 9).
            written = [p for p in (stage / "figures").rglob("*") if p.is_file()]
            written += plot_tree(stage, stage / "figures", methods=chosen, comparison=None,
                                 kinds=[])  # fmt: skip
    out = Path(out)
    figs = [out / p.relative_to(stage) for p in written]
    return Reproduction(out, claims, summaries, figs)


__all__ = [
    "Reproduction",
    "reproduce",
]
