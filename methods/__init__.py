"""Method plug-ins, registered by name (in the style of `qpsolvers.solvers`).

`METHODS` maps a name to a `Method` subclass. Built-in methods are added by
guarded imports; QP variants are added for each installed qpsolvers backend;
third-party methods register through the ``torqueopt.methods`` entry-point
group (each entry point loads a `Method` subclass, or a callable returning a
dict of them). A plug-in never replaces a built-in method: a name collision
is reported (a warning, and a note in ``torqueopt list``), the built-in kept.
`register_method` adds a class at runtime (a notebook, a script), checked the
same way; a collision is then an error.
"""

from __future__ import annotations

import importlib.metadata
import inspect
import multiprocessing
import re
import warnings

from torqueopt_cli.exceptions import RegistrationError, UnknownMethodError
from torqueopt_cli.methods.base import Method, MethodSettings, StepProblem, StepSolution

METHODS: dict[str, type[Method]] = {}

from torqueopt_cli.methods.null_space import NullSpace  # noqa: E402
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse  # noqa: E402

METHODS[InertiaWeightedPseudoinverse.name] = InertiaWeightedPseudoinverse
METHODS[NullSpace.name] = NullSpace

try:
    from torqueopt_cli.methods.dual_network import DualNeuralNetwork  # noqa: E402
    from torqueopt_cli.methods.dual_network_discrete import DISCRETE_METHODS  # noqa: E402

    METHODS[DualNeuralNetwork.name] = DualNeuralNetwork
    for _cls in DISCRETE_METHODS:
        METHODS[_cls.name] = _cls
except ImportError:  # pragma: no cover - module added in its own issue
    pass

try:
    from torqueopt_cli.methods.lvi_pdnn import LviPdnn  # noqa: E402
    from torqueopt_cli.methods.simplified_dual_network import SimplifiedDualNetwork  # noqa: E402

    METHODS[LviPdnn.name] = LviPdnn
    METHODS[SimplifiedDualNetwork.name] = SimplifiedDualNetwork
except ImportError:  # pragma: no cover - modules added in their own issue
    pass

from torqueopt_cli.methods.qp import KNOWN_BACKENDS, installed_backends, make_variant  # noqa: E402

for _backend in installed_backends():
    METHODS[f"qp:{_backend}"] = make_variant(_backend)


#: The methods of this package (registered before any plug-in): a plug-in never replaces one.
BUILTIN_METHODS: frozenset[str] = frozenset(METHODS)
#: Which entry point registered each plug-in method.
PLUGIN_SOURCES: dict[str, str] = {}
#: Where each plug-in method comes from, as `torqueopt list` shows it (`method_origin`).
PLUGIN_ORIGINS: dict[str, str] = {}
#: What went wrong loading plug-ins (warned once, and shown by ``torqueopt list``).
PLUGIN_NOTES: list[str] = []
#: Methods registered at runtime by `register_method` (this process only: not in workers).
RUNTIME_METHODS: dict[str, type[Method]] = {}
#: A method name, as a row label must be (see `torqueopt_cli.core.config.MethodConfig`).
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_:.\-]*$")


def _note(text: str) -> None:
    """Record a plug-in problem; warn about it in the main process (workers re-import)."""
    if text not in PLUGIN_NOTES:
        PLUGIN_NOTES.append(text)
        if multiprocessing.parent_process() is None:
            warnings.warn(text, stacklevel=3)


def _load_entry_points(entry_points=None) -> None:
    """Register the methods of the ``torqueopt.methods`` entry points.

    A broken entry point, an object that is not a `Method` subclass (with `MethodSettings`
    settings), a name a row label cannot have, and a name that is already taken (by a
    built-in method, which is kept, or by an earlier plug-in, which is kept) are not
    registered: each is a warning and a line in `PLUGIN_NOTES`.

    Args:
        entry_points: The entry points to load (default: the installed ones).
    """
    if entry_points is None:
        entry_points = importlib.metadata.entry_points(group="torqueopt.methods")
    for ep in entry_points:
        src = f"torqueopt.methods entry point {ep.name!r} ({ep.value})"
        try:
            obj = ep.load()
            found = dict(obj()) if not isinstance(obj, type) else {obj.name: obj}
        except Exception as exc:  # a broken plug-in must not break the tool
            _note(f"{src} failed: {type(exc).__name__}: {exc}; not registered")
            continue
        for name, cls in found.items():
            problem = registration_problem(name, cls)
            if problem is None and name in RUNTIME_METHODS:
                problem = f"method {name!r} is already registered at runtime, which is kept"
            elif problem is None and PLUGIN_SOURCES.get(name, ep.name) != ep.name:
                problem = (f"method {name!r} is already registered by entry point "
                           f"{PLUGIN_SOURCES[name]!r}, which is kept")  # fmt: skip
            if problem is not None:
                _note(f"{src}: {problem}; not registered")
                continue
            METHODS[name] = cls
            PLUGIN_SOURCES[name] = ep.name
            PLUGIN_ORIGINS[name] = _origin(ep)


