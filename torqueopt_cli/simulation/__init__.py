"""The simulation loop (`simulate`) and its records (`RunRecord`).

Modules, dependencies one way: `loop` → `steppers` → {`kernels` → `formulas`,
`formulas`, `gate`, `records`, `setup`} → `torqueopt_cli.limits`; `size` estimates a
run's memory before it starts.
"""

from .gate import checked_solution, kernel_is_its_own
from .loop import simulate
from .records import RunRecord, failed_record, orientation_error
from .setup import REACH_TOLERANCE
from .size import TIMESERIES_BYTES_PER_VALUE, RunSize
from .steppers import check_rank

__all__ = [
    "REACH_TOLERANCE",
    "TIMESERIES_BYTES_PER_VALUE",
    "RunRecord",
    "RunSize",
    "check_rank",
    "checked_solution",
    "failed_record",
    "kernel_is_its_own",
    "orientation_error",
    "simulate",
]
