"""Step QPs exported by `torqueopt export-qps`, one per scenario and step.

Run with qpbenchmark's own command line, as its own test sets:

    qpbenchmark --results-path results/torqueopt_steps.csv torqueopt_steps.py run --author NAME

Problems are ``problems/<scenario>__<step>.npz`` (qpsolvers ``Problem.save``); reference
solutions (x, y, z, z_box, cost) are ``reference/`` files of the same names, and
``manifest.csv`` lists every problem with its time, sizes and active constraints.
"""

from pathlib import Path

import qpbenchmark
from qpbenchmark.problem import Problem

HERE = Path(__file__).resolve().parent


class TorqueoptSteps(qpbenchmark.TestSet):
    """The per-step QPs in joint accelerations of torqueopt runs."""

    @property
    def description(self) -> str:
        return (
            "Per-step QPs in joint accelerations of redundant-manipulator control "
            "(torqueopt): H-weighted cost, task equality, joint-acceleration bounds and "
            "torque rows where configured; each step solved as an independent problem."
        )

    @property
    def title(self) -> str:
        return "torqueopt step QPs"

    @property
    def sparse_only(self) -> bool:
        return False

    def define_tolerances(self, runtime: float = 1.0) -> None:
        super().define_tolerances(runtime)

    def __iter__(self):
        for path in sorted((HERE / "problems").glob("*.npz")):
            yield Problem.load(str(path))
