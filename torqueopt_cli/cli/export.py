"""`torqueopt export-qps`: the per-step QPs of runs as a qpbenchmark test set."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from torqueopt_cli.cli.common import app, guarded
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import err


@app.command("export-qps", cls=HelpCommand)
@guarded
def export_qps(
    sources: Annotated[
        list[Path],
        typer.Argument(metavar="CONFIG_OR_RESULTS", help="Configs or results directories."),
    ],
    out_dir: Annotated[Path, typer.Option("--out", "-o", metavar="DIR", help="Test-set folder.")],
    every: Annotated[
        int, typer.Option("--every", min=1, metavar="K", help="Keep steps 0, K, 2K, …")
    ] = 1,
    method: Annotated[
        str | None,
        typer.Option(
            "--method",
            metavar="LABEL",
            help="The QP method whose closed loop gives the states (default: the config's "
            "first qp: row, else qp:proxqp).",
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace DIR if torqueopt wrote it.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No summary lines.")] = False,
) -> None:
    """Write the step QPs of runs as qpsolvers Problem files with reference solutions and a
    test-set module qpbenchmark runs (`qpbenchmark --results-path R.csv
    DIR/torqueopt_steps.py run --author NAME`)."""
    from torqueopt_cli.api import testset  # here, not at the top: CLI start-up time

    done = testset.export_qps(sources, out_dir, every, method, force)
    if quiet:
        return
    for r in done.runs:
        note = f" ({r['status']}: {r['message']})" if r["status"] != "ok" or r["message"] else ""
        err.print(f"{r['scenario']}: {r['exported']} problems along {r['method']}, "
                  f"{r['steps']} steps{note}", markup=False, highlight=False)  # fmt: skip
    err.print(f"{done.problems} problems written to {out_dir}; run them with: qpbenchmark "
              f"--results-path RESULTS.csv {done.module} run --author NAME",
              markup=False, highlight=False, soft_wrap=True)  # fmt: skip
