"""How options and arguments read in ``--help`` and in usage lines.

typer 0.26 and later (which carry their own copy of click) label each parameter in the
help panels with its Python annotation: ``--force <bool>`` (and a flag takes no value,
so ``--force=true`` is refused), ``configs... <list[Path]>``, ``<int range>``, and a
required argument reads ``{configs}...`` in the usage line. `HelpCommand` and
`HelpGroup` label them the way click always has: a flag has no metavar, an option's value
is its ``metavar`` (each command names its own: ``DIR``, ``N``, ``GB``; the name in
capitals otherwise) and an argument reads ``CONFIG...`` (``[CONFIG]`` when optional).

Only the labels change: parsing, defaults and error messages stay typer's. With an
older typer (plain click), whose labels are click's, the classes change nothing.
"""

from __future__ import annotations

from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

#: Whether this typer labels parameters itself (typer ≥ 0.26); older ones use click's.
_TYPER_LABELS = hasattr(TyperOption, "display_type_rich")


def _value_label(param) -> str:
    """What a parameter's value is called: its metavar, else its name in capitals."""
    return param.metavar or (param.name or "value").upper()


class _Option(TyperOption):
    """A `TyperOption` labelled as click does: flags bare, values by their metavar."""

    def display_type_rich(self, ctx) -> str | None:
        if self.is_flag or self.count:
            return None
        return _value_label(self) + ("..." if self.nargs != 1 else "")


class _Argument(TyperArgument):
    """A `TyperArgument` named by its metavar (``CONFIG...``), with no type label."""

    @property
    def display_name_raw(self) -> str:
        # The name in the help panel and in "Missing argument 'CONFIG...'", as click's.
        return _value_label(self) + ("..." if self.nargs != 1 else "")

    def display_type_rich(self, ctx) -> str | None:
        return None  # the name column already is the metavar

    def get_usage_pieces(self, ctx) -> list[str]:
        if self.required:
            return [self.display_name_raw]
        name = _value_label(self)
        return [f"[{name}]..." if self.nargs != 1 else f"[{name}]"]


_LABELLED = {TyperOption: _Option, TyperArgument: _Argument}


def _relabel(params: list) -> list:
    """The same parameter objects, their labels click's (see the module docstring)."""
    if _TYPER_LABELS:
        for param in params:
            labelled = _LABELLED.get(type(param))
            if labelled is not None:
                # The objects typer built, so that parsing and callbacks keep their identity.
                param.__class__ = labelled
    return params


class HelpCommand(TyperCommand):
    """A typer command whose help and usage label parameters as click does."""

    def get_params(self, ctx) -> list:
        return _relabel(super().get_params(ctx))


class HelpGroup(TyperGroup):
    """The typer group of the app, labelled as `HelpCommand` is."""

    def get_params(self, ctx) -> list:
        return _relabel(super().get_params(ctx))
