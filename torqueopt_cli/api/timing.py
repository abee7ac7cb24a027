"""The per-step cost of each method, split into parts (``torqueopt bench``): `bench` checks
and times a config's methods, `write_bench` writes the rows as CSV and JSON."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from torqueopt_cli.core.loading import load_config
from torqueopt_cli.exceptions import ConfigError
from torqueopt_cli.paper.experiments import CONFIG_DIR
from torqueopt_cli.runner.bench import PARTS, TABLE_COLUMNS, WARMUP_STEPS, bench_plan
from torqueopt_cli.runner.memory import check_memory, run_size
from torqueopt_cli.runner.plan import make_plan
from torqueopt_cli.store.atomic import atomic_write_text
from torqueopt_cli.store.outdir import check_output_file
from torqueopt_cli.store.provenance import current


@dataclass(frozen=True)
class Bench:
    """The timings of a config's methods (`bench`).

    Attributes:
        name: The config's name.
        rows: One row per method (`runner.bench.bench_plan`: medians and p90 in [µs]).
    """

    name: str
    rows: list[dict[str, Any]]

    @staticmethod
    def measured_on() -> str:
        """The machine the timings are from, in one line (`provenance.current`)."""
        return current().line()


def bench(
    config: Path | None,
    steps: int | None,
    repeat: int,
    smoke: bool,
    csv: Path | None,
    json_out: Path | None,
    max_memory: float | None,
) -> Bench:
    """Time each method of a config's first scenario (``torqueopt bench``).

    Args:
        config: The config (default: the paper's line with limits).
        steps: Control steps per repeat (``--steps``; None: the whole run, or 300 with
            `smoke`).
        repeat: Repetitions (``--repeat``).
        smoke: 300 steps per method unless `steps` (``--smoke``).
        csv: Where `write_bench` will write CSV (checked before anything runs), or None.
        json_out: Where it will write JSON (``--json``), or None.
        max_memory: Memory limit in [GB] for the run timed (``--max-memory``), or None.

    Raises:
        ConfigError: An invalid config, no step left after the warm-up, a run too large.
        ResultsError: An output file over the config or over the other output.
    """
    path = config or CONFIG_DIR / "line_limits.toml"
    # Before the benchmark runs (a bad path fails at once): never over the config being
    # timed, nor --json over --csv.
    avoid = {Path(path): "the config being benchmarked"}
    if csv is not None:
        check_output_file(csv, avoid)
        avoid[Path(csv)] = "the --csv file too (--csv and --json name the same file)"
    if json_out is not None:
        check_output_file(json_out, avoid)
    plan = make_plan(load_config(path))
    if smoke:
        steps = steps or 300
    sc = plan.loaded.scenarios[0]  # the task bench times, for at most `steps` steps
    timed = sc.steps if steps is None else min(sc.steps, steps)
    if timed <= WARMUP_STEPS:  # every step would be warm-up: a table of dashes
        field = "--steps" if steps is not None and steps < sc.steps else f"scenarios.{sc.name}"
        raise ConfigError(
            field,
            f"{timed} control steps leave none timed after the {WARMUP_STEPS}-step warm-up; "
            f"give more than {WARMUP_STEPS}",
        )
    profile = 40 * (timed + 1)  # its 5 int64 stamps per step
    sizes = [
        (
            f"scenarios.{sc.name} × {spec.label}",
            dataclasses.replace(run_size(plan, sc, spec), steps=timed).bytes() + profile,
        )
        for spec in plan.methods
    ]
    check_memory(sizes, plan.loaded.where, 1, max_memory)
    return Bench(plan.loaded.name, bench_plan(plan, steps, repeat))


def write_bench(rows: list[dict[str, Any]], csv: Path | None, json_out: Path | None) -> None:
    """The rows of `bench` as CSV and as JSON (each atomically; None: not written)."""
    if csv:
        atomic_write_text(csv, pd.DataFrame(rows).to_csv(index=False))
    if json_out:
        atomic_write_text(json_out, json.dumps(rows, indent=2) + "\n")


#: `PARTS` and `TABLE_COLUMNS` (`runner.bench`): the parts of a step timed, the table's columns.
__all__ = ["PARTS", "TABLE_COLUMNS", "Bench", "bench", "write_bench"]
