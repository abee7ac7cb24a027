"""Text that must stay on one line: method labels, captions, and the notes and comments
of the tables they go into.

A newline in a label ended a LaTeX ``%`` comment of ``compare --tabular-only`` (the rest
of the label was read as LaTeX) and broke a Markdown table; a blank line in a caption is
a paragraph end, which ``\\caption`` refuses.
"""

from __future__ import annotations

import re

#: C0 and C1 control characters (newline, tab, …), DEL, and Unicode's line and paragraph
#: separators.
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def control_character(text: str) -> str | None:
    """The first control character of `text` (as repr: ``'\\n'``), or None."""
    found = _CONTROL.search(text)
    return None if found is None else repr(found.group())


def one_line(text: str) -> str:
    """`text` with each control character replaced by a space."""
    return _CONTROL.sub(" ", text)


def check_one_line(text: str) -> str:
    """`text`, checked to hold no control character (a pydantic validator's form).

    Raises:
        ValueError: A control character, named.
    """
    found = control_character(text)
    if found:
        raise ValueError(f"must be one line of text, without control characters (holds {found})")
    return text


__all__ = ["check_one_line", "control_character", "one_line"]
