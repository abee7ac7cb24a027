"""Figures for print (`figures/style.py`, `options.py`): one colour per method everywhere,
``--style paper``."""

from __future__ import annotations

import re

import pytest
from conftest import invoke, legend_colours, one_error_line, png_size
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.text import Text

from torqueopt_cli.figures.palette import BUILTIN_COLOURS
from torqueopt_cli.figures.style import MIN_PRINT_PT, ONE_COLUMN_IN, TWO_COLUMNS_IN

# Two scenarios × four methods, 10 steps each, with time series; in `tight` both QP
# backends turn infeasible (the scatter's "not shown" note has something to list).
METHODS = ["pseudoinverse", "null_space", "qp:proxqp", "qp:daqp"]


def line_colours(fig: Figure) -> set[str]:
    return {to_hex(line.get_color()) for ax in fig.axes for line in ax.get_lines()}


def texts(fig: Figure) -> list[Text]:
    """Every visible, non-empty text of a figure (titles, labels, ticks, legends, notes)."""
    fig.canvas.draw()
    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


# --------------------------------------------------------------------------- colours


def test_plot_and_compare_plot_give_a_method_the_same_colour(print_results, tmp_path, saved):
    res = invoke(
        "plot", print_results, "--out", tmp_path / "f", "--kind", "joints", "--format", "png"
    )
    assert res.exit_code == 0, res.output
    res = invoke("compare", print_results, "--plot", tmp_path / "s.png", "-o", tmp_path / "t.md")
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


def test_colour_and_label_options_reach_both_commands(print_results, tmp_path, saved):
    opts = ["--color", "null_space=#1b9e77", "--method-label", "null_space=NS (7)"]
    res = invoke("plot", print_results, "--out", tmp_path / "f", "--kind", "torques", "--format",
                 "png", *opts)  # fmt: skip
    assert res.exit_code == 0, res.output
    res = invoke("compare", print_results, "--plot", tmp_path / "s.png", *opts)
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
def test_bad_figure_options(print_results, tmp_path, args, fragments):
    one_error_line(invoke("plot", print_results, "--out", tmp_path / "f", *args), *fragments)
    one_error_line(
        invoke("compare", print_results, "--plot", tmp_path / "s.png", *args), *fragments
    )


# --------------------------------------------------------------------------- print style


def test_paper_style_figures_are_print_sized(print_results, tmp_path, saved):
    out = tmp_path / "f"
    res = invoke("plot", print_results, "--out", out, "--style", "paper")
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


def test_paper_style_scatter_is_one_column_with_its_note_inside(print_results, tmp_path, saved):
    target = tmp_path / "s.png"
    res = invoke(
        "compare", print_results, "--plot", target, "--style", "paper", "-o", tmp_path / "t"
    )
    assert res.exit_code == 0, res.output
    fig = saved[-1]
    assert tuple(fig.get_size_inches())[0] == ONE_COLUMN_IN
    assert png_size(target)[0] == round(ONE_COLUMN_IN * 300)
    assert all(t.get_fontsize() >= MIN_PRINT_PT for t in texts(fig))
    note = fig.axes[0]._left_title  # the note is the axes' left title
    assert "not shown" in note.get_text() and "infeasible" in note.get_text()
    box, page = note.get_window_extent(), fig.bbox
    assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1
