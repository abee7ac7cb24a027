"""Comparison tables as LaTeX: a booktabs ``table`` float, or only its tabulars (for
``\\input``), optionally with siunitx ``S`` columns.
"""

from __future__ import annotations

import math
import re

from torqueopt_cli.core.oneline import one_line
from torqueopt_cli.exceptions import CompareError
from torqueopt_cli.report.numbers import format_number
from torqueopt_cli.report.tables import Cell, Table

_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    # Printed as — ¡ ¿ in the default OT1 font encoding.
    "|": r"\textbar{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    # Unicode that pdflatex's default inputenc does not know, in the textcomp forms.
    "µ": r"\textmu{}",
    "²": r"\textsuperscript{2}",
    "·": r"\textperiodcentered{}",
    "÷": r"\textdiv{}",
    "−": r"\textminus{}",
    "×": r"\texttimes{}",
    "—": "---",
    "–": "--",
    "∫": r"$\int$",
    # The symbols of the messages (a violated run's limit, an infeasible step's bounds): a
    # dotted letter first (θ̈ is θ and U+0308), so that the longest form matches.
    "θ̈": r"$\ddot{\theta}$",
    "θ̇": r"$\dot{\theta}$",
    "τ": r"$\tau$",
    "θ": r"$\theta$",
    "ξ": r"$\xi$",
    "λ": r"$\lambda$",
    "μ": r"$\mu$",
    "η": r"$\eta$",
    "κ": r"$\kappa$",
    "σ": r"$\sigma$",
    "γ": r"$\gamma$",
    "ε": r"$\varepsilon$",
    "ϖ": r"$\varpi$",
    "±": r"$\pm$",
    "≤": r"$\leq$",
    "≥": r"$\geq$",
    "‖": r"$\|$",
    "∞": r"$\infty$",
    "→": r"$\to$",
    "√": r"$\surd$",
    "₁": r"\textsubscript{1}",
    "₂": r"\textsubscript{2}",
}
_SUPERSCRIPT_RUN = "[⁺⁻⁰¹²³⁴⁵⁶⁷⁸⁹]+"
_LATEX_RE = re.compile("|".join([_SUPERSCRIPT_RUN, *(re.escape(k) for k in _LATEX_SPECIAL)]))
_FROM_SUPERSCRIPT = str.maketrans("⁺⁻⁰¹²³⁴⁵⁶⁷⁸⁹", "+-0123456789")


def _latex_sub(match: re.Match[str]) -> str:
    text = match.group(0)
    if text in _LATEX_SPECIAL:
        return _LATEX_SPECIAL[text]
    ascii_text = text.translate(_FROM_SUPERSCRIPT).replace("-", r"\textminus{}")
    return f"\\textsuperscript{{{ascii_text}}}"


def latex_escape(text: str) -> str:
    r"""Escape LaTeX specials (\ & % $ # _ { } ~ ^ | < >), map the Unicode used in units,
    and make the text one line (a blank line would end a paragraph: ``\caption`` refuses it)."""
    return _LATEX_RE.sub(_latex_sub, one_line(text))


def _si_number(value: float) -> str:
    """A number as siunitx parses it in an ``S`` column: ``0.00790``, ``4.95e-11``."""
    text = format_number(value, "markdown")
    if "×10" in text:
        mantissa, exponent = text.split("×10")
        text = f"{mantissa}e{exponent.translate(_FROM_SUPERSCRIPT)}"
    return text


def _table_format(texts: list[str]) -> str:
    """siunitx ``table-format`` reserving room for every number of a column, e.g. ``-1.3e-2``."""
    ints = decimals = exp_digits = 0
    sign = exp_sign = False
    for text in texts:
        sign |= text.startswith("-")
        mantissa, _, exponent = text.lstrip("-").partition("e")
        whole, _, frac = mantissa.partition(".")
        ints, decimals = max(ints, len(whole)), max(decimals, len(frac))
        if exponent:
            exp_sign |= exponent.startswith("-")
            exp_digits = max(exp_digits, len(exponent.lstrip("-")))
    fmt = ("-" if sign else "") + f"{max(ints, 1)}.{decimals}"
    if exp_digits:
        fmt += "e" + ("-" if exp_sign else "") + str(exp_digits)
    return fmt


def _latex_cell(cell: Cell, s_column: bool = False) -> str:
    """A body cell; in a siunitx ``S`` column numbers are bare and text is braced."""
    if cell.note and cell.value is not None:  # a number and a word: text, not an S number
        body = format_number(cell.value, "latex")
        text = f"${body}$ ({latex_escape(cell.note)})" if body != "---" else body
        return f"{{{text}}}" if s_column else text
    if cell.value is not None and s_column and math.isfinite(cell.value):
        number = _si_number(cell.value)
        return f"\\bfseries {number}" if cell.bold else number  # \bfseries: robust since 2020
    if cell.value is not None:
        body = format_number(cell.value, "latex")
        if body == "---":
            text = body
        else:
            text = f"$\\mathbf{{{body}}}$" if cell.bold else f"${body}$"
    else:
        text = latex_escape(cell.text or "")
        if cell.bold:
            text = f"\\textbf{{{text}}}"
    if cell.span > 1:
        return f"\\multicolumn{{{cell.span}}}{{c}}{{{text}}}"
    return f"{{{text}}}" if s_column else text  # braced: siunitx leaves it as text


