"""Figures and tables for print: one colour per method everywhere, ``--style paper``,
siunitx and tabular-only LaTeX, ties, and the warning when inputs mix set-ups."""

from __future__ import annotations

import re
import shutil
import struct

import pandas as pd
import pytest
from conftest import one_error_line
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.text import Text
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.figures.palette import BUILTIN_COLOURS, MIN_DELTA_E, delta_e, palette
from torqueopt_cli.figures.style import MIN_PRINT_PT, ONE_COLUMN_IN, TWO_COLUMNS_IN

# Two scenarios × four methods, 10 steps each, with time series; in `tight` both QP
# backends turn infeasible (the scatter's "not shown" note has something to list).
CONFIG = """
name = "print"
[robot]
name = "puma560"
[simulation]
dt = 1e-2
duration = 0.1
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.30, duration = 10.0 }
[[scenarios]]
name = "tight"
trajectory = { kind = "line", length = 0.30, duration = 0.2 }
joint_limits = { mu = 1e6, eta = 0.01 }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "null_space"
[[methods]]
name = "qp:proxqp"
[[methods]]
name = "qp:daqp"
"""
METHODS = ["pseudoinverse", "null_space", "qp:proxqp", "qp:daqp"]

runner = CliRunner()


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("print")
    cfg = root / "print.toml"
    cfg.write_text(CONFIG, encoding="utf-8")
    out = root / "results"
    res = runner.invoke(app, ["run", str(cfg), "--out", str(out), "--force", "--quiet"])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture
def saved(monkeypatch):
    """Every Figure the commands save, in order (the real objects, after drawing)."""
    figures: list[Figure] = []
    original = Figure.savefig

    def record(self, *args, **kwargs):
        if not figures or figures[-1] is not self:
            figures.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", record)
    return figures


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def legend_colours(fig: Figure, title: str | None = None) -> dict[str, str]:
    """label → hex colour of the entries of the figure's legend (the one titled `title`)."""
    for legend in fig.legends:
        if title is None or legend.get_title().get_text() == title:
            return {
                t.get_text(): to_hex(h.get_color())
                for t, h in zip(legend.get_texts(), legend.legend_handles, strict=True)
            }
    raise AssertionError(f"no legend {title!r}")


def line_colours(fig: Figure) -> set[str]:
    return {to_hex(line.get_color()) for ax in fig.axes for line in ax.get_lines()}


def texts(fig: Figure) -> list[Text]:
    """Every visible, non-empty text of a figure (titles, labels, ticks, legends, notes)."""
    fig.canvas.draw()
    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


# --------------------------------------------------------------------------- colours


def test_plot_and_compare_plot_give_a_method_the_same_colour(results, tmp_path, saved):
    res = invoke("plot", results, "--out", tmp_path / "f", "--kind", "joints", "--format", "png")
    assert res.exit_code == 0, res.output
    res = invoke("compare", results, "--plot", tmp_path / "s.png", "-o", tmp_path / "t.md")
    assert res.exit_code == 0, res.output
    joints, scatter = saved[0], saved[-1]
    in_plot = {k: v for k, v in legend_colours(joints).items() if k in METHODS}
    in_scatter = legend_colours(scatter, "method")
    assert set(in_plot) == set(in_scatter) == set(METHODS)
    assert in_plot == in_scatter
    assert in_plot == {m: BUILTIN_COLOURS[m].lower() for m in METHODS}
    assert len(set(in_plot.values())) == len(METHODS)
    # The curves themselves are drawn in those colours (and in no other method colour).
    assert set(in_plot.values()) <= line_colours(joints)
    scattered = {to_hex(c) for coll in scatter.axes[0].collections for c in coll.get_facecolor()}
    assert scattered <= set(in_plot.values())


