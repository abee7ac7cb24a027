"""The method colours (`figures/palette.py`): fixed, distinct, far apart."""

from __future__ import annotations

from torqueopt_cli.figures.curves import METHOD_COLOURS, method_colour
from torqueopt_cli.figures.palette import BUILTIN_COLOURS, MIN_DELTA_E, delta_e, palette


def test_built_in_colours_are_far_apart():
    """The fixed colours keep the distance a plug-in's free colour must keep (ΔE ≥ 20)."""
    from itertools import combinations

    from torqueopt_cli.figures.palette import MIN_DELTA_E, delta_e

    close = [(a, b) for a, b in combinations(BUILTIN_COLOURS, 2)
             if delta_e(BUILTIN_COLOURS[a], BUILTIN_COLOURS[b]) < MIN_DELTA_E]  # fmt: skip
    assert not close


def test_method_colours_are_fixed_and_distinct():
    assert method_colour("dual_network") == METHOD_COLOURS["dual_network"]
    assert len(set(METHOD_COLOURS.values())) == len(METHOD_COLOURS)
    assert method_colour("some_plugin") == method_colour("some_plugin")  # stable, not hash()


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
