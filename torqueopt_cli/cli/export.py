"""`torqueopt export-qps`: the per-step QPs of runs as a qpbenchmark test set."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from torqueopt_cli.cli.common import app, guarded
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import err


def _config_of(source: Path):
    """A config file, or a results directory's resolved ``config.toml`` (the same runs)."""
    from torqueopt_cli.core.config import load_config
    from torqueopt_cli.exceptions import ConfigError

    if source.is_dir():
        path = source / "config.toml"
        if not path.is_file():
            raise ConfigError(str(source), "a results directory must hold config.toml")
        return load_config(path)
    return load_config(source)


def _not_over_sources(out_dir: Path, sources: list[Path]) -> None:
    """Refuse an --out that is one of the inputs or holds one (--force would replace the
    results being exported, their summary and time series, by the test set).

    Raises:
        ResultsError: `out_dir` is, or contains, a source.
    """
    from torqueopt_cli.exceptions import ResultsError

    out = out_dir.resolve()
    for source in sources:
        src = source.resolve()
        if src == out or out in src.parents:
            raise ResultsError(str(out_dir), f"holds the input {source}; choose another --out")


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
    import hashlib

    from torqueopt_cli.exceptions import ConfigError
    from torqueopt_cli.runner.export_qps import (
        TEST_SET_MODULE,
        export_metadata,
        export_plan,
        write_export,
    )
    from torqueopt_cli.runner.plan import make_plan, resolved_config
    from torqueopt_cli.store.outdir import check_target, staging_dir

    plans = [make_plan(_config_of(s)) for s in sources]  # every input checked first
    seen: dict[str, str] = {}
    for plan in plans:
        for sc in plan.loaded.scenarios:
            if sc.name in seen:
                raise ConfigError(f"{plan.loaded.where}: scenarios ({sc.name})",
                                  f"the scenario name is also in {seen[sc.name]}: problem "
                                  "names would clash; rename one")  # fmt: skip
            seen[sc.name] = plan.loaded.where
    _not_over_sources(out_dir, sources)
    check_target(out_dir, force)
    exported, runs, configs, labels = [], [], [], []
    for plan in plans:
        items, done = export_plan(plan, every, method)
        exported += items
        runs += done
        configs.append(resolved_config(plan))
        labels += sorted({r["method"] for r in done})
    digest = hashlib.sha256(repr([p.loaded.digest() for p in plans]).encode()).hexdigest()
    config = configs[0] if len(configs) == 1 else {"configs": configs}
    meta = export_metadata(digest, every, ", ".join(dict.fromkeys(labels)), len(exported))
    with staging_dir(out_dir, force, kind="export") as stage:
        write_export(stage, exported, runs, config, meta)
    if quiet:
        return
    for r in runs:
        note = f" ({r['status']}: {r['message']})" if r["status"] != "ok" or r["message"] else ""
        err.print(f"{r['scenario']}: {r['exported']} problems along {r['method']}, "
                  f"{r['steps']} steps{note}", markup=False, highlight=False)  # fmt: skip
    err.print(f"{len(exported)} problems written to {out_dir}; run them with: qpbenchmark "
              f"--results-path RESULTS.csv {out_dir / TEST_SET_MODULE} run --author NAME",
              markup=False, highlight=False, soft_wrap=True)  # fmt: skip
