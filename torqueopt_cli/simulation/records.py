"""Per-step records of a run: the preallocated arrays, one row per step, and the result."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from torqueopt_cli.core.limits import run_bounds
from torqueopt_cli.exceptions import Status
from torqueopt_cli.simulation.formulas import KD, KP


@dataclass
class RunRecord:
    """Per-step records of one run (arrays of length `steps + 1`, truncated on failure).

    Attributes:
        t: Times in [s].
        q, qd, qdd: Joint positions [rad], velocities [rad/s], accelerations [rad/s²] (with
            a plant: the plant's θ̈, the state's derivative).
        tau: Joint torques τ = Hθ̈ + b in [N·m] (with a plant: the command, from the
            controller's model at the measured state and the method's θ̈).
        inertia: H at each step, (len, n, n).
        desired: Desired task position [m], (len, m).
        position_error: Desired minus actual task position [m] (and [rad]), (len, m).
        acceleration_error: Desired minus actual task acceleration [m/s²], (len, m).
        lower, upper: ξ± at each step [rad/s²] (NaN when limits are off).
        solve_time_ns, iterations, residual: The method's per-step diagnostics.
        state: Method state (e.g. dual variables u), (len, k), or None.
        multipliers: The method's own KKT multipliers per step (`StepSolution.multipliers`:
            [z_box, y, z_rows]), (len, n + m + p), NaN on a step without them; None for a
            method that does not record them (`Method.records_multipliers`).
        status: ``ok`` or the failure status; `failure_time`, `message` describe it.
        wall_time: Wall-clock time of the whole loop in [s].
        compiled_steps: Steps run by the compiled stepper; the rest ran on the Python path.
        loop: ``"compiled"`` (the method's kernel inside the fused step), ``"hybrid"``
            (compiled assembly and update around the method's Python `solve`) or
            ``"python"``.
        jacobian: The task Jacobian J at each step, (len, m, n), or None.
        tau_applied: The torque the plant applied (τ saturated) in [N·m], (len, n); None
            without a plant.
        rdd: The step problems' r̈_d (`formulas.assemble`) in [m/s²] (and [rad/s²]),
            (len, m); None with a plant (its records hold the plant's θ̈, not the method's).
        bias: b at each step in [N·m], (len, n), or None.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    inertia: np.ndarray
    desired: np.ndarray
    position_error: np.ndarray
    acceleration_error: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    solve_time_ns: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    state: np.ndarray | None
    dt: float
    status: str = Status.OK
    failure_time: float = float("nan")
    message: str = ""
    wall_time: float = 0.0
    compiled_steps: int = 0
    loop: str = "python"
    jacobian: np.ndarray | None = None
    tau_applied: np.ndarray | None = None
    rdd: np.ndarray | None = None
    bias: np.ndarray | None = None
    multipliers: np.ndarray | None = None

    @property
    def steps(self) -> int:
        """Number of completed control steps."""
        return max(len(self.t) - 1, 0)


def failed_record(n: int, m: int, dt: float, status: str, message: str) -> RunRecord:
    """The record of a run that failed before its first step (n joints, m task rows)."""

    def empty(*shape):
        return np.zeros((0, *shape))

    return RunRecord(
        t=empty(), q=empty(n), qd=empty(n), qdd=empty(n), tau=empty(n), inertia=empty(n, n),
        desired=empty(m), position_error=empty(m), acceleration_error=empty(m), lower=empty(n),
        upper=empty(n), solve_time_ns=np.zeros(0, dtype=np.int64),
        iterations=np.zeros(0, dtype=np.int64), residual=empty(), state=None, dt=dt,
        status=status, failure_time=0.0, message=message,
    )  # fmt: skip


def step_rdd(data, QD, JJ, JD, perr, L: int) -> np.ndarray:
    """The r̈_d of steps 0…L−1 in bulk, as `formulas.assemble` forms it at each step:
    r̈_desired − J̇θ̇ (+ Kp e + Kd(ṙ_desired − Jθ̇)), shape (L, m)."""
    kp, kd = data.scalars[KP], data.scalars[KD]
    rdd = data.acc_d[:L] - JD
    if kp != 0.0 or kd != 0.0:
        rdd = (rdd + kp * perr) + kd * (data.vel_d[:L] - np.einsum("kij,kj->ki", JJ, QD))
    return rdd


def orientation_error(desired: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """World-frame orientation error log3(R_desired R_actualᵀ) in [rad], shape (3,)."""
    return pin.log3(desired @ actual.T)


class Recorder:
    """The preallocated per-step arrays of one run; `store` a row, `finish` the result.

    The loop keeps only what cannot be recomputed (θ, θ̇, θ̈, H, b, J, J̇θ̇, task
    position); torques, errors and bounds are derived in bulk by `finish`.

    Args:
        n: Joints.
        m: Task dimension (3: position, 6: pose).
        N: Steps + 1.
        k_state: Length of the method's recorded state (0: none).
        k_mult: Length of the method's recorded multipliers (0: none).
        k_raw: Length of a built-in backend's raw duals per step (`size.dual_width`): the
            buffer they are copied into as they come, converted by `finish`.
    """

    def __init__(self, n: int, m: int, N: int, k_state: int, k_mult: int = 0, k_raw: int = 0):
        self.X = np.empty((N, 2 * n))  # X[k] = [θ; θ̇] at t_k
        self.QDD = np.empty((N, n))
        self.HH, self.BB = np.empty((N, n, n)), np.empty((N, n))
        self.JJ, self.JD, self.POS = np.empty((N, m, n)), np.empty((N, m)), np.empty((N, m))
        self.ROT = np.empty((N, 3, 3)) if m == 6 else None
        self.SOLVE = np.zeros(N, dtype=np.int64)
        self.ITERS = np.zeros(N, dtype=np.int64)
        self.RESID = np.zeros(N)
        self.k_state = k_state
        self.state = np.full((N, k_state), np.nan) if k_state else None
        #: The state records as the kernels take them (no columns when there is no state).
        self.STATE = self.state if self.state is not None else np.zeros((N, 0))
        self.k_mult = k_mult
        self.MULT = np.full((N, k_mult), np.nan) if k_mult else None
        #: A built-in backend's raw duals of step k (`multipliers_row`) and their layout
        #: (`methods.base.DualLayout`; None: MULT[k] holds the step's multipliers, or NaN).
        self.RAW = np.empty((N, k_raw)) if k_mult and k_raw else None
        self.LAYOUT: list | None = [None] * N if self.RAW is not None else None
        self._raw_width = k_raw
        self._raw_flat = self.RAW.reshape(-1) if self.RAW is not None else None
        #: With a plant (`with_plant`): commanded and applied τ, the plant's θ̈.
        self.TAU = self.TAU_APPLIED = self.QDD_PLANT = None

    def with_plant(self) -> Recorder:
        """Allocate the plant's records (`plant_row`)."""
        N, n = self.QDD.shape
        self.TAU, self.TAU_APPLIED, self.QDD_PLANT = (np.empty((N, n)) for _ in range(3))
        return self

    def plant_row(self, k: int, tau, applied, qdd, tip=None) -> None:
        """Row k of the plant's records: commanded τ, applied τ, the plant's θ̈ and, when
        the controller measured a noisy state, the true tip placement (`tip`, an SE3)."""
        self.TAU[k], self.TAU_APPLIED[k], self.QDD_PLANT[k] = tau, applied, qdd
        if tip is not None:
            if self.ROT is None:
                self.POS[k] = tip.translation
            else:
                self.POS[k, :3], self.POS[k, 3:] = tip.translation, pin.log3(tip.rotation)
                self.ROT[k] = tip.rotation

    def store(self, k: int, terms, qdd: np.ndarray) -> None:
        """Row k of the robot terms and θ̈ (the Python stepper's record)."""
        self.QDD[k] = qdd
        self.HH[k], self.BB[k], self.JJ[k], self.JD[k], self.POS[k] = (
            terms.inertia, terms.bias, terms.jacobian, terms.jdot_qd, terms.position,
        )  # fmt: skip
        if self.ROT is not None:
            self.ROT[k] = terms.rotation

    def diagnostics(self, k: int, checked, solve_ns: int) -> None:
        """Row k of the solve time (the loop's span, in [ns]) and of the method's iterations,
        residual and state (`checked`: what `gate.Gate` returned)."""
        _, _, iterations, residual, state = checked
        self.SOLVE[k], self.ITERS[k], self.RESID[k] = solve_ns, iterations, residual
        if state is not None and self.state is not None:
            self.state[k, : len(state)] = state

    def multipliers_row(self, k: int, mult) -> None:
        """Row k of the multipliers: an array (`gate.Gate.multipliers`), or a built-in
        backend's (`DualLayout`, raw) duals, copied as they come (converted by `finish`)."""
        if type(mult) is tuple:
            layout, raw = mult
            # Into the flat buffer (a 1-D slice costs less than RAW[k, a:b]), or its whole row.
            if type(raw) is tuple:  # the backend's arrays, end to end (`DualLayout.store`)
                flat, o = self._raw_flat, k * self._raw_width
                for (a, b), piece in zip(layout.spans, raw):  # noqa: B905 - as many
                    flat[o + a : o + b] = piece
            elif layout.width == self._raw_width:
                self.RAW[k] = raw
            else:
                o = k * self._raw_width
                self._raw_flat[o : o + layout.width] = raw
            self.LAYOUT[k] = layout
        else:
            self.MULT[k] = mult
            if self.LAYOUT is not None:
                self.LAYOUT[k] = None

    def _converted_multipliers(self, L: int) -> None:
        """MULT's rows of the steps whose raw duals were recorded (`multipliers_row`), by
        their layouts, all steps of a layout at once."""
        if self.LAYOUT is None:
            return
        steps: dict[int, tuple] = {}
        for k, layout in enumerate(self.LAYOUT[:L]):
            if layout is not None:
                steps.setdefault(id(layout), (layout, []))[1].append(k)
        for layout, ks in steps.values():
            rows = np.asarray(ks)
            self.MULT[rows] = layout.convert(self.RAW[rows])

    def finish(self, data, last: int, **outcome) -> RunRecord:
        """The run's `RunRecord` from rows 0…`last`, derived quantities computed in bulk.

        Args:
            data: The run's `setup.LoopData`.
            last: Index of the last recorded step (−1: none).
            outcome: status, failure_time, message, wall_time, compiled_steps, loop.
        """
        n = self.QDD.shape[1]
        L = last + 1
        self._converted_multipliers(L)
        Q, QD = self.X[:L, :n], self.X[:L, n:]
        QDD, HH, BB, JJ, JD = self.QDD[:L], self.HH[:L], self.BB[:L], self.JJ[:L], self.JD[:L]
        tau_applied = None
        if self.TAU is None:
            tau = np.einsum("kij,kj->ki", HH, QDD) + BB
        else:  # with a plant: the command as sent, the motion the plant made
            tau, tau_applied, QDD = self.TAU[:L], self.TAU_APPLIED[:L], self.QDD_PLANT[:L]
        if outcome.get("status") == Status.OK and L:
            # A finite θ̈ (all the loop checks) whose torques overflow, e.g. a plug-in's
            # θ̈ ~ 1e200: the run ends at that step, 'diverged', not 'ok' with inf torques.
            bad = ~(np.isfinite(tau).all(axis=1) & np.isfinite(BB).all(axis=1))
            if bad.any():
                k = int(np.argmax(bad))
                biggest = float(np.abs(QDD[k]).max())
                message = (f"the joint torques τ = Hθ̈ + b overflowed at t = {data.t[k]:.6g} s "
                           f"(|θ̈| up to {biggest:.3g} rad/s²)")  # fmt: skip
                stopped = {**outcome, "status": Status.DIVERGED, "message": message,
                           "failure_time": float(data.t[k])}  # fmt: skip
                return self.finish(data, k - 1, **stopped)
        acc_actual = np.einsum("kij,kj->ki", JJ, QDD) + JD
        perr = data.pos_d[:L] - self.POS[:L]
        if self.ROT is not None and L:
            perr[:, 3:] = [orientation_error(data.rot0, R) for R in self.ROT[:L]]
        rdd = None if self.TAU is not None else step_rdd(data, QD, JJ, JD, perr, L)
        edges = (data.lo_edge, data.hi_edge) if data.use_limits else None
        bounds = run_bounds(Q, QD, edges, data.mu, data.physical)
        lower, upper = bounds if bounds is not None else (np.full((L, n), np.nan),) * 2
        return RunRecord(
            t=data.t[:L],
            q=Q,
            qd=QD,
            qdd=QDD,
            tau=tau,
            inertia=HH,
            desired=data.pos_d[:L],
            position_error=perr,
            acceleration_error=data.acc_d[:L] - acc_actual,
            lower=lower,
            upper=upper,
            solve_time_ns=self.SOLVE[:L],
            iterations=self.ITERS[:L],
            residual=self.RESID[:L],
            state=None if self.state is None else self.state[:L],
            multipliers=None if self.MULT is None else self.MULT[:L],
            dt=data.dt,
            jacobian=JJ,
            tau_applied=tau_applied,
            rdd=rdd,
            bias=BB,
            **outcome,
        )