def registration_problem(name: object, cls: object) -> str | None:
    """Why `cls` cannot be registered as method `name` (None: it can).

    The checks every way of registering shares (entry points, `register_method`): a
    `Method` subclass with `MethodSettings` settings, a name a row label can have, and not
    the name of a built-in method. Whether a plug-in already holds the name is the caller's.
    """
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        return f"{name!r} is not a Method subclass"
    if not (isinstance(cls.Settings, type) and issubclass(cls.Settings, MethodSettings)):
        return f"{name!r} has Settings that do not subclass MethodSettings"
    if not isinstance(name, str) or not _NAME.match(name) or name == "qp:*":
        return f"method name {name!r} is not letters, digits and _:.-, from a letter, digit or _"
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        return f"{name!r} is abstract: it does not define {missing}"
    if name in BUILTIN_METHODS:
        return f"method {name!r} collides with the built-in {name!r}, which is kept (rename it)"
    return None


def register_method(cls: type[Method], *, replace: bool = False) -> type[Method]:
    """Register a method class under its `name`, in this process (no entry point needed).

    Checked as an entry-point plug-in is (`registration_problem`); usable as a class
    decorator. A method registered this way runs in this process only: a run with worker
    processes (``jobs > 1``) refuses it (they cannot import a class defined in a notebook).

    Args:
        cls: A `Method` subclass; its ``name`` class attribute is the config's method name.
        replace: Replace a method registered earlier with `register_method` under the same
            name (re-running a notebook cell); a built-in or entry-point method is never
            replaced.

    Returns:
        `cls`, unchanged.

    Raises:
        RegistrationError: One line naming the class and what is wrong, e.g. a duplicate name.
    """
    name = getattr(cls, "name", None)
    shown = getattr(cls, "__qualname__", repr(cls))
    where = f"register_method({shown})"
    problem = registration_problem(name, cls)
    if not (isinstance(cls, type) and issubclass(cls, Method)):  # it has no method name
        problem = f"{shown} is not a Method subclass (torqueopt_cli.methods.Method)"
    elif name == Method.name:  # the base class's placeholder
        problem = f"{shown} has no name of its own (set the class attribute name = '…')"
    if problem is None and name in RUNTIME_METHODS and not replace:
        problem = (f"method {name!r} is already registered by register_method (pass "
                   "replace=True to replace it, or give the class another name)")  # fmt: skip
    elif problem is None and name in METHODS and name not in RUNTIME_METHODS:
        problem = (f"method {name!r} is already registered, {method_origin(name)}, which is "
                   "kept (give the class another name)")  # fmt: skip
    if problem is not None:
        raise RegistrationError(where, f"{problem}; not registered")
    METHODS[name] = RUNTIME_METHODS[name] = cls
    return cls


def unregister_method(name: str) -> None:
    """Remove a method registered with `register_method` (built-in and plug-ins stay).

    Raises:
        RegistrationError: `name` was not registered with `register_method`.
    """
    if not isinstance(name, str) or name not in RUNTIME_METHODS:
        raise RegistrationError(
            f"unregister_method({name!r})", "not a method registered with register_method"
        )
    del RUNTIME_METHODS[name]
    METHODS.pop(name, None)


def _origin(ep) -> str:
    """An entry point as `method_origin` names it: its distribution, name and object."""
    dist = getattr(ep, "dist", None)
    where = f"{dist.name} {dist.version}, " if dist is not None else ""
    return f"plug-in ({where}entry point {ep.name!r}: {ep.value})"


def method_origin(name: str) -> str:
    """Where a registered method comes from: "built-in" or its plug-in's entry point."""
    if name in BUILTIN_METHODS:
        return "built-in"
    if name in RUNTIME_METHODS:
        cls = RUNTIME_METHODS[name]
        return f"registered at runtime ({cls.__module__}.{cls.__qualname__})"
    return PLUGIN_ORIGINS.get(name, "plug-in")


_load_entry_points()


def get_method_class(name: str, where: str = "methods") -> type[Method]:
    """Look up a registered method by name.

    Raises:
        UnknownMethodError: Listing what is available, and how to install a
            known backend that is missing.
    """
    if name in METHODS:
        return METHODS[name]
    if name.startswith("qp:") and name[3:] in KNOWN_BACKENDS:
        raise UnknownMethodError(
            where,
            f"QP backend '{name[3:]}' is not installed; install it with: "
            f"{KNOWN_BACKENDS[name[3:]]}",
            name,
        )
    raise UnknownMethodError(where, f"unknown method; available: {', '.join(METHODS)}", name)


__all__ = [
    "BUILTIN_METHODS",
    "METHODS",
    "PLUGIN_NOTES",
    "Method",
    "MethodSettings",
    "StepProblem",
    "StepSolution",
    "RUNTIME_METHODS",
    "get_method_class",
    "method_origin",
    "register_method",
    "registration_problem",
    "unregister_method",
]
