"""The metrics of a run (`runner/metrics.py`): limit usage, self-motion speed, joint drift."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import _plan, _rows, tiny

from torqueopt_cli.methods.base import Method, StepSolution
from torqueopt_cli.runner.metrics import VIOLATION_RTOL, limit_usage


def rng_problem_jacobians(k):
    return np.random.default_rng(5).normal(size=(k, 3, 6))


def test_limit_usage_on_a_case_built_to_violate():
    t = np.arange(5) * 0.1
    values = np.array([[0.5, -1.0], [1.0, -1.5], [2.5, 0.0], [0.0, 1.0], [1.0, 3.0]])
    out = limit_usage(values, np.array([2.0, np.inf]), t)
    assert out == {"ratio": 1.25, "violation": 0.5, "first": pytest.approx(0.2)}
    at_limit = limit_usage(np.array([[2.0 * (1 + VIOLATION_RTOL / 2)]]), np.array([2.0]), t[:1])
    assert at_limit["violation"] == 0.0 and np.isnan(at_limit["first"])  # within tolerance
    none = limit_usage(values, np.full(2, np.inf), t)
    assert all(np.isnan(v) for v in none.values())


def test_self_motion_speed_is_the_null_space_part_of_the_joint_velocity():
    from torqueopt_cli.runner.metrics import self_motion_speed

    J = rng_problem_jacobians(5)
    null = np.array([np.linalg.svd(j)[2][-1] for j in J])  # unit vectors with Jv = 0
    seen = np.array([j.T @ np.array([1.0, -2.0, 0.5]) for j in J])  # in the row space
    assert self_motion_speed(seen, J) < 1e-12
    assert self_motion_speed(3.0 * null + seen, J) == pytest.approx(3.0, rel=1e-12)
    assert np.isnan(self_motion_speed(seen, None))


def test_joint_drift_is_measured_on_closed_paths_only():
    closed = tiny(simulation={"dt": 0.01},
                  scenarios=[{"name": "circle", "trajectory": {"kind": "circle", "radius": 0.05,
                                                               "duration": 1.0}}])  # fmt: skip
    rows = _rows(_plan(closed))
    drift = rows["pseudoinverse"].row["joint_drift_rad"]
    rec = rows["pseudoinverse"].record
    assert drift == pytest.approx(float(np.linalg.norm(rec.q[-1] - rec.q[0])))
    assert np.isnan(_rows(_plan(tiny()))["pseudoinverse"].row["joint_drift_rad"])  # a line


class _Huge(Method):
    """A plug-in returning a finite but absurd θ̈ (it ignores its problem)."""

    name = "huge_qdd_test"
    description = "returns θ̈ = value on every joint"
    uses_bounds = False
    value = 1e200

    def reset(self, n, m):
        pass

    def solve(self, problem, commit=True):
        return StepSolution(np.full(problem.n, self.value), 0)


@pytest.mark.parametrize(
    ("value", "status"), [(1e200, "diverged"), (1e140, "ok")], ids=["overflows", "huge"]
)
def test_a_finite_but_absurd_acceleration_is_measured_or_stops_as_diverged(value, status):
    # θ̈ = 1e200 gave status ok with NaN torques (a ValueError traceback from the optimality
    # conditions' NNLS for a longer run); θ̈ = 1e140: an infinite RMS torque of finite torques.
    from torqueopt_cli import api

    cls = type("Huge", (_Huge,), {"value": value})
    api.register_method(cls, replace=True)
    try:
        data = tiny(simulation={"dt": 0.05, "duration": 0.3}, methods=[{"name": cls.name}])
        row = api.run(data).summary.iloc[0]
    finally:
        api.unregister_method(cls.name)
    assert row["status"] == status, row["message"]
    if status == "diverged":
        assert "torques τ = Hθ̈ + b overflowed at t = 0.05 s" in row["message"]
        assert row["failure_time_s"] == 0.05
    for col in ("rms_torque_Nm", "peak_torque_Nm", "max_joint_speed_rad_s"):
        assert np.isfinite(row[col]), (col, row[col])
    assert row["rms_torque_Nm"] <= row["peak_torque_Nm"]
    if status == "ok":
        assert row["torque_cost"] == np.inf  # ½τᵀH⁻¹τ ~ 1e558: beyond float, not NaN
