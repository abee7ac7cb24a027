"""`torqueopt bench`: the per-step cost of each method split into parts, beside the
kernels' floor."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from torqueopt_cli.cli.common import app, guarded, max_memory_option
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import out
from torqueopt_cli.exceptions import ConfigError


@app.command(cls=HelpCommand)
@guarded
def bench(
    config: Annotated[
        Path | None,
        typer.Argument(metavar="CONFIG", help="Config (default: the paper's line with limits)."),
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option(
            "--steps",
            min=1,
            metavar="N",
            help="Control steps per repeat (default: the first scenario's whole run; "
            "--smoke: 300).",
        ),
    ] = None,
    repeat: Annotated[int, typer.Option("--repeat", min=1, metavar="K", help="Repetitions.")] = 1,
    smoke: Annotated[
        bool, typer.Option("--smoke", help="300 steps per method (unless --steps).")
    ] = False,
    csv: Annotated[
        Path | None, typer.Option("--csv", metavar="FILE", help="Also write the table as CSV.")
    ] = None,
    json_out: Annotated[
        Path | None, typer.Option("--json", metavar="FILE", help="Also write JSON.")
    ] = None,
    max_memory: Annotated[float | None, max_memory_option("the run timed")] = None,
) -> None:
    """Per-step cost of each method split into parts, beside the kernels' floor."""
    import dataclasses
    import json
    import platform

    import pandas as pd

    from torqueopt_cli.core.config import load_config
    from torqueopt_cli.paper.reproduce import CONFIG_DIR
    from torqueopt_cli.runner.bench import PARTS, TABLE_COLUMNS, WARMUP_STEPS, bench_plan
    from torqueopt_cli.runner.plan import check_memory, make_plan, run_size
    from torqueopt_cli.store.paths import check_output_file
    from torqueopt_cli.store.provenance import current
    from torqueopt_cli.store.results import atomic_write_text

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
    rows = bench_plan(plan, steps, repeat)
    table = Table(title=f"torqueopt bench: {plan.loaded.name} ({platform.machine()}, "
                  f"{os.cpu_count()} cores) — medians (p90) in µs")  # fmt: skip
    table.caption = (
        "solve time = assembly + solve (from the robot terms to θ̈, the span of the summary's "
        "solve-time columns, the same in every loop); path 'compiled': the Pinocchio pass from "
        "Python, then one kernel call (its parts stamped inside it); 'hybrid': compiled "
        "assembly and integration around the method's Python solve"
    )
    for col in TABLE_COLUMNS:
        table.add_column(col, justify="left" if col in ("method", "path") else "right")
    for r in rows:
        if "step_median_us" not in r:
            table.add_row(r["method"], r["path"], *["—"] * 7, r["status"])
            continue
        cells = [f"{r[f'{p}_median_us']:.1f} ({r[f'{p}_p90_us']:.1f})" for p in PARTS]
        table.add_row(
            r["method"], r["path"], *cells,
            f"{r['step_median_us']:.1f} ({r['step_p90_us']:.1f})",
            f"{r['floor_median_us']:.1f}", f"{r['step_over_floor']:.2f}",
            f"{r['real_time_factor']:.1f}",
        )  # fmt: skip
    out.print(table)
    out.print(f"measured on {current().line()}", markup=False, highlight=False, soft_wrap=True)
    timed_conditions = [r for r in rows if "conditions_us" in r]
    if timed_conditions:  # after the loop, on its records: outside every span above
        out.print(
            "optimality conditions (after the run, per step): "
            + ", ".join(f"{r['method']} {r['conditions_us']:.1f} µs" for r in timed_conditions)
        )
    for r in rows:
        if "plant_median_us" in r:  # the [plant]'s forward dynamics beside one Pinocchio pass
            out.print(
                f"{r['method']}: the plant's forward dynamics (ABA) {r['plant_median_us']:.1f} µs "
                f"= {r['plant_over_pass']:.2f}× the Pinocchio pass ({r['pass_median_us']:.1f} µs)"
            )
    if csv:
        atomic_write_text(csv, pd.DataFrame(rows).to_csv(index=False))
    if json_out:
        atomic_write_text(json_out, json.dumps(rows, indent=2) + "\n")
