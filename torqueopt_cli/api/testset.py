"""The per-step QPs of runs written as a qpbenchmark test set (``torqueopt export-qps``):
`export_qps` checks every input, runs each config's QP method and writes the set."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torqueopt_cli.core.loading import load_config
from torqueopt_cli.exceptions import ConfigError, ResultsError
from torqueopt_cli.runner.export_qps import (
    TEST_SET_MODULE,
    export_metadata,
    export_plan,
    write_export,
)
from torqueopt_cli.runner.plan import make_plan, resolved_config
from torqueopt_cli.store.outdir import check_target, staging_dir


@dataclass(frozen=True)
class Exported:
    """What `export_qps` wrote.

    Attributes:
        runs: One entry per run exported (scenario, method, exported, steps, status,
            message).
        problems: The number of problems written.
        module: The test-set module qpbenchmark runs (in the output folder).
    """

    runs: list[dict[str, Any]]
    problems: int
    module: Path


def _config_of(source: Path):
    """A config file, or a results directory's resolved ``config.toml`` (the same runs)."""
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
    out = out_dir.resolve()
    for source in sources:
        src = source.resolve()
        if src == out or out in src.parents:
            raise ResultsError(str(out_dir), f"holds the input {source}; choose another --out")


def export_qps(
    sources: list[Path], out_dir: Path, every: int, method: str | None, force: bool
) -> Exported:
    """Write the step QPs of runs as qpsolvers Problem files with reference solutions and
    a test-set module qpbenchmark runs.

    Args:
        sources: Config files or results directories (their ``config.toml``).
        out_dir: The test-set folder (``--out``).
        every: Keep steps 0, K, 2K, … (``--every``).
        method: The QP method whose closed loop gives the states (``--method``; None: the
            config's first ``qp:`` row, else ``qp:proxqp``).
        force: Replace `out_dir` if torqueopt wrote it (``--force``).

    Raises:
        ConfigError: An invalid input, or a scenario name in two inputs.
        ResultsError: `out_dir` holds an input or may not be written.
    """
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
    return Exported(runs, len(exported), out_dir / TEST_SET_MODULE)


__all__ = ["Exported", "export_qps"]
