"""The memory a run takes, estimated before it starts (`RunSize`)."""

from __future__ import annotations

from dataclasses import dataclass

#: Bytes per time-series value while it is written, by format (`store.timeseries.timeseries_bytes`).
#: CSV: the frame's float (8 B), the value as a Python float in the writer's column lists
#: (32 B) and its text (up to 24 characters, ~18 on average) in the CSV text and its copies;
#: measured 65–70 B. Parquet: the frame's float and the compressed file in Arrow's memory pool
#: and as Python bytes; measured ~12 B (traced Python memory plus the pool's peak).
TIMESERIES_BYTES_PER_VALUE = {"csv": 80, "parquet": 16}
#: Steps per batch of the optimality conditions (`optimality.CHUNK`, the same number).
CONDITIONS_CHUNK = 128


def multiplier_count(records: bool, n: int, m: int, rows: bool, plant: bool) -> int:
    """Multipliers a run records per step (`StepSolution.multipliers`): n + m, and + n
    torque rows where the method gets them; 0 for a method that records none
    (`Method.records_multipliers`) and with a plant (whose records hold the plant's θ̈,
    not the method's)."""
    return 0 if not records or plant else n + m + (n if rows else 0)


def dual_width(k_mult: int, n: int, m: int, rows: bool) -> int:
    """Raw duals a run keeps per step for a built-in QP backend to convert after the run
    (`records.Recorder.RAW`): the widest backend's, m + 2n + 2p (quadprog's λ, piqp's y and
    lower and upper z of the box and the rows; p = n torque rows where the method gets
    them); 0 for a run that records no multipliers (k_mult 0)."""
    return m + 2 * n + (2 * n if rows else 0) if k_mult else 0


@dataclass(frozen=True)
class RunSize:
    """What sets the memory one run takes (see `bytes`).

    Attributes:
        n: Joints.
        m: Task coordinates.
        state: Recorded method state per step (`Method.state_size`).
        steps: Control steps (the records have ``steps + 1`` rows).
        rk4: The rk4 integrator (the path at the half steps is kept too).
        limits: Joint limits on (ξ± columns in the time series).
        plant: A torque-level plant (commanded and applied τ, the plant's θ̈ recorded).
        multipliers: Recorded KKT multipliers per step (`multiplier_count`).
        duals: Raw duals kept per step for their conversion after the run (`dual_width`).
    """

    n: int
    m: int
    state: int
    steps: int
    rk4: bool = False
    limits: bool = True
    plant: bool = False
    multipliers: int = 0
    duals: int = 0

    def floats_per_step(self) -> int:
        """8-byte values per record row that `simulate` and the metrics hold at their peak.

        Counted from `setup.prepare_loop` and `records.Recorder`: every array of length steps + 1
        of a run, live until
        the metrics are computed (the records are views of them).
        """
        n, m, pose = self.n, self.m, self.m == 6
        loop = (
            1  # t
            + 4  # t as a Python list: a float object and its slot (32 B)
            + 3 * m  # desired position, velocity, acceleration
            + (9 if pose else 0)  # a pose task: their 3-column form, while padded to 6
            + 3 * n  # the state X = [θ; θ̇] and θ̈
            + n * n
            + n  # H, b
            + m * n
            + 2 * m  # J, J̇θ̇, task position
            + 3 * m  # the path stacked (`setup.LoopData.path`)
            + (9 if pose else 0)  # a pose task: the tip rotations
            + 3  # solve time, iterations, residual
            + self.state
            + self.multipliers
            + (self.duals + 1 if self.duals else 0)  # and the layout's reference
            + 1  # distance of the desired point from the base
        )
        if self.plant:
            loop += 3 * n
        if self.rk4:
            loop += 6 * m  # the path at the half steps (and its stacked form)
        # Derived in bulk: τ, Jθ̈ + J̇θ̇, position and acceleration errors, ξ± (and one
        # temporary), then the metrics' temporaries (limit excess and margin, error norms).
        derived = 3 * n + 3 * m + 2 * n + 2
        # The optimality conditions (`optimality.step_conditions`): r̈_d and its temporary,
        # then per step the primal, dual, gap, cost, cost error, the feasible flag and the
        # constrained steps' indices.
        conditions = 2 * m + 7
        return loop + derived + conditions

    def conditions_workspace(self) -> int:
        """8-byte values of `optimality.step_conditions`' batch of `CHUNK` steps at its peak:
        G (box and torque rows, 4n² a step), h, slacks, multipliers and flags (4n each),
        the QR of Jᵀ (n² + nm), the KKT systems ((n + m)²) and a dozen n-vectors."""
        n, m = self.n, self.m
        return CONDITIONS_CHUNK * (5 * n * n + 16 * n + n * m + (n + m) ** 2 + 14 * n)

    def timeseries_columns(self) -> int:
        """Columns of the run's time series (`store.timeseries.timeseries_frame`)."""
        limits = 2 * self.n if self.limits else 0
        plant = self.n if self.plant else 0  # the applied torques
        return 1 + 4 * self.n + 3 * self.m + limits + 3 + self.state + plant

    def bytes(self, timeseries: bool = False, fmt: str = "parquet") -> int:
        """Estimated peak memory of the run's records in [B] (an upper estimate, ~10 % over).

        Args:
            timeseries: The time series is written (`TIMESERIES_BYTES_PER_VALUE`).
            fmt: Its format, ``"parquet"`` or ``"csv"``.
        """
        rows = self.steps + 1
        total = 8 * (self.floats_per_step() * rows + self.conditions_workspace())
        if timeseries:
            total += TIMESERIES_BYTES_PER_VALUE[fmt] * self.timeseries_columns() * rows
        return total