def test_colour_and_label_options_reach_both_commands(results, tmp_path, saved):
    opts = ["--color", "null_space=#1b9e77", "--method-label", "null_space=NS (7)"]
    res = invoke("plot", results, "--out", tmp_path / "f", "--kind", "torques", "--format",
                 "png", *opts)  # fmt: skip
    assert res.exit_code == 0, res.output
    res = invoke("compare", results, "--plot", tmp_path / "s.png", *opts)
    assert res.exit_code == 0, res.output
    assert "| NS (7) |" in res.stdout or "NS (7)" in res.stdout.splitlines()[2]
    for colours in (legend_colours(saved[0]), legend_colours(saved[-1], "method")):
        assert colours["NS (7)"] == "#1b9e77"
        assert "null_space" not in colours
        assert colours["pseudoinverse"] == BUILTIN_COLOURS["pseudoinverse"].lower()


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--color", "null_space=#zz"], ["--color", "not a colour"]),
        (["--color", "null_spce=red"], ["--color", "null_spce", "did you mean 'null_space'"]),
        (["--color", "null_space"], ["--color", "METHOD=VALUE"]),
        (["--method-label", "null_space=pseudoinverse"], ["--method-label", "both"]),
        (["--style", "poster"], ["--style", "poster", "paper"]),
    ],
)
def test_bad_figure_options(results, tmp_path, args, fragments):
    one_error_line(invoke("plot", results, "--out", tmp_path / "f", *args), *fragments)
    one_error_line(invoke("compare", results, "--plot", tmp_path / "s.png", *args), *fragments)


def test_plugins_get_free_colours_never_near_a_builtin():
    plugins = [f"plugin_{i}" for i in range(8)]
    first = palette([*BUILTIN_COLOURS, *plugins])
    again = palette([*reversed(plugins), "pseudoinverse"])
    assert {p: first.colour(p) for p in plugins} == {p: again.colour(p) for p in plugins}
    colours = list(first.colours.values())
    assert len(set(colours)) == len(colours)
    for i, a in enumerate(colours):
        for b in colours[i + 1 :]:
            assert delta_e(a, b) >= MIN_DELTA_E, (a, b)


# --------------------------------------------------------------------------- print style


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_paper_style_figures_are_print_sized(results, tmp_path, saved):
    out = tmp_path / "f"
    res = invoke("plot", results, "--out", out, "--style", "paper")
    assert res.exit_code == 0, res.output
    assert saved
    for fig in saved:
        width, height = fig.get_size_inches()
        assert width in (ONE_COLUMN_IN, TWO_COLUMNS_IN)
        assert height <= 9.0
        assert fig._suptitle is None  # no tool-style title
        small = [(t.get_text(), t.get_fontsize()) for t in texts(fig)
                 if t.get_fontsize() < MIN_PRINT_PT]  # fmt: skip
        assert not small, small
    # 300 dpi PNG at the figure's size; PDF pages of the same size, vector (no images).
    w, _ = png_size(out / "line_joints.png")
    assert w == round(TWO_COLUMNS_IN * 300)
    pdf = (out / "line_joints.pdf").read_bytes()
    box = re.search(rb"/MediaBox \[\s*0 0 ([\d.]+) ([\d.]+)", pdf)
    assert box and float(box.group(1)) == pytest.approx(TWO_COLUMNS_IN * 72)
    assert b"/Subtype /Image" not in pdf
    # Four methods' error panels in two rows of four (not four rows of two).
    errors = next(f for f in saved if any(ax.get_ylabel() == "ë [mm/s²]" for ax in f.axes))
    shown = [ax for ax in errors.axes if ax.get_visible()]
    assert len(shown) == 2 * len(METHODS)
    assert len({round(ax.get_position().y0, 3) for ax in shown}) == 2


def test_paper_style_scatter_is_one_column_with_its_note_inside(results, tmp_path, saved):
    target = tmp_path / "s.png"
    res = invoke("compare", results, "--plot", target, "--style", "paper", "-o", tmp_path / "t")
    assert res.exit_code == 0, res.output
    fig = saved[-1]
    assert tuple(fig.get_size_inches())[0] == ONE_COLUMN_IN
    assert png_size(target)[0] == round(ONE_COLUMN_IN * 300)
    assert all(t.get_fontsize() >= MIN_PRINT_PT for t in texts(fig))
    note = fig.axes[0]._left_title  # the note is the axes' left title
    assert "not shown" in note.get_text() and "infeasible" in note.get_text()
    box, page = note.get_window_extent(), fig.bbox
    assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1


