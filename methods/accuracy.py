"""Accuracy profiles: one name per level of accuracy, mapped to every backend's own options.

The four profiles and their mapping follow qpbenchmark (github.com/qpsolvers/qpbenchmark,
``qpbenchmark/test_set.py``: `define_tolerances`, `define_solver_settings`, and
``qpbenchmark/solver_settings.py``: `set_eps_abs`, `set_eps_rel`): ``low_accuracy``,
``mid_accuracy`` and ``high_accuracy`` set each backend's absolute primal, dual and
duality-gap tolerances to 1e-3, 1e-6 and 1e-9, the relative ones to 0, and turn on the
duality-gap test of proxqp and piqp; a run is then judged by the same three numbers
(`TOLERANCES`). ``default`` keeps torqueopt's own settings of each backend
(`qp.DEFAULT_OPTIONS`) and is judged as qpbenchmark judges its ``default``: primal residual,
dual residual and duality gap within 1.0 (a run that did not solve its step problems, a
cold-started network, a network on an infeasible step, fails it; a solver's round-off passes).

Where qpbenchmark uses a time limit torqueopt keeps its iteration limits (a time limit
makes the results depend on the machine); the options that are not about accuracy
(HiGHS's silence, OSQP's and the row steps' iteration limits) stay as they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from pydantic import Field, model_validator

from torqueopt_cli.methods.base import MethodSettings

#: The profiles, in the order tables list them.
PROFILES: tuple[str, ...] = ("default", "low_accuracy", "mid_accuracy", "high_accuracy")
Profile = Literal["default", "low_accuracy", "mid_accuracy", "high_accuracy"]


@dataclass(frozen=True)
class Tolerance:
    """What a run's steps must meet to count as accurate (qpbenchmark's `Tolerance`).

    Attributes:
        primal: Bound on the primal residual (inf-norm; in the units of each row).
        dual: Bound on the dual residual (inf-norm; [N·m] for the paper's criterion).
        gap: Bound on the duality gap (absolute; the cost's units).
        eps: The absolute tolerance the profile hands the backends (None: their defaults).
    """

    primal: float
    dual: float
    gap: float
    eps: float | None


#: qpbenchmark's validation tolerances per profile.
TOLERANCES: dict[str, Tolerance] = {
    # qpbenchmark's own tolerances of its default settings (`define_tolerances`): loose
    # enough for any solver that solves the problem, tight enough for one that does not.
    "default": Tolerance(1.0, 1.0, 1.0, None),
    "low_accuracy": Tolerance(1e-3, 1e-3, 1e-3, 1e-3),
    "mid_accuracy": Tolerance(1e-6, 1e-6, 1e-6, 1e-6),
    "high_accuracy": Tolerance(1e-9, 1e-9, 1e-9, 1e-9),
}


def eps_options(backend: str, eps: float) -> dict[str, Any]:
    """qpbenchmark's `set_eps_abs(eps)` and `set_eps_rel(0)` (and the duality-gap checks of
    its profiles) for one backend, in the backend's own option names ({} when it has none:
    quadprog)."""
    table: dict[str, dict[str, Any]] = {
        "clarabel": {"tol_feas": eps, "tol_gap_abs": eps, "tol_gap_rel": 0.0},
        "cvxopt": {"feastol": eps},
        "daqp": {"primal_tol": eps, "dual_tol": eps},
        "ecos": {"feastol": eps},
        "gurobi": {"FeasibilityTol": eps, "OptimalityTol": eps},
        "highs": {"dual_feasibility_tolerance": eps, "primal_feasibility_tolerance": eps},
        "hpipm": {"tol_dual_gap": eps, "tol_eq": eps, "tol_ineq": eps, "tol_stat": eps},
        "osqp": {"eps_abs": eps, "eps_rel": 0.0},
        "piqp": {
            "eps_abs": eps,
            "eps_rel": 0.0,
            "eps_duality_gap_abs": eps,
            "eps_duality_gap_rel": 0.0,
            "check_duality_gap": True,
        },
        "proxqp": {
            "eps_abs": eps,
            "eps_rel": 0.0,
            "eps_duality_gap_abs": eps,
            "eps_duality_gap_rel": 0.0,
            "check_duality_gap": True,
        },
        "qpalm": {"eps_abs": eps, "eps_rel": 0.0},
        "scs": {"eps_abs": eps, "eps_rel": 0.0},
    }
    return dict(table.get(backend, {}))


#: Options of torqueopt's defaults that are not about accuracy: kept by every profile.
_KEPT: dict[str, tuple[str, ...]] = {
    "highs": ("output_flag", "log_to_console"),
    "osqp": ("max_iter",),
}


def qp_options(
    backend: str,
    profile: str,
    defaults: dict[str, dict[str, Any]],
    row_defaults: dict[str, dict[str, Any]],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A backend's options under a profile: (box-only steps, steps with general rows).

    Args:
        backend: The qpsolvers name of the backend.
        profile: One of `PROFILES`.
        defaults: torqueopt's default options per backend (`qp.DEFAULT_OPTIONS`).
        row_defaults: Its further options for steps with rows (`qp.ROW_OPTIONS`).

    Returns:
        The options of a box-only step and of a step with rows (user options not merged).
    """
    base = defaults.get(backend, {})
    rows = row_defaults.get(backend, {})
    if profile == "default":
        return dict(base), {**base, **rows}
    eps = TOLERANCES[profile].eps
    kept = {k: v for k, v in base.items() if k in _KEPT.get(backend, ())}
    options = {**kept, **eps_options(backend, eps)}
    # The row steps' iteration limits stay (they make an infeasible step a quick failure);
    # their tolerances follow the profile.
    row_limits = {k: v for k, v in rows.items() if k in ("max_iter", "qp_iteration_limit")}
    return options, {**options, **row_limits}


