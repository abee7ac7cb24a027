"""The simulation loop (`simulate`) and its records (`RunRecord`).

Modules, dependencies one way: `loop` → `steppers` → {`kernels` → `formulas`,
`formulas`, `gate`, `records`, `setup`} → `torqueopt_cli.core.limits`; `size` estimates a
run's memory before it starts.
"""

from torqueopt_cli.simulation.gate import checked_solution, kernel_is_its_own
from torqueopt_cli.simulation.loop import simulate
from torqueopt_cli.simulation.records import RunRecord, failed_record, orientation_error
from torqueopt_cli.simulation.setup import REACH_TOLERANCE
from torqueopt_cli.simulation.size import TIMESERIES_BYTES_PER_VALUE, RunSize
from torqueopt_cli.simulation.steppers import check_rank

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