# --------------------------------------------------------------------------- LaTeX


def body_rows(tex: str) -> list[str]:
    return [ln.strip() for ln in tex.splitlines()
            if ln.rstrip().endswith(r"\\") and "&" in ln and "tabular}[b]" not in ln]  # fmt: skip


def test_siunitx_columns(results):
    res = invoke("compare", results, "-f", "latex", "--siunitx", "--by", "method", "-s", "line")
    assert res.exit_code == 0, res.output
    tex = res.stdout
    assert r"\usepackage{booktabs, siunitx}" in tex
    spec = re.search(r"\\begin\{tabular\}\{(.*)\}\n", tex).group(1)
    assert spec.startswith("l") and spec.count("S[table-format=") == 6
    assert tex.count("{") == tex.count("}")
    for row in body_rows(tex)[1:]:
        cells = re.split(r"(?<!\\)&", row.removesuffix(r"\\"))
        for cell in cells[1:]:  # numbers bare (siunitx parses them), text braced
            cell = cell.strip().removeprefix(r"\bfseries ").strip()
            assert re.fullmatch(r"-?\d+(\.\d+)?(e-?\d+)?", cell) or cell.startswith("{"), cell
    assert "$" not in "".join(body_rows(tex))


def test_tabular_only(results):
    res = invoke("compare", results, "-f", "latex", "--tabular-only")
    assert res.exit_code == 0, res.output
    tex = res.stdout
    assert r"\begin{table}" not in tex and r"\caption" not in tex and r"\label" not in tex
    code = [ln for ln in tex.splitlines() if ln and not ln.startswith("%")]
    assert code[0].startswith(r"\begin{tabular}") and code[-1] == r"\end{tabular}"
    assert tex.count(r"\begin{tabular}{") == 2  # the table and the aggregates
    one_error_line(invoke("compare", results, "-f", "latex", "--tabular-only", "--caption", "x"),
                   "--caption", "tabular-only")  # fmt: skip
    one_error_line(invoke("compare", results, "--siunitx"), "--siunitx", "latex")


def test_text_with_newlines_stays_in_its_line_or_is_refused(results, tmp_path):
    """A newline ended a % comment of --tabular-only (the rest ran as LaTeX), broke
    Markdown's notes, and a blank line in a caption ended \\caption's paragraph: labels and
    captions with control characters are refused; a run's message (a plug-in's exception
    text) is written on one line."""
    frame = pd.read_csv(results / "summary.csv")
    copy = tmp_path / "edited"
    shutil.copytree(results, copy)
    frame.loc[0, "status"], frame.loc[0, "message"] = "error", "bad\n\\input{/etc/hostname}"
    frame.to_csv(copy / "summary.csv", index=False, float_format="%.17g")
    for fmt in ("latex", "markdown"):
        args = ["-f", fmt] + (["--tabular-only"] if fmt == "latex" else [])
        res = invoke("compare", copy, *args)
        assert res.exit_code == 0, res.output
        assert "bad" in res.stdout
        assert not any(ln.lstrip().startswith("\\input") for ln in res.stdout.splitlines())
    method = frame.loc[0, "method"]
    one_error_line(invoke("compare", results, "--method-label", f"{method}=a\nb"),
                   "--method-label", method, "one line", "'\\n'")  # fmt: skip
    one_error_line(invoke("compare", results, "-f", "latex", "--caption", "a\n\nb"),
                   "--caption", "one line", "'\\n'")  # fmt: skip


# --------------------------------------------------------------------------- ties