#: The networks' `tol` under each profile (None: the method's own default). For
#: ``dual_network_discrete`` it is the stopping test ‖P(y − u) − y‖∞ ≤ tol·scale, the
#: profile's eps itself; for the continuous networks it is the relative precision of
#: event location, whose accuracy is set by their time constant and not by it: the
#: profiles tighten or loosen it within its valid range (< 1e-3).
NETWORK_TOL: dict[str, dict[str, float | None]] = {
    "discrete": {
        "default": None,
        "low_accuracy": 1e-3,
        "mid_accuracy": 1e-6,
        "high_accuracy": 1e-9,
    },
    "continuous": {
        "default": None,
        "low_accuracy": 1e-6,
        "mid_accuracy": 1e-9,
        "high_accuracy": 1e-12,
    },
}


def network_tol(kind: str, profile: str, settings) -> float:
    """The `tol` a network runs with: the one set in its config, else its profile's, else
    its default (`kind`: "discrete" or "continuous"; `settings`: the method's settings)."""
    if "tol" in settings.model_fields_set:
        return settings.tol
    tol = NETWORK_TOL[kind][profile]
    return settings.tol if tol is None else tol


class NetworkAccuracySettings(MethodSettings):
    """Settings of a network with an accuracy profile: `tol` follows the profile unless
    the config sets it (subclasses declare `tol` and set `tol_kind`)."""

    tol_kind: ClassVar[str] = "continuous"
    accuracy: Profile = Field(
        "default",
        description="Accuracy profile (" + ", ".join(PROFILES) + "): sets `tol` unless it is "
        "given, and the residuals a run must meet (docs/accuracy.md).",
    )

    @model_validator(mode="after")
    def _profile_tol(self):
        tol = network_tol(self.tol_kind, self.accuracy, self)
        if tol != self.tol:
            self.__dict__["tol"] = tol  # frozen model: set once, while it is being made
        return self
