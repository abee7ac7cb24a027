"""`PlantStepper`: the Python step with a torque-level plant between the method and the update.

The method gets its step problem from the controller's model at the *measured* state; its
θ̈ becomes the command τ = Ĥθ̈ + b̂ (the controller's H and b at that state), the plant
(`torqueopt_cli.core.plant.Plant`) applies it to its own model at the *true* state, and the
integrator advances the true state with the plant's θ̈ (rk4: the controller, the method and
the plant at each stage). Only runs with a ``[plant]`` take this stepper; every other run
keeps its stepper unchanged.

`CompiledPlantStepper`: the same step for a method with a built-in kernel (Euler, a
position task): the Pinocchio pass at the measured state, one kernel call for the assembly,
the method and the command (`kernels.loop_entries(id).plant`), the plant's forward dynamics through
Pinocchio's ABA from Python (`Plant.acceleration`), one kernel call for the records and the
update (`kernels.plant_commit`); any step it declines runs on `PlantStepper`.
"""

from __future__ import annotations

import numpy as np

from torqueopt_cli.core.plant import Plant
from torqueopt_cli.exceptions import Status
from torqueopt_cli.simulation import formulas
from torqueopt_cli.simulation.formulas import NONFINITE_QDD, NONFINITE_STATE
from torqueopt_cli.simulation.records import Recorder
from torqueopt_cli.simulation.setup import LoopData
from torqueopt_cli.simulation.steppers import (
    CompiledStepper,
    PythonStepper,
    Stop,
    _clock,
    compiled_loop_off,
    diverged,
    stop_of,
)


class PlantStepper(PythonStepper):
    """The reference step with the plant in the loop (any method, task and integrator).

    Args:
        plant: The run's plant (fresh: its noise starts at the seed).
        (the rest): As `PythonStepper`'s.
    """

    loop = "python"

    def __init__(self, robot, method, data: LoopData, rec: Recorder, profile, who: str,
                 f, plant: Plant):  # fmt: skip
        super().__init__(robot, method, data, rec, profile, who, f)
        self.plant = plant

    def _command(self, x: np.ndarray, terms, qdd: np.ndarray) -> np.ndarray:
        """The plant's θ̈ at the true state x under τ = Ĥθ̈ + b̂ (the controller's terms)."""
        return self.plant.acceleration(x, terms.inertia @ qdd + terms.bias)

    def step(self, k: int) -> bool:
        d, rec, prof, plant = self.data, self.rec, self.profile, self.plant
        if prof is not None:
            prof[k, 0] = _clock()
        xk = rec.X[k]
        n = d.n
        terms, sol, t0, t1 = self._solved(k, plant.measure(xk, True))  # what it sees
        qdd = sol[0]
        if not self.f.finite(qdd):
            raise diverged(NONFINITE_QDD, k, d)
        rec.store(k, terms, qdd)
        rec.diagnostics(k, sol, t1 - t0)
        tau = terms.inertia @ qdd + terms.bias
        acc = plant.acceleration(xk, tau)
        rec.plant_row(k, tau, plant.applied, acc, plant.tip(xk[:n]) if plant.noisy else None)
        if not self.f.finite(acc):
            raise Stop(Status.DIVERGED, "the plant's joint accelerations became non-finite",
                       d.t_list[k], k - 1)  # fmt: skip
        if d.euler or k == d.steps:
            code = self.f.euler_advance(k, rec.X, acc, d.dt)
        else:
            code = self._rk4(k, xk, acc)
        if prof is not None:
            prof[k, 4] = _clock()
        if code:
            raise diverged(NONFINITE_STATE, k, d)
        return True

    def _rk4(self, k: int, xk: np.ndarray, acc: np.ndarray) -> int:
        """Classical RK4 from step k with the plant's θ̈ as the slope of every stage."""
        d, plant = self.data, self.plant
        XS, ACC, h, n = self.XS, self.ACC, d.dt, d.n
        XS[0], ACC[0] = xk, acc
        t_mid = d.t_list[k] + 0.5 * h
        for s in (1, 2, 3):
            self.f.rk4_stage_state(s - 1, XS, ACC, h)
            row, half, frac = formulas.rk4_stage_row(s, k)
            pos, vel, acc_d = d.mid if half else (d.pos_d, d.vel_d, d.acc_d)
            xs = XS[s]
            try:
                xm = plant.measure(xs, False)  # this step's noise sample
                terms = self.robot_terms(xm[:n], xm[n:], False)
                prob = self.problem(xm.copy(), terms, t_mid if half else d.t_list[k + 1],
                                    frac * h, pos[row], vel[row], acc_d[row])  # fmt: skip
                out = self.solve(prob, False)[0]  # checked: finite θ̈ of the right shape
                ACC[s] = self._command(xs, terms, out)
            except Exception as exc:  # step k's records stand; the run ends here
                raise stop_of(exc, d.t_list[k], k) from None
        return 0 if self.f.rk4_combine(XS, ACC, h, self.rec.X[k + 1]) else NONFINITE_STATE


