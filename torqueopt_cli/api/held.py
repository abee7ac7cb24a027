"""What a results object holds, for the API's calls that take one: `ResultsData`.

`api.results.Results` is this data with its calls (`compare`, `plot`); the modules those
calls go down to (`api.inputs`, `api.tables`, `api.figures`) know a results object by this
class, so that none of them imports `api.results` (one import direction inside the api).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from torqueopt_cli.exceptions import failed_count, inaccurate_count, violated_count


@dataclass(frozen=True, eq=False)  # DataFrames have no single truth value
class ResultsData:
    """The data of a `Results` (its attributes are documented there)."""

    summary: pd.DataFrame
    events: pd.DataFrame
    timeseries: Mapping[tuple[str, str], pd.DataFrame]
    metadata: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    @property
    def name(self) -> str:
        """The config's name (from the metadata; the folder's name when it has none)."""
        fallback = self.path.name if self.path is not None else "results"
        return str(self.metadata.get("config_name", fallback))

    @property
    def source(self) -> str:
        """How comparisons and errors name these results: the folder, or ``<name>``."""
        return str(self.path) if self.path is not None else f"<{self.name}>"

    @property
    def ok(self) -> bool:
        """Whether every run ended with status ``ok``."""
        return bool((self.summary["status"] == "ok").all())

    def __repr__(self) -> str:
        where = str(self.path) if self.path is not None else "in memory"
        counts = self.verdicts
        extra = "".join(f", {counts[k]} {k}" for k in ("violated", "inaccurate") if counts[k])
        return (f"Results({self.name!r}: {len(self.summary)} runs, {counts['ok']} ok, "
                f"{counts['failed']} failed{extra}, {where})")  # fmt: skip

    @property
    def verdicts(self) -> dict[str, int]:
        """How many runs are ``ok`` (the successes: within every enabled limit, accurate),
        ``violated`` and ``inaccurate`` (ran through, not successes) and ``failed`` (stopped)."""
        status = self.summary["status"]
        return {
            "ok": int((status == "ok").sum()),
            "violated": violated_count(status),
            "inaccurate": inaccurate_count(status),
            "failed": failed_count(status),
        }


__all__ = ["ResultsData"]
