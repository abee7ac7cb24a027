"""The contract every method plug-in fulfils.

At each control step the simulation hands a method one `StepProblem`: the
QP (9) of Zhang & Wang, with the cost of the run's criterion (`criteria`),

    min ½ θ̈ᵀWθ̈ + cᵀθ̈   s.t.  J θ̈ = r̈_d,   ξ⁻ ≤ θ̈ ≤ ξ⁺   (bounds optional),
                                   l ≤ A θ̈ ≤ u   (general rows, optional),

where the paper's criterion is W = H, c = b (½τᵀH⁻¹τ up to a constant). H and b stay
the dynamics (τ = Hθ̈ + b) whatever the criterion; a method that solves the QP reads its
cost from `StepProblem.W` and `StepProblem.c` and declares `follows_criterion`.

and the method returns a `StepSolution` with θ̈. A stateful method (the dual
network) keeps its state between calls: `dt` is the real time elapsed since
the state it holds was committed, and `commit=False` asks for the solution
after that time without keeping the evolved state (used by the rk4 stages).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict


@dataclass(slots=True)
class StepProblem:
    """One control step's optimisation problem.

    Attributes:
        inertia: Joint-space inertia H, shape (n, n), symmetric positive definite.
        bias: b = c + g in [N·m], shape (n,).
        jacobian: Task Jacobian J, shape (m, n).
        rdd: Required task acceleration r̈_d = r̈_desired − J̇θ̇ (+ feedback), shape (m,).
        lower: Joint-acceleration lower bounds ξ⁻ in [rad/s²], shape (n,), or None.
        upper: Joint-acceleration upper bounds ξ⁺ in [rad/s²], shape (n,), or None.
        t: Time of the step in [s].
        dt: Time elapsed since the method's last committed state in [s].
        q: Joint positions θ the problem was built from in [rad], shape (n,), or None.
        qd: Joint velocities θ̇ the problem was built from in [rad/s], shape (n,), or None.
        rows: General inequality rows A, shape (p, n), or None (none: the loop does not
            build any yet; the constraint families of later versions fill them).
        rows_lower, rows_upper: Their bounds l, u (−∞/+∞ for a one-sided row), shape (p,).
        cost_matrix: The cost's W, shape (n, n), symmetric positive definite, or None:
            the paper's criterion, W = H (read it as `W`).
        cost_vector: The cost's linear term c, shape (n,), or None: c = b (read it as `c`).
    """

    inertia: np.ndarray
    bias: np.ndarray
    jacobian: np.ndarray
    rdd: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    t: float = 0.0
    dt: float = 0.0
    q: np.ndarray | None = None
    qd: np.ndarray | None = None
    rows: np.ndarray | None = None
    rows_lower: np.ndarray | None = None
    rows_upper: np.ndarray | None = None
    cost_matrix: np.ndarray | None = None
    cost_vector: np.ndarray | None = None

    @property
    def W(self) -> np.ndarray:  # noqa: N802 - the cost's matrix, as in the formulas
        """The cost's matrix W of ½θ̈ᵀWθ̈ + cᵀθ̈ (H for the paper's criterion)."""
        return self.inertia if self.cost_matrix is None else self.cost_matrix

    @property
    def c(self) -> np.ndarray:
        """The cost's linear term c of ½θ̈ᵀWθ̈ + cᵀθ̈ (b for the paper's criterion)."""
        return self.bias if self.cost_vector is None else self.cost_vector

    @property
    def n(self) -> int:
        return self.inertia.shape[0]

    @property
    def m(self) -> int:
        return self.jacobian.shape[0]

    @property
    def bounded(self) -> bool:
        return self.lower is not None

    @property
    def has_rows(self) -> bool:
        return self.rows is not None and self.rows.shape[0] > 0


@dataclass(slots=True)
class StepSolution:
    """What a method returns for one step.

    Attributes:
        qdd: Joint accelerations θ̈ in [rad/s²], shape (n,).
        solve_time_ns: Time of the solve alone, in [ns].
        iterations: Solver iterations, or linear pieces for the dual network.
        residual: Method-specific residual (e.g. the network's ‖P(y) − y‖).
        state: Method state to record in the time series (e.g. dual variables u).
        multipliers: The step's KKT multipliers, for a method with `records_multipliers`:
            [z_box (n), y (m), z_rows (p)] with Wθ̈ + c + Jᵀy + z_box + Aᵀz_rows = 0 at an
            exact solution, z_box and z_rows > 0 at an upper side and < 0 at a lower one
            (qpsolvers' signs; z_box zeros without a box, no z_rows without rows). The
            optimality conditions (`torqueopt_cli.runner.optimality`) measure θ̈ with them. (The
            order is daqp's, whose λ is then recorded as it comes.) Either the array or a
            function of no argument returning it, which the loop calls after the solve's
            clock has stopped, so a conversion from the backend's layout is not timed as
            the solve; `multiplier_values` gives the array either way. A built-in QP
            backend hands instead a pair (`DualLayout`, raw): its duals as it returned them
            (an array, or a tuple of its arrays, read before its next solve), which the loop
            copies once into the run's records and converts after the run, all steps at once
            (`DualLayout.convert`).
    """

    qdd: np.ndarray
    solve_time_ns: int = 0
    iterations: int = 0
    residual: float = 0.0
    state: np.ndarray | None = None
    multipliers: np.ndarray | Callable[[], np.ndarray] | None = None

    def multiplier_values(self) -> np.ndarray | None:
        """`multipliers` as an array (calling it when the method handed a function, converting
        a built-in backend's raw duals (`DualLayout`) when it handed those)."""
        m = self.multipliers
        if type(m) is tuple and len(m) == 2 and isinstance(m[0], DualLayout):
            layout, raw = m
            return layout.convert(layout.rows([raw]))[0]
        return m() if callable(m) else m


class DualLayout:
    """Where a built-in QP backend's raw duals of a step hold its multipliers.

    The raw duals R (one row per step, `width` values: the backend's arrays end to end, as
    `pieces` place them) give the multipliers [z_box (n), y (m), z_rows (p)] by slices:
    y = ±R[y:y + m]; z_box = R[box_plus:+n] (− R[box_minus:+n]), zeros without a box;
    z_rows = R[rows_plus:+p] (− R[rows_minus:+p]). The same floating-point operations as the
    backend's per-step conversion, on all steps at once (the same numbers, bit for bit).

    Args:
        n, m, p: Joints, task coordinates, general rows (0: none).
        width: Raw duals per step.
        y: Where y starts; `negate_y`: y is −R (quadprog's λ on J's columns).
        box_plus, box_minus: Where z_box's + and − parts start (None: no such part; both
            None: no box, z_box zeros).
        rows_plus, rows_minus: The same for z_rows (only with p rows).
        pieces: For a raw given as a tuple of arrays (the backend's own, read before its
            next solve), their lengths in order; empty: the raw is one array (or list) of
            `width` values.
    """

    __slots__ = ("box_minus", "box_plus", "m", "n", "negate_y", "p", "rows_minus", "rows_plus",
                 "spans", "width", "y")  # fmt: skip

    def __init__(self, n: int, m: int, p: int, width: int, y: int, *, negate_y: bool = False,
                 box_plus: int | None = None, box_minus: int | None = None,
                 rows_plus: int | None = None, rows_minus: int | None = None,
                 pieces: tuple[int, ...] = ()):  # fmt: skip
        self.n, self.m, self.p, self.width, self.y, self.negate_y = n, m, p, width, y, negate_y
        self.box_plus, self.box_minus = box_plus, box_minus
        self.rows_plus, self.rows_minus = rows_plus, rows_minus
        stops = np.cumsum(pieces, dtype=int).tolist()
        #: (start, stop) of each piece in a row (`pieces`).
        self.spans = tuple(zip([0, *stops[:-1]], stops, strict=False))  # none: []

    def store(self, row: np.ndarray, raw) -> None:
        """Copy one step's raw duals into `row` (a row of the run's buffer, ≥ `width` long)."""
        if type(raw) is tuple:
            for (a, b), piece in zip(self.spans, raw, strict=True):
                row[a:b] = piece
        else:
            row[: self.width] = raw

    def rows(self, raws) -> np.ndarray:
        """Raw duals (each as `store` takes it) as an array of rows (steps, `width`)."""
        out = np.empty((len(raws), self.width))
        for row, raw in zip(out, raws, strict=True):
            self.store(row, raw)
        return out

    def convert(self, R: np.ndarray) -> np.ndarray:
        """The multipliers [z_box, y, z_rows] of raw rows R (steps, ≥ `width`)."""
        n, m, p = self.n, self.m, self.p
        out = np.empty((R.shape[0], n + m + p))
        y = R[:, self.y : self.y + m]
        if self.negate_y:
            np.negative(y, out=out[:, n : n + m])
        else:
            out[:, n : n + m] = y
        _part(out[:, :n], R, self.box_plus, self.box_minus, n)
        if p:
            _part(out[:, n + m :], R, self.rows_plus, self.rows_minus, p)
        return out


def _part(out: np.ndarray, R: np.ndarray, plus: int | None, minus: int | None, k: int) -> None:
    """out = R[:, plus:+k] − R[:, minus:+k] (either alone: that one, − for minus; none: 0)."""
    if plus is None and minus is None:
        out[:] = 0.0
    elif minus is None:
        out[:] = R[:, plus : plus + k]
    elif plus is None:
        np.negative(R[:, minus : minus + k], out=out)
    else:
        np.subtract(R[:, plus : plus + k], R[:, minus : minus + k], out=out)


def _no_sync(*_args) -> None:
    """A stateless method has nothing to move between itself and its kernel's arrays."""


#: Ids of the built-in kernels of `torqueopt_cli.methods.compiled.STEPS`
#: (`CompiledStep.kernel`): here, without numba, for the methods to name their kernel.
PSEUDOINVERSE, NULL_SPACE, DUAL_NETWORK, LVI_PDNN, SIMPLIFIED_DUAL_NETWORK = 0, 1, 2, 3, 4


@dataclass
class CompiledStep:
    """A method's step as a numba-compiled kernel, for the simulation's compiled loop.

    The loop calls, for a step with problem data (H, b, J, r̈_d, ξ⁻, ξ⁺) and elapsed
    time T [s], the built-in kernel with this id (`torqueopt_cli.methods.compiled.STEPS`,
    called from Python as `method_step`),

        method_step(kernel, H, b, J, rdd, lo, hi, bounded, T, params, state, istate,
                    qdd, state_out, istate_out) -> (code, iterations, residual)

    which writes θ̈ into `qdd` and the method's state after the step into
    `state_out`/`istate_out`; the loop copies those into `state`/`istate` when it
    commits the step. ``code`` 0 is success; anything else sends this step to the
    method's `solve` (which raises the precise `StepFailure`). The kernel must give
    what `solve` gives (the tests compare the two).

    Attributes:
        kernel: Id of the method's kernel in `torqueopt_cli.methods.compiled`
            (e.g. ``PSEUDOINVERSE``).
        params: Float parameters of the kernel (settings), 1-D.
        state: Float state (e.g. the network's u), 1-D; may be empty.
        istate: Integer state (e.g. a saturation pattern), 1-D int64; may be empty.
        load: Copies the method's own state into `state`/`istate` (before compiled steps).
        store: Copies `state`/`istate` back into the method; its argument is the number
            of compiled steps since the last `load` (before a `solve`, and at the end).
        rows: The kernel takes general rows: the loop calls its rows step
            (`torqueopt_cli.methods.compiled.STEPS`, built-in ids only) with
            (R, rlo, rhi) after (J, …, bounded) (`Method.compiled_rows_step`).
    """

    kernel: Any
    params: np.ndarray
    state: np.ndarray = field(default_factory=lambda: np.zeros(0))
    istate: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    load: Callable[[], None] = _no_sync
    store: Callable[[int], None] = _no_sync
    rows: bool = False


class MethodSettings(BaseModel):
    """Settings of a method; subclasses add fields.

    As strict as the rest of the config (`torqueopt_cli.core.config.STRICT`), for built-in
    and plug-in methods alike (a subclass inherits this config): unknown fields are
    errors, values are not coerced (a TOML boolean or string is not a number, a
    number or string is not a boolean, a float is not an integer; an integer is a
    float) and floats are finite (NaN and ±inf are refused). A tuple field takes a
    TOML array with ``Field(strict=False)`` (its items stay strict).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


@dataclass
class Method(ABC):
    """A joint-torque optimisation method.

    Subclasses set `name`, `Settings` and implement `solve`. Failures raise
    `torqueopt_cli.exceptions.StepFailure` with a status.
    """

    settings: MethodSettings = field(default_factory=MethodSettings)
    name: ClassVar[str] = "method"
    Settings: ClassVar[type[MethodSettings]] = MethodSettings
    #: True when the method keeps state across steps (time series then record it).
    stateful: ClassVar[bool] = False
    #: The constraint kinds the method honours: "bounds" (ξ⁻ ≤ θ̈ ≤ ξ⁺) and "rows"
    #: (l ≤ Aθ̈ ≤ u). The loop hands a method only what it honours; `list` shows it; a
    #: method that ignores a kind has its violations measured like everyone else's.
    constraints: ClassVar[frozenset[str]] = frozenset({"bounds"})
    #: True when the method solves the QP's cost ½θ̈ᵀWθ̈ + cᵀθ̈ (`StepProblem.W`, `.c`), so
    #: the run's criterion (`criteria`) applies to it; False: it has its own law (the
    #: closed forms) and ignores the criterion (`list` says so). A plug-in opts in.
    follows_criterion: ClassVar[bool] = False
    #: True when `solve` returns the step's KKT multipliers (`StepSolution.multipliers`):
    #: the loop records them and the optimality conditions use them instead of recovering
    #: the best ones for θ̈ (the QP backends' own duals).
    records_multipliers: ClassVar[bool] = False
    #: What the method's first run compiles (its numba kernels and their Python paths'), in
    #: CPU-seconds with an empty kernel cache on the project's 2-core machine: worker
    #: processes take the costliest cases first, so that they compile different methods at
    #: once (`runner.execute`). 0: nothing of its own (the QP backends).
    compile_seconds: ClassVar[float] = 0.0
    #: What `StepSolution.iterations` counts: ``"iterations"`` (a solver's) or ``"pieces"``
    #: (a network's linear pieces within the step: more than one is a transient, the
    #: network settling across switching thresholds; `torqueopt bench` splits the solve
    #: time by it).
    iterations_are: ClassVar[str] = "iterations"
    #: True when the method honours the joint-acceleration bounds ("bounds" in
    #: `constraints`; a subclass may set either, the other follows).
    uses_bounds: ClassVar[bool] = True

    def __post_init__(self):
        # Built without settings (``Method()``): its own Settings' defaults, not the bare base's.
        if type(self.settings) is MethodSettings and self.Settings is not MethodSettings:
            self.settings = self.Settings()

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "constraints" in cls.__dict__:
            cls.uses_bounds = "bounds" in cls.constraints
        elif "uses_bounds" in cls.__dict__:
            kinds = set(cls.constraints) - {"bounds"}
            cls.constraints = frozenset(kinds | ({"bounds"} if cls.uses_bounds else set()))

    #: Short description shown by ``torqueopt list``.
    description: ClassVar[str] = ""

    @classmethod
    def resolved_settings(cls, settings: MethodSettings) -> dict[str, Any]:
        """Every setting of the method, defaults included, as plain data (``config.toml``).

        A run from a config holding exactly these settings is the same run: a method whose
        behaviour depends on defaults outside its `Settings` (a backend's tolerances)
        overrides this to write them too. Unset optional settings (None) are left out.
        """
        return settings.model_dump(mode="json", exclude_none=True)

    def reset(self, n: int, m: int) -> None:  # noqa: B027 - optional hook
        """Prepare for a new run with n joints and m task coordinates."""

    def state_size(self, n: int, m: int) -> int:
        """Length of `StepSolution.state` recorded in the time series (0: none)."""
        return 0

    @classmethod
    def state_multipliers(
        cls, state: np.ndarray, n: int, m: int
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The method's own KKT multipliers from its recorded states, for the optimality
        conditions the framework measures (`torqueopt_cli.runner.optimality`), or None (the
        default: the best multipliers for its θ̈ are recovered instead).

        Args:
            state: The recorded states, (steps, `state_size`).
            n, m: Joints and task coordinates.

        Returns:
            y (steps, m) and z_box (steps, n) with Wθ̈ + c + Jᵀy + z_box = 0 at an exact
            solution, z_box ≥ 0 at an upper bound and ≤ 0 at a lower one (qpsolvers' signs).
        """
        return None

    def compiled_step(self) -> CompiledStep | None:
        """The method's compiled kernel for the simulation's compiled loop (after `reset`).

        None (the default): every step goes through `solve`.
        """
        return None

    def compiled_rows_step(self, p: int) -> CompiledStep | None:
        """The compiled kernel for steps with p general rows (the torque limits), after `reset`.

        A `CompiledStep` with ``rows = True`` whose state is sized for the p rows' neurons
        too; None (the default): such steps go through `solve` (on the hybrid loop).
        """
        return None

    @abstractmethod
    def solve(self, problem: StepProblem, commit: bool = True) -> StepSolution:
        """Return θ̈ for one step (see the module docstring for `commit`)."""
