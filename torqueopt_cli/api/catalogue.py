"""What ``torqueopt list`` shows, gathered: the built-in robots, the registered methods
(constraints honoured, settings with their defaults, origin), the plug-ins that could not
be registered, the step criteria and the QP backends (installed or not)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torqueopt_cli import methods as registry
from torqueopt_cli.core.criteria import CRITERIA_TEXT
from torqueopt_cli.core.robots import BUILTIN_ROBOTS
from torqueopt_cli.methods.qp import KNOWN_BACKENDS, default_api, installed_backends


@dataclass(frozen=True)
class MethodEntry:
    """One registered method.

    Attributes:
        name: Its registry name.
        constraints: The kinds of constraints it honours (``bounds``, ``rows``), sorted.
        follows_criterion: It solves the run's criterion (every step's QP cost).
        settings: Its settings with their defaults (None: not set), in declaration order.
        origin: "built-in", or where it was registered from (`methods.method_origin`).
        description: Its short description.
    """

    name: str
    constraints: tuple[str, ...]
    follows_criterion: bool
    settings: dict[str, Any]
    origin: str
    description: str


@dataclass(frozen=True)
class BackendEntry:
    """One QP backend torqueopt knows.

    Attributes:
        name: The backend (``qp:<name>``).
        installed: Importable on this machine (qpsolvers finds it).
        api: How it is reached by default: "native" or "qpsolvers" (`qp.default_api`).
        install: How to install it.
    """

    name: str
    installed: bool
    api: str
    install: str


@dataclass(frozen=True)
class Catalogue:
    """Everything ``torqueopt list`` shows (`catalogue`).

    Attributes:
        robots: The built-in robots' names and descriptions.
        methods: The registered methods, in registry order.
        notes: The plug-ins not registered, and why.
        criteria: Each criterion's formula and settings, as text.
        backends: The QP backends torqueopt knows.
    """

    robots: dict[str, str]
    methods: list[MethodEntry]
    notes: list[str]
    criteria: dict[str, tuple[str, str]]
    backends: list[BackendEntry]


def _method(name: str, cls) -> MethodEntry:
    fields = cls.Settings.model_fields
    return MethodEntry(
        name=name,
        constraints=tuple(sorted(cls.constraints)),
        follows_criterion=bool(getattr(cls, "follows_criterion", False)),
        settings={n: f.get_default(call_default_factory=True) for n, f in fields.items()},
        origin=registry.method_origin(name),
        description=cls.description,
    )


def catalogue() -> Catalogue:
    """The robots, methods, plug-in notes, criteria and QP backends of this installation
    (the registry as it is now: methods registered at runtime included)."""
    installed = set(installed_backends())
    return Catalogue(
        robots=dict(BUILTIN_ROBOTS),
        methods=[_method(name, cls) for name, cls in registry.METHODS.items()],
        notes=list(registry.PLUGIN_NOTES),
        criteria=dict(CRITERIA_TEXT),
        backends=[
            BackendEntry(name, name in installed, default_api(name), how)
            for name, how in KNOWN_BACKENDS.items()
        ],
    )


__all__ = ["BackendEntry", "Catalogue", "MethodEntry", "catalogue"]
