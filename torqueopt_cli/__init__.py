"""torqueopt: benchmark joint-torque optimization methods for redundant manipulators.

The Python API (`torqueopt_cli.api`, docs/api.md) is importable from here too:
``torqueopt_cli.run``, ``load_config``, ``simulate_one``, … are loaded on first use, so
that ``import torqueopt_cli`` (and the CLI's start) stays cheap.
"""

from __future__ import annotations

from torqueopt_cli.runtime.proxsuite import portable_proxsuite

__version__ = "0.1.0"

# The one thing done at import: a stand-in for proxsuite's CPU probe is registered in
# sys.modules (no I/O), so that proxsuite loads its portable build whichever package imports
# it first (qpsolvers does, on its own import): runtime/proxsuite.py says why.
portable_proxsuite()

#: The names of `torqueopt_cli.api` importable from the package itself (`__getattr__`).
_API_NAMES = (
    "Config", "Results", "Run", "compare", "compare_figure", "load_config", "load_results",
    "plot", "register_method", "run", "simulate_one", "unregister_method",
)  # fmt: skip


def __getattr__(name: str):
    """`torqueopt_cli.api` and its names, imported on first use (PEP 562)."""
    if name == "api" or name in _API_NAMES:
        import importlib

        api = importlib.import_module(".api", __name__)
        return api if name == "api" else getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), "api", *_API_NAMES})
