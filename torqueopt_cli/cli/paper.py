"""`torqueopt reproduce` (the paper's experiments and claims) and `torqueopt plot` (the work
is `api.reproduction`'s and `api.drawing`'s; the progress bar and the claims table are here)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from torqueopt_cli.cli.common import app, fail, guarded, progress_bar
from torqueopt_cli.cli.figure_options import color_option, method_label_option, style_option
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import err, out


def print_claims(claims, console=out) -> None:
    """The claims table: paper vs measured (the paper's own ZOH run and rk4, dt and dt/2;
    the reference and the rk4 runs' distance to it), reproduced or not."""
    dt = claims["dt_s"].dropna()
    dt2 = claims["dt2_s"].dropna()
    d1 = f"{float(dt.iloc[0]) * 1e3:g} ms" if len(dt) else "dt"
    d2 = f"{float(dt2.iloc[0]) * 1e3:g} ms" if len(dt2) else "dt/2"
    method = claims["method"].iloc[0] if len(claims) else ""
    refs = [r for r in claims.get("reference", []) if isinstance(r, str) and r]
    title = f"Zhang & Wang claims, measured with {method}"
    if refs:
        title += f"; reference {refs[0].replace('`', '')}"
    table = Table(title=title, show_lines=True)
    columns = [
        ("experiment", {}),
        ("claim", {"overflow": "fold"}),
        ("paper", {}),
        (f"ZOH (euler), {d1}", {"overflow": "fold"}),
        (f"ZOH (euler), {d2}", {"overflow": "fold"}),
        ("ZOH verdict", {"overflow": "fold"}),
        (f"rk4, {d1}", {"overflow": "fold"}),
        (f"rk4, {d2}", {"overflow": "fold"}),
    ]
    if refs:
        columns += [("reference", {"overflow": "fold"}), ("rk4 − ref.", {"overflow": "fold"})]
    columns.append(("reproduced (rk4)", {}))
    for col, kw in columns:
        table.add_column(col, **kw)
    colours = {"yes": "green", "no": "red"}
    for r in claims.to_dict("records"):
        verdict = r["reproduced"]
        shown = f"[{colours.get(verdict, 'yellow')}]{verdict}[/]"
        if r["note"]:
            shown += f"\n{r['note']}"
        cells = [r["experiment"], r["claim"], r["paper"], r["measured_dt"], r["measured_dt2"],
                 r["zoh_verdict"], r["measured_rk4"], r["measured_rk4_dt2"]]  # fmt: skip
        if refs:
            cells += [r["measured_ref"], r["ref_distance"]]
        table.add_row(*[str(c) for c in cells], shown)
    console.print(table)
    n_yes = int((claims["reproduced"] == "yes").sum())
    n_zoh = int((claims["zoh_verdict"] == "holds").sum())
    console.print(
        f"{n_yes} of {len(claims)} claims reproduced; the paper's own run (ZOH) holds {n_zoh}",
        markup=False,
        highlight=False,
    )


@app.command(cls=HelpCommand)
@guarded
def reproduce(
    out_dir: Annotated[
        Path, typer.Option("--out", "-o", metavar="DIR", help="Results directory.")
    ] = Path("results/paper"),
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace OUT if it is a torqueopt results directory."),
    ] = False,
    quick: Annotated[
        bool, typer.Option("--quick", help="Only the paper's method (for tests and CI).")
    ] = False,
    experiment: Annotated[
        list[str] | None,
        typer.Option(
            "--experiment", "-e", metavar="NAME", help="Run only this experiment (repeatable)."
        ),
    ] = None,
    configs: Annotated[
        Path | None,
        typer.Option(
            "--configs",
            metavar="DIR",
            help="Directory of the experiment configs (default configs/paper).",
        ),
    ] = None,
    no_figures: Annotated[
        bool, typer.Option("--no-figures", help="Do not draw the figures.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs", "-j", min=1, metavar="N", help="Worker processes (default: the CPU count)."
        ),
    ] = None,
) -> None:
    """Run Zhang & Wang's experiments and print the claims table (paper vs measured)."""
    from torqueopt_cli.api import reproduction  # here, not at the top: CLI start-up time

    planned = reproduction.plan_reproduction(
        out_dir, force=force, quick=quick, experiments=experiment, configs=configs
    )
    total = planned.total
    with progress_bar(quiet) as progress:
        task = progress.add_task("reproduce", total=total, last="")

        def tick(name, res):
            progress.update(task, advance=1, last=name if res is None else f"{name} / {res.method}")

        result = planned.run(figures=not no_figures, on_case=tick, jobs=jobs)
    print_claims(result.claims)
    err.print(
        f"results, claims.md and claims.csv written to {result.out}"
        + (f" ({len(result.figures)} figure files)" if result.figures else ""),
        markup=False,
        highlight=False,
    )


@app.command(cls=HelpCommand)
@guarded
def plot(
    results_dir: Annotated[
        Path,
        typer.Argument(
            metavar="RESULTS_DIR",
            help="Results directory, or a directory of them (results/paper).",
        ),
    ],
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", metavar="DIR", help="Figure directory (default RESULTS_DIR/figures)."
        ),
    ] = None,
    method: Annotated[
        list[str] | None,
        typer.Option(
            "--method", "-m", metavar="METHOD", help="Draw only this method (repeatable)."
        ),
    ] = None,
    joint4_comparison: Annotated[
        bool | None,
        typer.Option(
            "--joint4-comparison/--no-joint4-comparison",
            help="Draw θ4 of runs of one task that differ in μ/η (paper Fig 9); "
            "default: when RESULTS_DIR holds several results directories.",
        ),
    ] = None,
    fmt: Annotated[
        list[str] | None,
        typer.Option("--format", metavar="[png|pdf]", help="png and/or pdf (default both)."),
    ] = None,
    kind: Annotated[
        list[str] | None,
        typer.Option(
            "--kind",
            metavar="KIND",
            help="Figure kind (repeatable): path, errors, joints, rates, torques, dual "
            "(default all).",
        ),
    ] = None,
    style: Annotated[str, style_option()] = "default",
    color: Annotated[list[str] | None, color_option()] = None,
    method_label: Annotated[list[str] | None, method_label_option()] = None,
) -> None:
    """Draw the paper's kinds of figures (PNG and PDF) from a results directory."""
    from torqueopt_cli.api import drawing  # here, not at the top: CLI start-up time
    from torqueopt_cli.figures.options import figure_settings  # (start-up)

    formats = tuple(fmt) if fmt else drawing.FORMATS
    bad = [f for f in formats if f not in drawing.FORMATS]
    if bad:
        fail(f"--format: unsupported format '{bad[0]}'; choose from {', '.join(drawing.FORMATS)}")
    style, colours, labels = figure_settings(style, color, method_label)
    drawn = drawing.plot_folder(results_dir, out_dir, method, joint4_comparison, formats, kind,
                                style, colours, labels)  # fmt: skip
    out.print(f"{len(drawn.files)} figure files written to {drawn.folder}", markup=False,
              highlight=False)  # fmt: skip
