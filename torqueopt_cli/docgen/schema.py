"""The generated tables of docs/results.md: the results schema from its declarations.

Each table sits between ``<!-- schema:NAME -->`` and ``<!-- /schema:NAME -->`` in the
document; `check` says which differs from what the declarations give (a test runs it),
and ``python -m torqueopt_cli.docgen.schema docs/results.md`` rewrites them.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from torqueopt_cli.store import columns
from torqueopt_cli.store.schema import METADATA_FIELDS, READABLE_SCHEMA_VERSIONS, SCHEMA_VERSION
from torqueopt_cli.store.timeseries import TIMESERIES_FORMATS

_JSON_NAMES = {int: "integer", str: "string", dict: "object", type(None): "null"}


def metadata_markdown() -> str:
    """The table of ``metadata.json``'s fields (`schema.METADATA_FIELDS`)."""
    rows = ["| field | JSON type | meaning |", "| --- | --- | --- |"]
    for name, (types, meaning) in METADATA_FIELDS.items():
        shown = " or ".join(_JSON_NAMES[t] for t in types)
        rows.append(f"| `{name}` | {shown} | {meaning} |")
    return "\n".join(rows) + "\n"


def versions_markdown() -> str:
    """One line: the version written and the versions read."""
    formats = " or ".join(f"`.{f}`" for f in TIMESERIES_FORMATS)
    return (
        f"This torqueopt writes schema version **{SCHEMA_VERSION}** and reads versions "
        f"{', '.join(map(str, READABLE_SCHEMA_VERSIONS))} (time series as {formats}).\n"
    )


#: Every generated block: name → its text.
def blocks() -> dict[str, str]:
    return {
        "versions": versions_markdown(),
        "summary": columns.columns_markdown(columns.SUMMARY),
        "events": columns.columns_markdown(columns.EVENTS),
        "timeseries": columns.columns_markdown(columns.TIMESERIES),
        "metadata": metadata_markdown(),
    }


def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- schema:{name} -->\n)(.*?)(<!-- /schema:{name} -->)", re.S)


def check(text: str) -> list[str]:
    """Names of the blocks of `text` that are missing or differ from `blocks`."""
    stale = []
    for name, body in blocks().items():
        found = _pattern(name).search(text)
        if found is None or found.group(2) != body:
            stale.append(name)
    return stale


def rewrite(text: str) -> str:
    """`text` with every block replaced by its generated form (missing blocks stay missing)."""
    for name, body in blocks().items():
        text = _pattern(name).sub(lambda m, body=body: m.group(1) + body + m.group(3), text)
    return text


if __name__ == "__main__":  # pragma: no cover - a maintainer's tool
    path = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results.md")
    path.write_text(rewrite(path.read_text(encoding="utf-8")), encoding="utf-8")
