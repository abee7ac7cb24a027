"""A method's colour and label (`report/method_looks.py`) set in the config (``color``,
``display_label``): written in the results' config.toml, the same in `plot`, `compare --plot`
and the sweep figure (built-in, plug-in and config-coloured methods alike), overridden by the
command line; and the sweep figure in the print style."""

from __future__ import annotations

import re
import tomllib

import pytest
from conftest import LOOKS_BASE, invoke, legend_colours, one_error_line, png_size
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.text import Text

from torqueopt_cli import api
from torqueopt_cli.core.config import PRESENTATION_FIELDS
from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.figures.palette import BUILTIN_COLOURS, palette
from torqueopt_cli.figures.style import MIN_PRINT_PT, TWO_COLUMNS_IN
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse

METHODS = """
[[methods]]
name = "pseudoinverse"
color = "tab:green"
display_label = "IWP (Nedungadi)"
[[methods]]
name = "qp:proxqp"
[[methods]]
name = "looks_plugin"
"""
SWEEP = """
[sweep.grid]
"joint_limits.mu" = [2, 200]
"""
#: Legend text → colour every figure must give (config, built-in, plug-in's free colour).
EXPECTED = {
    "IWP (Nedungadi)": to_hex("tab:green"),
    "qp:proxqp": BUILTIN_COLOURS["qp:proxqp"].lower(),
    "looks_plugin": palette(["pseudoinverse", "qp:proxqp", "looks_plugin"],
                            {"pseudoinverse": "tab:green"}).colour("looks_plugin"),
}  # fmt: skip


class LooksPlugin(InertiaWeightedPseudoinverse):
    """A plug-in method (registered at runtime, as a notebook would)."""

    name = "looks_plugin"
    description = "the pseudoinverse as a plug-in"


@pytest.fixture(scope="module")
def plugin():
    api.register_method(LooksPlugin, replace=True)
    yield
    api.unregister_method("looks_plugin")


@pytest.fixture(scope="module")
def outputs(tmp_path_factory, plugin):
    """A run and a sweep (in this process: the plug-in is registered here only)."""
    root = tmp_path_factory.mktemp("looks")
    (root / "looks.toml").write_text(LOOKS_BASE + METHODS, encoding="utf-8")
    (root / "sweep.toml").write_text(LOOKS_BASE + METHODS + SWEEP, encoding="utf-8")
    res = invoke("run", root / "looks.toml", "--out", root / "run", "-q")
    assert res.exit_code == 0, res.output
    res = invoke("sweep", root / "sweep.toml", "--out", root / "sweep", "-j", "1", "-q")
    assert res.exit_code == 0, res.output
    return root


def bar_colours(fig: Figure) -> dict[str, str]:
    """Method label → colour of the sweep figure's success-rate bars (one per tick row)."""
    ax = fig.axes[0]
    rows = {round(t.get_position()[1]): t.get_text() for t in ax.get_yticklabels()}
    return {rows[round(p.get_y() + p.get_height() / 2)]: to_hex(p.get_facecolor())
            for p in ax.patches}  # fmt: skip


def test_config_colours_and_labels_are_written_with_the_results(outputs):
    written = tomllib.loads((outputs / "run" / "config.toml").read_text(encoding="utf-8"))
    entry = written["methods"][0]
    assert (entry["color"], entry["display_label"]) == ("tab:green", "IWP (Nedungadi)")
    assert "color" not in written["methods"][1]
    # How a row is shown is no part of what it runs: the config's hash ignores it.
    raw = tomllib.loads((outputs / "looks.toml").read_text(encoding="utf-8"))
    bare = {**raw, "methods": [{k: v for k, v in m.items() if k not in PRESENTATION_FIELDS}
                               for m in raw["methods"]]}  # fmt: skip
    assert parse_config(raw, "a").digest() == parse_config(bare, "b").digest()
    recoloured = {**raw, "methods": [{**raw["methods"][0], "color": "red"}, *raw["methods"][1:]]}
    assert parse_config(recoloured, "c").digest() == parse_config(raw, "a").digest()


