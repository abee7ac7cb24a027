"""The simulation loop (`simulate`) and its records (`RunRecord`).

Modules, dependencies one way: `loop` → `steppers` → {`kernels` → `formulas`,
`formulas`, `records`, `setup`} → `torqueopt_cli.limits`.
"""

from .loop import simulate
from .records import RunRecord, orientation_error
from .setup import REACH_TOLERANCE
from .steppers import check_rank

__all__ = ["REACH_TOLERANCE", "RunRecord", "check_rank", "orientation_error", "simulate"]
