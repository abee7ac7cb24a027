"""The Python API of torqueopt: configs, runs, results and comparisons in a few calls.

This package is the stable surface (docs/api.md); the names are importable from
``torqueopt_cli`` itself too (loaded on first use, so ``import torqueopt_cli`` stays cheap)::

    import torqueopt_cli as to

    config = to.load_config("configs/line_limits.toml").override({"simulation.dt": 5e-4})
    results = to.run(config)                      # in memory; out=DIR writes a results folder
    results.summary, results.events, results.timeseries["line", "dual_network"]
    print(to.compare(results, fmt="latex"))
"""

from torqueopt_cli.api.config import Config, load_config
from torqueopt_cli.api.figures import compare_figure, plot
from torqueopt_cli.api.results import Results, load_results
from torqueopt_cli.api.runs import Run, run, simulate_one
from torqueopt_cli.api.tables import compare
from torqueopt_cli.methods import register_method, unregister_method

__all__ = [
    "Config",
    "Results",
    "Run",
    "compare",
    "compare_figure",
    "load_config",
    "load_results",
    "plot",
    "register_method",
    "run",
    "simulate_one",
    "unregister_method",
]
