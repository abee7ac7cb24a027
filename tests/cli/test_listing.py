"""`torqueopt list` (`cli/listing.py`, gathered by `api/catalogue.py`): methods, criteria and
QP backends as the command shows them."""

from __future__ import annotations

from conftest import runner
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.core.config import CRITERIA


def test_list_says_which_backends_run_on_their_native_api():
    from torqueopt_cli.methods.qp import KNOWN_BACKENDS, NATIVE

    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    rows = {}
    for line in result.stdout.splitlines():
        cells = [c.strip() for c in line.split("│")[1:-1]]
        if len(cells) == 4 and cells[0] in KNOWN_BACKENDS:
            rows[cells[0]] = cells[2]  # backend, installed, default API, how to install
    assert set(rows) == set(KNOWN_BACKENDS)
    for backend, api in rows.items():
        assert api.startswith("native" if backend in NATIVE else "qpsolvers"), (backend, api)
    for backend in NATIVE:  # nor does a method's description send it through qpsolvers
        assert f"with {backend} through qpsolvers" not in result.stdout
        assert f"with {backend} on its native API" in result.stdout or backend not in rows


def test_list_shows_each_methods_settings_with_defaults_and_origin():
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0
    text = result.stdout
    for setting in ("c = 1e-06", "warm_start = true", 'formula = "closed_form"', 'api = "native"'):
        assert setting in text, setting
    assert "built-in" in text


def test_list_says_which_methods_follow_the_criterion():
    out = CliRunner().invoke(app, ["list"], env={"COLUMNS": "400"}).output
    lines, name = {}, None
    for line in out.splitlines():  # a table row's cells may wrap onto further lines
        cells = line.split("│")
        if len(cells) > 3:
            name = cells[1].strip() or name
            lines[name] = lines.get(name, "") + " " + cells[2].strip()
    assert "criterion: ignored" in lines["null_space"]
    assert "criterion: ignored" in lines["pseudoinverse"]
    assert "criterion: solves" in lines["dual_network"]
    assert "criterion: solves" in lines["qp:proxqp"]
    for name in CRITERIA:  # the criteria table: each with its formula
        assert name in lines
    assert "λ₁λ₂(θ − θ(0))" in lines["repetitive"]
    assert "[criterion]" in out
