"""`torqueopt list`: robots, methods (settings, defaults, origin) and QP backends (gathered
by `api.catalogue`; the tables are here)."""

from __future__ import annotations

from rich.markup import escape
from rich.table import Table

from torqueopt_cli.cli.common import app, guarded
from torqueopt_cli.cli.help import HelpCommand
from torqueopt_cli.cli.streams import out


def _toml(value) -> str:
    """A setting's default as a config would write it (None: not set)."""
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return str(value)


def settings_text(settings: dict) -> str:
    """A method's settings with their defaults, one per line (— when it has none)."""
    lines = [f"{name} = {_toml(default)}" for name, default in settings.items()]
    return "\n".join(lines) or "—"


@app.command("list", cls=HelpCommand)
@guarded
def list_cmd() -> None:
    """Show robots, methods (settings, defaults, origin) and QP backends."""
    from torqueopt_cli.api import catalogue  # here, not at the top: CLI start-up time

    found = catalogue.catalogue()
    table = Table(title="robots")
    table.add_column("name")
    table.add_column("description")
    for name, desc in found.robots.items():
        table.add_row(name, desc)
    table.add_row("<path>.urdf", "any URDF (set robot.tip_frame)")
    out.print(table)
    table = Table(title="methods", show_lines=True)
    for col in ("name", "honours", "settings (defaults)", "from", "description"):
        table.add_column(col)
    kinds = {"bounds": "acceleration bounds (position, velocity, acceleration limits)",
             "rows": "inequality rows (torque limits)"}  # fmt: skip
    for method in found.methods:
        honoured = ", ".join(kinds[k] for k in method.constraints if k in kinds)
        criterion = (
            "criterion: solves the run's (every step's QP cost)"
            if method.follows_criterion
            else "criterion: ignored (its own law)"
        )
        table.add_row(
            escape(method.name),
            f"{honoured or 'no constraints (limits ignored)'}; {criterion}",
            escape(settings_text(method.settings)),  # "[1, 2]" is text, not markup
            escape(method.origin),
            escape(method.description),
        )
    out.print(table)
    for note in found.notes:  # plug-ins not registered, and why
        out.print(f"note: {note}", markup=False, highlight=False, soft_wrap=True)
    table = Table(
        title="criteria",
        caption=escape(
            "a scenario's [criterion]: the cost ½θ̈ᵀWθ̈ + cᵀθ̈ of every QP-type "
            "method's step (docs/criteria.md)"
        ),
    )
    for col in ("name", "criterion", "settings"):
        table.add_column(col)
    for name, (formula, settings) in found.criteria.items():
        table.add_row(name, escape(formula), escape(settings))
    out.print(table)
    table = Table(
        title="QP backends",
        caption='api = "native" (the default): the backend\'s own API where torqueopt has '
        'one, else qpsolvers; api = "qpsolvers": always qpsolvers',
    )
    for col in ("backend", "installed", "default API", "how to install"):
        table.add_column(col)
    for backend in found.backends:
        api = backend.api
        if api == "native" and backend.name == "quadprog":
            api = "native (qpsolvers with solver_options)"
        installed = backend.installed
        table.add_row(
            backend.name, "yes" if installed else "no", api, "" if installed else backend.install
        )
    out.print(table)
