"""The position law of a run (`joint_limits.law`): the paper's (8) against Del Prete's viability
bounds on a fast Panda line, for a QP backend and the dual network."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import READY, _plan, _rows

#: Franka's datasheet θ̈max [rad/s²].
PANDA_ACC = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]


def _line(law: str) -> dict:
    """The Panda's 25 cm line in 2 s (configs/limits/panda_line_viability.toml), position,
    velocity, acceleration and torque limits on, run to 1.2 s: under (8) joint 6 passes its
    upper limit from 1.15 s on."""
    return {
        "name": f"line_{law}",
        "robot": {"name": "panda"},
        "simulation": {"dt": 1e-3, "q0": READY, "duration": 1.2},
        "joint_limits": {"enabled": True, "reference": "midpoint", "law": law},
        "velocity_limits": {"enabled": True, "kappa": 200.0},
        "acceleration_limits": {"enabled": True, "max": PANDA_ACC},
        "torque_limits": {"enabled": True},
        "scenarios": [{"name": "line", "trajectory": {"kind": "line", "length": 0.25,
                                                      "duration": 2.0}}],
        "methods": [{"name": "qp:daqp"}, {"name": "dual_network", "warm_start": True}],
    }  # fmt: skip


@pytest.fixture(scope="module")
def runs():
    return {law: _rows(_plan(_line(law))) for law in ("paper", "viability")}


def _ratios(res, robot):
    rec = res.record
    pos = np.maximum(rec.q - robot.upper, robot.lower - rec.q).max()
    vel = np.max(np.abs(rec.qd) / robot.velocity_max)
    acc = np.max(np.abs(rec.qdd) / np.array(PANDA_ACC))
    return pos, vel, acc


@pytest.mark.parametrize("method", ["qp:daqp", "dual_network"])
def test_the_paper_law_lets_a_joint_pass_its_limit_at_speed(runs, method):
    row = runs["paper"][method].row
    # It runs through, past a position limit it was meant to hold: not a success.
    assert row["status"] == "violated", row["message"]
    assert "position" in row["violated_limits"].split(", ")
    assert row["limit_violation_rad"] > 0.01


@pytest.mark.parametrize("method", ["qp:daqp", "dual_network"])
def test_the_viability_law_holds_position_velocity_and_acceleration_limits(runs, method):
    from torqueopt_cli.core.robots import load_robot

    res = runs["viability"][method]
    assert res.row["limit_violation_rad"] == 0
    if method.startswith("qp:"):
        assert res.row["status"] == "ok", res.row["message"]
    else:  # ran through; its lag beyond θ̇max and θ̈max is judged (no position among them)
        assert res.row["status"] == "violated", res.row["message"]
        assert "position" not in res.row["violated_limits"]
    pos, vel, acc = _ratios(res, load_robot("panda"))
    assert pos <= 1e-9
    if method.startswith("qp:"):  # the QP meets its bounds to rounding
        assert vel <= 1 + 1e-9 and acc <= 1 + 1e-9
    else:  # the network lags them: θ̈ up to 1.7e-4 beyond θ̈max (in (8)'s run too), and
        # (θ̇max − θ̇)/dt leaves no margin for that lag in θ̇ (κ = 200 < 1/dt does)
        assert vel <= 1 + 1e-5 and acc <= 1 + 1e-3
