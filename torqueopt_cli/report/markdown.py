"""A comparison table as GitHub-flavoured Markdown."""

from __future__ import annotations

import re

from torqueopt_cli.core.oneline import one_line
from torqueopt_cli.report.numbers import format_number
from torqueopt_cli.report.tables import Cell, Table

_MD_SPECIAL = re.compile(r"([\\`*|<>])")
_MD_UNDERSCORE = re.compile(r"(?<![A-Za-z0-9])_|_(?![A-Za-z0-9])")


def markdown_escape(text: str) -> str:
    """Escape what would break a GitHub Markdown table cell or start emphasis (and make
    it one line)."""
    text = _MD_SPECIAL.sub(r"\\\1", one_line(text))
    return _MD_UNDERSCORE.sub(r"\\_", text)


def _md_cell(cell: Cell) -> str:
    text = (
        format_number(cell.value, "markdown")
        if cell.value is not None
        else markdown_escape(cell.text or "")
    )
    if cell.note:
        text = f"{text} ({markdown_escape(cell.note)})"
    return f"**{text}**" if cell.bold and text else text


def render_markdown(table: Table, caption: str | None = None) -> str:
    """GitHub-flavoured Markdown: a title line, the table, then its notes."""
    header = list(table.header)
    if table.groups and table.corner:
        header[0] = table.corner
    lines = [f"*{markdown_escape(caption or table.title)}*", ""]
    lines.append("| " + " | ".join(markdown_escape(h.replace("\n", " ")) for h in header) + " |")
    lines.append("|" + "|".join(":---" if a == "l" else "---:" for a in table.align) + "|")
    for row in table.rows:
        cells = []
        for cell in row:  # no column spans in Markdown: the text, then dashes
            cells += [_md_cell(cell)] + ["—"] * (cell.span - 1)
        lines.append("| " + " | ".join(cells) + " |")
    if table.notes:
        lines.append("")
        lines.append(" ".join(markdown_escape(n) for n in table.notes))
    return "\n".join(lines) + "\n"