class CompiledPlantStepper(CompiledStepper):
    """The plant step around the method's kernel (built-in ids, Euler, a position task).

    A step it declines (the first, an unreachable point, the kernel's fallback, a non-finite
    value) returns False with the method's state handed back and the plant's noise sample
    held (`Plant.hold`): `PlantStepper` redoes it from what this step saw.

    Args:
        plant: The run's plant (shared with the `PlantStepper` of the run).
        (the rest): As `CompiledStepper`'s.
    """

    def __init__(self, robot, data: LoopData, rec: Recorder, profile, compiled, kernels,
                 who: str, plant: Plant):  # fmt: skip
        super().__init__(robot, data, rec, profile, compiled, kernels, who)
        self.plant = plant
        self.solve_k = kernels.loop_entries(int(compiled.kernel)).plant
        self.commit_k = kernels.plant_commit
        n = data.n
        self.qdd, self.tau = np.empty(n), np.empty(n)
        self.s_out, self.i_out = np.empty_like(compiled.state), np.empty_like(compiled.istate)
        self.unrecorded = self.tmax.size  # a network's row neurons are not recorded

    def step(self, k: int) -> bool:
        d, rec, prof, c, plant = self.data, self.rec, self.profile, self.c, self.plant
        if not k or k == d.k_unreachable:
            if self.loaded:
                self.hand_back(k)
            return False
        if prof is not None:
            prof[k, 0] = _clock()
        if not self.loaded:
            self._load(k)
        n, X = d.n, rec.X
        xk = X[k]
        xm = plant.measure(xk, True)  # what the controller sees
        oMf, jac, acc = self.pinocchio_pass(xm[:n], xm[n:])
        H, nle = self.robot_data.M.T, self.robot_data.nle
        t0 = _clock()
        qdd, tau, s_out, i_out = self.qdd, self.tau, self.s_out, self.i_out
        try:
            code, iterations, residual = self.solve_k(
                self.kernel, k, xm, H, nle, jac, acc.linear, oMf.translation, d.path, d.edges,
                d.scalars, self.tmax, c.params, c.state, c.istate, qdd, tau, s_out, i_out,
                self.stamps,
            )  # fmt: skip
        except Exception as exc:  # a kernel that fails to compile or run
            compiled_loop_off(exc)
            code, self.off = 1, True
        t1 = _clock()
        if not code:
            qdd_plant = plant.acceleration(xk, tau)  # Pinocchio's ABA on the plant's model
            assembled, solved = ((int(self.stamps[0]), int(self.stamps[1])) if self.shared_clock
                                 else (t1, t1))  # fmt: skip
            code = self.commit_k(k, X, H, nle, jac, acc.linear, oMf.translation, qdd, tau,
                                 plant.applied, qdd_plant, d.dt, solved - t0, iterations,
                                 residual, c.state, c.istate, s_out, i_out, self.unrecorded,
                                 rec.QDD, rec.HH, rec.BB, rec.JJ, rec.JD, rec.POS, rec.TAU,
                                 rec.TAU_APPLIED, rec.QDD_PLANT, rec.SOLVE, rec.ITERS, rec.RESID,
                                 rec.STATE)  # fmt: skip
        if code:  # nothing committed: the Python step redoes it from the same measurement
            plant.hold()
            self.hand_back(k)
            return False
        if plant.noisy:  # the true tip, as `PlantStepper` records it
            rec.POS[k] = plant.tip(xk[:n]).translation
        if prof is not None:
            prof[k, 1], prof[k, 2], prof[k, 3], prof[k, 4] = t0, assembled, solved, _clock()
        self.pending += 1
        return True

    def _load(self, k: int) -> None:
        """The method's state into the kernel's arrays (`CompiledStep.load`)."""
        try:
            self.c.load()
        except Exception as exc:  # a plug-in's bug costs its own row
            why = f"{self.who}: CompiledStep.load raised {type(exc).__name__}: {exc}"
            raise Stop(Status.ERROR, why, self.data.t_list[k], k - 1) from None
        self.loaded = True
