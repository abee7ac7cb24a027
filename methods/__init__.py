"""Method plug-ins, registered by name (in the style of `qpsolvers.solvers`).

`METHODS` maps a name to a `Method` subclass. Built-in methods are added by
guarded imports; QP variants are added for each installed qpsolvers backend;
third-party methods register through the ``torqueopt.methods`` entry-point
group (each entry point loads a `Method` subclass, or a callable returning a
dict of them).
"""

from __future__ import annotations

import importlib.metadata
import warnings

from ..exceptions import UnknownMethodError
from .base import Method, MethodSettings, StepProblem, StepSolution

METHODS: dict[str, type[Method]] = {}

from .null_space import NullSpace  # noqa: E402
from .pseudoinverse import InertiaWeightedPseudoinverse  # noqa: E402

METHODS[InertiaWeightedPseudoinverse.name] = InertiaWeightedPseudoinverse
METHODS[NullSpace.name] = NullSpace

try:
    from .dual_network import DISCRETE_METHODS, DualNeuralNetwork  # noqa: E402

    METHODS[DualNeuralNetwork.name] = DualNeuralNetwork
    for _cls in DISCRETE_METHODS:
        METHODS[_cls.name] = _cls
except ImportError:  # pragma: no cover - module added in its own issue
    pass

from .qp import KNOWN_BACKENDS, installed_backends, make_variant  # noqa: E402

for _backend in installed_backends():
    METHODS[f"qp:{_backend}"] = make_variant(_backend)


def _load_entry_points() -> None:
    for ep in importlib.metadata.entry_points(group="torqueopt.methods"):
        try:
            obj = ep.load()
            found = obj() if not isinstance(obj, type) else {obj.name: obj}
            for name, cls in dict(found).items():
                METHODS.setdefault(name, cls)
        except Exception as exc:  # a broken plug-in must not break the tool
            warnings.warn(f"torqueopt.methods entry point {ep.name!r} failed: {exc}", stacklevel=2)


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
    "METHODS",
    "Method",
    "MethodSettings",
    "StepProblem",
    "StepSolution",
    "get_method_class",
]
