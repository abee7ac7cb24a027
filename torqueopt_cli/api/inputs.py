"""The inputs of a comparison or a figure: results objects and results folders, gathered.

`gather` reads each input once (a folder of results folders stands for each of them) into
one summary with its sources' metadata, setups and configured colours and labels;
`mixed_warnings` says what the inputs mix (machines, versions, robots, dt, integrators),
which the API warns of (`warn_mixed`) and the CLI prints as ``warning:`` lines.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from torqueopt_cli.api import args
from torqueopt_cli.api.held import ResultsData
from torqueopt_cli.report.gather import (
    combine,
    read_config_toml,
    setup_of,
    setup_warning,
    version_warning,
)
from torqueopt_cli.report.method_looks import configured as configured_looks
from torqueopt_cli.report.method_looks import read_configured
from torqueopt_cli.store.folder import expand_results
from torqueopt_cli.store.outdir import check_output_file
from torqueopt_cli.store.provenance import machine_warning, of_metadata
from torqueopt_cli.store.readers import read_summary


def gather(results: tuple[ResultsData | str | Path, ...]):
    """(combined summary, metadata by source, configured colours and labels, summary by
    source, setup by source: `report.gather.setup_of`) of inputs.

    Raises:
        ResultsError: A malformed results folder, or a run present twice.
    """
    summaries, metas, setups = [], [], []
    colours: dict[str, str] = {}
    labels: dict[str, str] = {}
    for item in results:
        if isinstance(item, ResultsData):
            summaries.append((item.source, item.summary))
            metas.append((item.source, item.metadata))
            setups.append((item.source, setup_of(item.summary, item.metadata, item.config)))
            more = configured_looks(item.config)
        else:
            paths = expand_results([args.path(item, "results")])
            for path in paths:
                frame, meta = read_summary(path)
                summaries.append((str(path), frame))
                metas.append((str(path), meta))
                folder = path if path.is_dir() else path.parent
                setups.append((str(path), setup_of(frame, meta, read_config_toml(folder))))
            more = read_configured(paths)
        colours, labels = {**more[0], **colours}, {**more[1], **labels}
    return combine(summaries), metas, (colours, labels), summaries, setups


def mixed_warnings(metas, summaries, setups) -> tuple[list[tuple[str, Any]], list[str]]:
    """(the machines by source, a line for each thing the inputs mix: machines, versions,
    robots, dt, integrators)."""
    machines = [(src, of_metadata(meta, f)) for (src, meta), (_, f) in zip(metas, summaries,
                                                                        strict=True)]  # fmt: skip
    found = (machine_warning(machines), version_warning(metas), setup_warning(setups))
    return machines, [warning for warning in found if warning]


def warn_mixed(metas, summaries, setups, stacklevel: int = 3) -> list[tuple[str, Any]]:
    """A `UserWarning` for each thing the inputs mix (machines, versions, robots, dt,
    integrators: the CLI's ``warning:`` lines); returns the machines by source."""
    machines, lines = mixed_warnings(metas, summaries, setups)
    for warning in lines:
        warnings.warn(warning, UserWarning, stacklevel=stacklevel)
    return machines


def read_files(results: Path) -> list[Path]:
    """The files a comparison reads of one results directory (or summary file)."""
    folder = results if results.is_dir() else results.parent
    return [folder / "summary.csv", folder / "metadata.json", folder / "config.toml", results]


def check_outputs(paths: Iterable[Path], targets: Iterable[Path | None], what: str) -> None:
    """Refuse output files that are files of the results read (before reading anything).

    Args:
        paths: The results directories (or summary files) read (`expand_results`).
        targets: The files to write (None: not written).
        what: How the error names a file read (``a file of the results being compared``).

    Raises:
        ResultsError: A target is a file read, or cannot be written (`check_output_file`).
    """
    avoid = {f: what for p in paths for f in read_files(p)}
    for target in targets:
        if target is not None:
            check_output_file(target, avoid)


__all__ = ["check_outputs", "gather", "mixed_warnings", "read_files", "warn_mixed"]