def edited(results, tmp_path, values: dict[tuple[str, str], dict[str, float]]):
    copy = tmp_path / "edited"
    shutil.copytree(results, copy)
    frame = pd.read_csv(copy / "summary.csv")
    for (scenario, method), cols in values.items():
        row = (frame.scenario == scenario) & (frame.method == method)
        for col, v in cols.items():
            frame.loc[row, col] = v
    frame.to_csv(copy / "summary.csv", index=False, float_format="%.17g")
    return copy


def bold_methods(text: str, metric_col: int) -> set[str]:
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "**" in ln]
    return {r.split("|")[1].strip() for r in rows if "**" in r.split("|")[metric_col]}


def test_ties_within_tolerance_and_below_the_floor_are_all_bold(results, tmp_path):
    copy = edited(results, tmp_path, {
        ("line", "pseudoinverse"): {"max_position_error_m": 1.000e-3,
                                    "max_acceleration_error_m_s2": 3.69e-15},
        ("line", "null_space"): {"max_position_error_m": 1.008e-3,
                                 "max_acceleration_error_m_s2": 4.14e-15},
        ("line", "qp:proxqp"): {"max_position_error_m": 1.2e-3,
                                "max_acceleration_error_m_s2": 2e-6},
        ("line", "qp:daqp"): {"max_position_error_m": 1.3e-3,
                              "max_acceleration_error_m_s2": 3e-6},
    })  # fmt: skip
    args = ["compare", copy, "--by", "method", "-s", "line",
            "-m", "max_position_error_m,max_acceleration_error_m_s2"]  # fmt: skip
    res = invoke(*args)
    assert res.exit_code == 0, res.output
    assert bold_methods(res.stdout, 2) == {"pseudoinverse", "null_space"}  # 0.8 % apart
    assert bold_methods(res.stdout, 3) == {"pseudoinverse", "null_space"}  # noise: equal
    strict = invoke(*args, "--tie-rtol", "0")
    assert bold_methods(strict.stdout, 2) == {"pseudoinverse"}
    assert bold_methods(strict.stdout, 3) == {"pseudoinverse", "null_space"}  # floor holds
    # Ratio of two noise values is 1, not 1.12; to a noise baseline it is not printed.
    base = invoke(*args, "--baseline", "pseudoinverse")
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:-1]]
            for r in base.stdout.splitlines() if r.startswith("| ") and "÷" not in r}  # fmt: skip
    assert rows["null_space"][3] == "1.00"
    assert rows["qp:proxqp"][3] == "—"
    one_error_line(invoke(*args, "--tie-rtol", "-1"), "--tie-rtol")


# --------------------------------------------------------------------------- inputs


def test_loop_column_is_selectable(results):
    res = invoke("compare", results, "--by", "method", "-s", "line", "-m", "loop,torque_cost")
    assert res.exit_code == 0, res.output
    header = next(ln for ln in res.stdout.splitlines() if ln.startswith("| method"))
    assert "| loop |" in header
    loops = [ln.split("|")[2].strip() for ln in res.stdout.splitlines()
             if ln.startswith("| ") and ln.split("|")[1].strip() in METHODS]  # fmt: skip
    assert set(loops) <= {"compiled", "hybrid", "python"} and loops
    one_error_line(invoke("compare", results, "-f", "csv", "-m", "loop"), "'loop'", "text")


def test_mixing_integrators_and_dt_warns_once(results, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(results, other)
    frame = pd.read_csv(other / "summary.csv")
    frame["scenario"] = frame["scenario"] + "_b"
    frame["dt_s"] = 5e-3
    frame.to_csv(other / "summary.csv", index=False, float_format="%.17g")
    cfg = (other / "config.toml").read_text(encoding="utf-8")
    (other / "config.toml").write_text(cfg.replace('"euler"', '"rk4"'), encoding="utf-8")
    res = invoke("compare", results, other)
    assert res.exit_code == 0, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("warning: results mix ")
    assert "integrators (euler vs rk4)" in lines[0] and "dt (0.01 s vs 0.005 s)" in lines[0]
    assert "robots" not in lines[0]
    assert invoke("compare", results).stderr == ""