def test_plot_compare_and_sweep_figures_agree_on_every_method(outputs, tmp_path, saved):
    res = invoke("plot", outputs / "run", "--out", tmp_path / "f", "--kind", "joints",
                 "--format", "png")  # fmt: skip
    assert res.exit_code == 0, res.output
    res = invoke("compare", outputs / "run", "--plot", tmp_path / "s.png", "-o", tmp_path / "t")
    assert res.exit_code == 0, res.output
    assert "IWP (Nedungadi)" in (tmp_path / "t").read_text(encoding="utf-8")  # tables too
    res = invoke("sweep-report", outputs / "sweep", "--plot", tmp_path / "w.png")
    assert res.exit_code == 0, res.output
    res = invoke("sweep-report", outputs / "sweep", "--by", "joint_limits.mu", "--plot",
                 tmp_path / "wb.png")  # fmt: skip
    assert res.exit_code == 0, res.output
    joints, scatter, bars, lines = saved
    in_plot = {k: v for k, v in legend_colours(joints).items() if k in EXPECTED}
    assert in_plot == EXPECTED
    assert legend_colours(scatter, "method") == EXPECTED
    assert bar_colours(bars) == EXPECTED
    assert legend_colours(lines) == EXPECTED
    # The curves, markers and bars are drawn in those colours.
    curves = {to_hex(line.get_color()) for ax in joints.axes for line in ax.get_lines()}
    assert set(EXPECTED.values()) <= curves
    dots = {to_hex(c) for coll in bars.axes[1].collections for c in coll.get_facecolor()}
    assert dots <= set(EXPECTED.values())


def test_the_command_line_overrides_the_config(outputs, tmp_path, saved):
    opts = ["--color", "pseudoinverse=black", "--method-label", "pseudoinverse=IWP"]
    res = invoke("plot", outputs / "run", "--out", tmp_path / "f", "--kind", "torques",
                 "--format", "png", *opts)  # fmt: skip
    assert res.exit_code == 0, res.output
    res = invoke("sweep-report", outputs / "sweep", "--plot", tmp_path / "w.svg", *opts)
    assert res.exit_code == 0, res.output
    for colours in (legend_colours(saved[0]), bar_colours(saved[-1])):
        assert colours["IWP"] == "#000000"
        assert "IWP (Nedungadi)" not in colours
        assert colours["qp:proxqp"] == EXPECTED["qp:proxqp"]


def test_a_hand_edited_colour_in_the_results_is_left_out(outputs, tmp_path, saved):
    """A results' config.toml edited to a colour matplotlib cannot draw: the figures use
    the method's default colour (was: 'internal error: ValueError: Invalid RGBA')."""
    import shutil

    edited = tmp_path / "run"
    shutil.copytree(outputs / "run", edited)
    toml = edited / "config.toml"
    text = toml.read_text(encoding="utf-8")
    assert 'color = "tab:green"' in text
    toml.write_text(text.replace('color = "tab:green"', 'color = "bogus"'), encoding="utf-8")
    res = invoke("compare", edited, "--plot", tmp_path / "s.png", "-o", tmp_path / "t")
    assert res.exit_code == 0, res.output
    res = invoke("plot", edited, "--out", tmp_path / "f", "--kind", "joints", "--format", "png")
    assert res.exit_code == 0, res.output
    scatter, joints = saved
    for colours in (legend_colours(scatter, "method"), legend_colours(joints)):
        assert colours["IWP (Nedungadi)"] == BUILTIN_COLOURS["pseudoinverse"].lower()


def test_bad_sweep_plot_options(outputs, tmp_path):
    sweep = outputs / "sweep"
    one_error_line(invoke("sweep-report", sweep, "--plot", tmp_path / "w.jpg2"), "--plot",
                   "w.jpg2", "'.jpg2'")  # fmt: skip
    csv = invoke("sweep-report", sweep, "--plot", sweep / "f.svg", "--csv", sweep / "summary.csv")
    one_error_line(csv, "summary.csv", "a file of the sweep's results")
    one_error_line(invoke("sweep-report", sweep, "--plot", tmp_path / "w.png", "--color",
                          "pseudoinvers=red"), "--color", "did you mean")  # fmt: skip
    assert not (tmp_path / "w.png").exists()


