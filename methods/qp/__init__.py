"""Direct QP of (9): one method variant per installed `qpsolvers` backend.

The variant for backend ``X`` is registered as ``qp:X``. A backend listed in `NATIVE` is
called through its own API by default (set up once, updated in place or warm-started);
any other backend, and every one with ``api = "qpsolvers"``, goes through qpsolvers'
generic path. Each backend gets high-accuracy defaults so that the benchmark compares
methods, not tolerances; `solver_options` overrides them.

This package, in the style of ``qpsolvers/solvers/``: here the table of the backends
(`BACKENDS`), their default options and the method class (`DirectQP`, `make_variant`);
`rows` the step's rows and the LP checks of its constraints; `generic` qpsolvers' generic
path; one module per native path (`daqp_`, `proxqp_`, `osqp_` and `clarabel_` on their
shared `sparse` base, `quadprog_`, `piqp_`, `highs_`), each importing its backend only
when it is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import qpsolvers
from pydantic import Field, field_validator

from torqueopt_cli.exceptions import Status, StepFailure
from torqueopt_cli.methods.accuracy import PROFILES, Profile, qp_options
from torqueopt_cli.methods.base import Method, MethodSettings, StepProblem, StepSolution
from torqueopt_cli.methods.qp.clarabel_ import _ClarabelNative
from torqueopt_cli.methods.qp.daqp_ import _DaqpNative
from torqueopt_cli.methods.qp.generic import generic_solve
from torqueopt_cli.methods.qp.highs_ import _HighsNative, _swallow_highs_banner
from torqueopt_cli.methods.qp.osqp_ import _OsqpNative
from torqueopt_cli.methods.qp.piqp_ import _PiqpNative
from torqueopt_cli.methods.qp.proxqp_ import _ProxqpNative
from torqueopt_cli.methods.qp.quadprog_ import _QuadprogNative
from torqueopt_cli.methods.qp.rows import LP_SAYS, constraints_feasible, lp_verdict


@dataclass(frozen=True)
class Backend:
    """A qpsolvers backend torqueopt knows (a row of `BACKENDS`).

    Attributes:
        name: qpsolvers' name of it; its method is ``qp:<name>``.
        distribution: The distribution that installs it (its `importlib.metadata` name).
        install: How to install it, as ``torqueopt list`` and a missing ``qp:<name>`` say
            it; None: not listed there (its version is still recorded).
        native: torqueopt's fast path on the backend's own API, or None (qpsolvers'
            generic path only).
    """

    name: str
    distribution: str
    install: str | None = None
    native: type | None = None


_SOLVERS_EXTRA = "pip install 'torqueopt[solvers]'"

#: The QP backends torqueopt knows, in the order ``torqueopt list`` shows them.
BACKENDS: tuple[Backend, ...] = (
    Backend("proxqp", "proxsuite", "proxsuite (a core dependency)", _ProxqpNative),
    Backend("clarabel", "clarabel", "clarabel (a core dependency)", _ClarabelNative),
    Backend("daqp", "daqp", _SOLVERS_EXTRA, _DaqpNative),
    Backend("osqp", "osqp", _SOLVERS_EXTRA, _OsqpNative),
    Backend("quadprog", "quadprog", _SOLVERS_EXTRA, _QuadprogNative),
    Backend("piqp", "piqp", _SOLVERS_EXTRA, _PiqpNative),
    Backend("highs", "highspy", _SOLVERS_EXTRA, _HighsNative),
    Backend("cvxopt", "cvxopt", "pip install cvxopt"),
    Backend("ecos", "ecos", "pip install ecos"),
    Backend("scs", "scs", "pip install scs"),
    Backend("qpalm", "qpalm", "pip install qpalm"),
    Backend("hpipm", "hpipm_python", "pip install hpipm_python"),
    Backend("qpoases", "qpoases", "pip install qpoases"),
    Backend("gurobi", "gurobipy", "pip install gurobipy (commercial licence)"),
    Backend("mosek", "mosek", "pip install mosek (commercial licence)"),
    Backend("sip", "sip"),
    Backend("kvxopt", "kvxopt"),
)

#: Backends that torqueopt knows, with the pip extra or package that brings each (those of
#: `BACKENDS` with an ``install``).
KNOWN_BACKENDS: dict[str, str] = {b.name: b.install for b in BACKENDS if b.install is not None}

#: Backends with a native fast path.
NATIVE: dict[str, type] = {b.name: b.native for b in BACKENDS if b.native is not None}

#: Accuracy defaults per backend (their own option names).
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 200000},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9},
    "ecos": {"abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10},
    "highs": {"output_flag": False, "log_to_console": False},
}

#: Further defaults for steps with general rows (box-only steps keep `DEFAULT_OPTIONS`
#: alone: their results and timings unchanged). With rows and a box, proxqp stops once
#: its primal and dual residuals are small and can leave θ̈ ~1e-5 inside a bound whose
#: multiplier is nonzero; its duality-gap test catches that. On rows no θ̈ in the box
#: meets, proxqp need not detect infeasibility and ran its 10000 outer iterations (~50 s
#: per attempt) where a feasible step takes ≤ 15: 1000 make that a quick failure (then
#: 'infeasible' by the LP). HiGHS's QP solver can cycle on degenerate rows (a nearly
#: closed torque interval): a limit makes that an error rather than a hang.
ROW_OPTIONS: dict[str, dict[str, Any]] = {
    "proxqp": {
        "check_duality_gap": True,
        "eps_duality_gap_abs": 1e-10,
        "eps_duality_gap_rel": 0.0,
        "max_iter": 1000,
    },
    "highs": {"qp_iteration_limit": 10000},
}


def installed_backends() -> list[str]:
    """qpsolvers backends importable on this machine, sorted."""
    return sorted(qpsolvers.available_solvers)


def default_api(backend: str) -> str:
    """How ``qp:<backend>`` reaches its backend by default: "native" or "qpsolvers".

    "native" where torqueopt has a fast path for it (`NATIVE`); a backend that takes no
    options there (quadprog) goes through qpsolvers when `solver_options` are given.
    """
    return "native" if backend in NATIVE else "qpsolvers"


class QPSettings(MethodSettings):
    accuracy: Profile = Field(
        "default",
        description="Accuracy profile (" + ", ".join(PROFILES) + "): the backend's tolerances "
        "as qpbenchmark sets them, and the residuals a run must meet (docs/accuracy.md); "
        "'default': torqueopt's own settings.",
    )
    solver_options: dict[str, Any] = Field(
        default_factory=dict, description="Backend options (override the defaults)."
    )

    @field_validator("solver_options")
    @classmethod
    def _finite_options(cls, value: dict[str, Any]) -> dict[str, Any]:
        # A NaN tolerance validated, ran every step and then broke the resolved config.
        for key, option in value.items():
            items = option if isinstance(option, list | tuple) else [option]
            if any(isinstance(v, float) and not math.isfinite(v) for v in items):
                raise ValueError(f"{key}: should be a finite number")
        return value

    api: Literal["native", "qpsolvers"] = Field(
        "native",
        description="'native': the backend's own API where torqueopt has a fast path for it "
        "(set up once, updated in place or warm-started; `torqueopt list` says which); "
        "'qpsolvers': qpsolvers' generic path.",
    )


class DirectQP(Method):
    """Solve (9) at every step with one qpsolvers backend, bounds and rows included."""

    Settings = QPSettings
    backend: ClassVar[str] = ""
    name = "qp"
    description = "direct QP of (9)"
    constraints = frozenset({"bounds", "rows"})
    follows_criterion = True
    records_multipliers = True

    @classmethod
    def resolved_settings(cls, settings: MethodSettings) -> dict[str, Any]:
        """The settings with `solver_options` holding the backend's default tolerances too
        (`DEFAULT_OPTIONS`, the given options winning), as `reset` merges them."""
        data = super().resolved_settings(settings)
        options, _ = qp_options(cls.backend, settings.accuracy, DEFAULT_OPTIONS, ROW_OPTIONS)
        data["solver_options"] = {**options, **data["solver_options"]}
        return data

    def reset(self, n: int, m: int) -> None:
        options, row_options = qp_options(
            self.backend, self.settings.accuracy, DEFAULT_OPTIONS, ROW_OPTIONS
        )
        # The user's options win over the profile's, and over the row defaults too.
        self._options = {**options, **self.settings.solver_options}
        self._row_options = {**row_options, **self.settings.solver_options}
        self._x0: np.ndarray | None = None
        self._native = None
        if self.backend == "highs":  # either path: keep HiGHS's banner off stdout
            import highspy

            _swallow_highs_banner(highspy)
        native = NATIVE.get(self.backend) if self.settings.api == "native" else None
        if native is not None and (getattr(native, "accepts_options", True) or not self._options):
            self._native = native(n, m, self._options)
            self._native.row_options = self._row_options  # for steps with rows

    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        if self._native is not None:
            try:
                return self._native.solve(problem)
            except StepFailure as exc:
                # A backend's own verdict is checked: 'infeasible' only if it is (an LP says),
                # and a failure on infeasible constraints (proxqp can stop at its iteration
                # limit there) is 'infeasible', as on the generic path.
                if exc.status not in (Status.INFEASIBLE, Status.ERROR):
                    raise
                verdict = lp_verdict(problem)
                if exc.status == Status.INFEASIBLE and verdict is not False:
                    why = ("although the QP's constraints are feasible (checked by an LP)"
                           if verdict else f"but {LP_SAYS[None]}")  # fmt: skip
                    message = f"{exc.message}: reported infeasible {why}"
                    raise StepFailure(Status.ERROR, message) from None
                if exc.status == Status.ERROR and verdict is False:
                    message = f"{exc.message}: {LP_SAYS[False]}"
                    raise StepFailure(Status.INFEASIBLE, message) from None
                raise
        solution, x = generic_solve(
            self.backend, problem, self._x0, self._options, self._row_options
        )
        if commit:
            self._x0 = x
        return solution


#: The `make_variant` classes by backend: one class per backend in a process.
_VARIANTS: dict[str, type[DirectQP]] = {}


def make_variant(backend: str) -> type[DirectQP]:
    """A `DirectQP` subclass bound to one backend, registered as ``qp:<backend>``.

    Named ``DirectQP_<backend>`` in this module, so that it pickles (a config or a method
    sent to another process) and unpickles there (`__getattr__` makes it on demand).
    """
    if backend in _VARIANTS:
        return _VARIANTS[backend]
    cls = type(
        f"DirectQP_{backend}",
        (DirectQP,),
        {
            "backend": backend,
            "name": f"qp:{backend}",
            "description": f"direct QP of (9) with {backend} "
            + ("on its native API" if default_api(backend) == "native" else "through qpsolvers"),
            "__module__": __name__,
        },
    )
    _VARIANTS[backend] = cls
    return cls


def __getattr__(name: str):
    """``DirectQP_<backend>``: the backend's `make_variant` class (made on first use)."""
    if name.startswith("DirectQP_") and name[len("DirectQP_") :]:
        return make_variant(name[len("DirectQP_") :])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BACKENDS",
    "DEFAULT_OPTIONS",
    "KNOWN_BACKENDS",
    "LP_SAYS",
    "NATIVE",
    "ROW_OPTIONS",
    "Backend",
    "DirectQP",
    "QPSettings",
    "constraints_feasible",
    "default_api",
    "installed_backends",
    "lp_verdict",
    "make_variant",
]