def _latex_header(text: str) -> str:
    """A header cell; lines split at ``\\n`` are stacked in a nested tabular."""
    lines = [latex_escape(line) for line in text.split("\n")]
    if len(lines) == 1:
        return lines[0]
    body = r" \\ ".join("{" + line + "}" for line in lines)  # braces: a line may start with [
    return f"\\begin{{tabular}}[b]{{@{{}}c@{{}}}}{body}\\end{{tabular}}"


def _s_columns(table: Table) -> list[str | None]:
    """Per column: its siunitx ``table-format`` if it holds numbers, else None."""
    formats: list[str | None] = []
    for c in range(len(table.header)):
        texts, col_of = [], {}
        for row in table.rows:
            col = 0
            for cell in row:
                col_of[id(cell)] = col
                col += cell.span
            texts += [
                _si_number(cell.value)
                for cell in row
                if col_of[id(cell)] == c and cell.span == 1 and not cell.note
                and cell.value is not None and math.isfinite(cell.value)
            ]  # fmt: skip
        formats.append(_table_format(texts) if texts and c > 0 else None)
    return formats


def _latex_tabular(table: Table, siunitx: bool = False) -> list[str]:
    s_formats = _s_columns(table) if siunitx else [None] * len(table.header)
    align = "".join(
        f"S[table-format={f}]" if f is not None else a
        for a, f in zip(table.align, s_formats, strict=True)
    )
    lines = [f"  \\begin{{tabular}}{{{align}}}", "    \\toprule"]
    if table.groups:
        parts, rules, col = [], [], 1
        for text, width in table.groups:
            if text:
                parts.append(f"\\multicolumn{{{width}}}{{c}}{{{latex_escape(text)}}}")
                rules.append(f"\\cmidrule(lr){{{col}-{col + width - 1}}}")
            else:
                parts += [""] * width
            col += width
        lines.append("    " + " & ".join(parts) + r" \\")
        lines.append("    " + " ".join(rules))
    heads = [
        f"{{{_latex_header(h)}}}" if f is not None else _latex_header(h)
        for h, f in zip(table.header, s_formats, strict=True)
    ]
    lines.append("    " + " & ".join(heads) + r" \\")
    lines.append("    \\midrule")
    for row in table.rows:
        cells, col = [], 0
        for c in row:
            cells.append(_latex_cell(c, c.span == 1 and s_formats[col] is not None))
            col += c.span
        lines.append("    " + " & ".join(cells) + r" \\")
    lines.append("    \\bottomrule")
    lines.append("  \\end{tabular}")
    return lines


_LABEL_RE = re.compile(r"^[A-Za-z0-9:._\-/+]+$")


def render_latex(
    tables: list[Table],
    caption: str | None = None,
    label: str | None = None,
    siunitx: bool = False,
    tabular_only: bool = False,
) -> str:
    r"""A ``table`` float (booktabs) with every tabular of `tables`, notes in small print.

    Args:
        tables: The main table first; its title is the default caption.
        caption: Caption text (escaped here).
        label: ``\label`` key (letters, digits and ``:._-/+``).
        siunitx: Numeric columns as siunitx ``S`` columns, aligned on the decimal marker
            (``table-format`` sized from the column's numbers; bold best values as
            ``\bfseries`` before the number).
        tabular_only: Only the tabulars (for ``\input`` inside the document's own float):
            no ``table`` environment, caption or label; the notes as ``%`` comments.

    Raises:
        CompareError: A label with characters LaTeX would misread, or a caption or
            label with `tabular_only`.
    """
    if label is not None and not _LABEL_RE.match(label):
        raise CompareError("--label", f"{label!r} may only use letters, digits and :._-/+")
    if tabular_only and (caption is not None or label is not None):
        which = "--caption" if caption is not None else "--label"
        raise CompareError(which, "a tabular-only table has none (the document's float does)")
    needs = "booktabs" + (", siunitx" if siunitx else "")
    head = [f"% torqueopt compare; needs \\usepackage{{{needs}}}"]
    if siunitx:
        head.append(
            "% bold in S columns: \\sisetup{detect-weight} (siunitx 2) or "
            "\\sisetup{text-series-to-math, propagate-math-font} (siunitx 3)"
        )
    notes: list[str] = []
    body: list[str] = []
    for i, table in enumerate(tables):
        if i:
            body += ["", r"  \par\medskip" if tabular_only else r"  \medskip"]
        body += _latex_tabular(table, siunitx)
        notes += table.notes
    if tabular_only:
        lines = head + [line[2:] for line in body]  # no float: no indent
        lines += [f"% {one_line(n)}" for n in notes]  # a comment: one line, no escapes
        return "\n".join(lines) + "\n"
    lines = head + [
        r"\begin{table}[htbp]",
        r"  \centering",
        f"  \\caption{{{latex_escape(caption or tables[0].title)}}}",
    ]
    if label:
        lines.append(f"  \\label{{{label}}}")
    lines += body
    if notes:
        lines += ["", r"  \smallskip", r"  \begin{minipage}{\linewidth}\footnotesize"]
        lines += [f"  {latex_escape(n)}" for n in notes]
        lines.append(r"  \end{minipage}")
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"
