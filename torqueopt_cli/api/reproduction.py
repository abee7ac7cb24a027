"""Zhang & Wang's experiments run as ``torqueopt reproduce`` runs them.

`plan_reproduction` loads and checks every experiment and the results folder before
anything runs; its `PlannedReproduction` counts the simulations (for the command's
progress bar) and runs them into the results, the claims table and the figures.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from torqueopt_cli.paper.experiments import CONFIG_DIR, ExperimentPlans, plan_experiments
from torqueopt_cli.paper.reproduce import Reproduction, case_count, reproduce
from torqueopt_cli.runner.case import CaseResult
from torqueopt_cli.store.outdir import check_target


@dataclass(frozen=True)
class PlannedReproduction:
    """The experiments checked before anything runs (`plan_reproduction`).

    Attributes:
        out: The results folder.
        force: Replace it if it is a torqueopt results folder.
        quick: Only the paper's method.
        config_dir: The folder of the experiment configs.
        plans: `paper.experiments.plan_experiments`'s plans, claim method and note.
    """

    out: Path
    force: bool
    quick: bool
    config_dir: Path
    plans: tuple[list[ExperimentPlans], str, str]

    @property
    def total(self) -> int:
        """Number of simulations `run` runs (for progress bars)."""
        return case_count(self.plans[0])

    def run(
        self,
        figures: bool = True,
        on_case: Callable[[str, CaseResult | None], None] | None = None,
        jobs: int | None = None,
    ) -> Reproduction:
        """Run the experiments; write the results, the claims table and the figures.

        Args:
            figures: Draw the figures (``--no-figures``: False).
            on_case: Called with the experiment name and each case (None for the case
                when experiments run in worker processes).
            jobs: Worker processes (``-j``); None: the CPU count (counted now).

        Raises:
            ResultsError: The folder may not be written, or another torqueopt process is
                writing it.
        """
        return reproduce(
            self.out,
            force=self.force,
            figures=figures,
            on_case=on_case,
            plans=self.plans,
            config_dir=self.config_dir,
            quick=self.quick,
            jobs=jobs if jobs is not None else os.cpu_count() or 1,  # counted when run
        )


def plan_reproduction(
    out_dir: Path,
    *,
    force: bool,
    quick: bool,
    experiments: list[str] | None,
    configs: Path | None,
) -> PlannedReproduction:
    """Every experiment loaded and checked, then the results folder, before anything runs
    (``torqueopt reproduce``).

    Args:
        out_dir: The results folder (``--out``).
        force: Replace it if torqueopt wrote it (``--force``).
        quick: Only the paper's method (``--quick``).
        experiments: Only these experiments (``--experiment``), or None for all.
        configs: The folder of the experiment configs (``--configs``); None:
            `paper.experiments.CONFIG_DIR`.

    Raises:
        ConfigError: An unknown experiment, a missing or invalid config.
        ResultsError: A folder that may not be written.
    """
    config_dir = configs if configs is not None else CONFIG_DIR
    plans = plan_experiments(config_dir, experiments, quick)  # everything checked first
    check_target(out_dir, force)
    return PlannedReproduction(out_dir, force, quick, config_dir, plans)


__all__ = ["PlannedReproduction", "plan_reproduction"]