@pytest.mark.parametrize("by", [[], ["--by", "joint_limits.mu"], ["--by", "scenario"]])
def test_paper_style_sweep_figure_is_print_sized(outputs, tmp_path, saved, by):
    for suffix in ("png", "pdf"):
        target = tmp_path / f"w.{suffix}"
        res = invoke("sweep-report", outputs / "sweep", *by, "--plot", target, "--style",
                     "paper")  # fmt: skip
        assert res.exit_code == 0, res.output
    fig = saved[-1]
    width, height = fig.get_size_inches()
    assert width == TWO_COLUMNS_IN and height <= 9.0
    assert fig._suptitle is None  # no tool-style title
    fig.canvas.draw()
    shown = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]
    small = [(t.get_text(), t.get_fontsize()) for t in shown if t.get_fontsize() < MIN_PRINT_PT]
    assert not small, small
    # Everything drawn is inside the figure (no label cut at its edges) [in].
    drawn = fig.get_tightbbox(fig.canvas.get_renderer())
    assert drawn.x0 >= -0.01 and drawn.x1 <= width + 0.01, drawn
    assert drawn.y0 >= -0.01 and drawn.y1 <= height + 0.01, drawn
    assert png_size(tmp_path / "w.png")[0] == round(TWO_COLUMNS_IN * 300)
    pdf = (tmp_path / "w.pdf").read_bytes()
    box = re.search(rb"/MediaBox \[\s*0 0 ([\d.]+) ([\d.]+)", pdf)
    assert box and float(box.group(1)) == pytest.approx(TWO_COLUMNS_IN * 72)
    assert b"/Subtype /Image" not in pdf


def test_the_api_draws_what_the_commands_draw(outputs, tmp_path, saved):
    """`api.plot` (in memory and from a folder) and `api.compare_figure` colour and label
    every method as `plot` and `compare --plot` do."""
    in_memory = api.run(outputs / "looks.toml")
    assert in_memory.path is None
    api.plot(in_memory, tmp_path / "m", kinds=["joints"], formats=("png",))
    api.plot(outputs / "run", tmp_path / "d", kinds=["joints"], formats=("png",))
    fig = api.compare_figure(in_memory, path=tmp_path / "s.svg")
    for joints in saved[:2]:
        assert {k: v for k, v in legend_colours(joints).items() if k in EXPECTED} == EXPECTED
    assert saved[-1] is fig and legend_colours(fig, "method") == EXPECTED
    with pytest.raises(ResultsError, match="need a folder"):
        api.plot(in_memory)


def tick_labels_overlap(fig: Figure) -> list[tuple[str, str]]:
    """Pairs of shown tick labels of one axis whose boxes overlap (after drawing)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    pairs = []
    for ax in fig.axes:
        for axis, k in ((ax.xaxis, 0), (ax.yaxis, 1)):
            lo, hi = sorted(axis.get_view_interval())
            labels = [*axis.get_majorticklabels(), *axis.get_minorticklabels()]
            shown = [t for t in labels if t.get_visible() and t.get_text()
                     and lo <= t.get_position()[k] <= hi]  # fmt: skip
            boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in shown]
            for i, (a, box_a) in enumerate(boxes):
                pairs += [(a, b) for b, box_b in boxes[i + 1 :] if box_a.overlaps(box_b)]
    return pairs


def test_paper_figures_tick_labels_never_overlap(outputs, tmp_path, saved):
    """Log axes under two decades (the scatter's solve times here) label 1, 2, 5 × 10ⁿ and no
    minor ticks: at one column's width matplotlib's minor labels ran into each other."""
    res = invoke("compare", outputs / "run", "--plot", tmp_path / "s.png", "--style", "paper",
                 "-o", tmp_path / "t")  # fmt: skip
    assert res.exit_code == 0, res.output
    res = invoke("sweep-report", outputs / "sweep", "--plot", tmp_path / "w.png", "--style",
                 "paper")  # fmt: skip
    assert res.exit_code == 0, res.output
    for fig in saved:
        assert not tick_labels_overlap(fig)


def test_a_sweep_ends_with_the_commands_that_show_it(outputs, tmp_path):
    res = invoke("sweep", outputs / "sweep.toml", "--out", tmp_path / "s w", "-j", "1")
    assert res.exit_code == 0, res.output
    quoted = f"'{tmp_path / 's w'}'"
    assert f"next: torqueopt sweep-report {quoted} --plot FILE" in res.stderr
    assert f"      torqueopt compare {quoted}" in res.stderr.splitlines()
