"""The robot models against independent identities."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_state

from torqueopt_cli.core.robots import load_robot, panda_urdf
from torqueopt_cli.core.robots.puma560 import DH, GEAR_RATIO, MOTOR_INERTIA
from torqueopt_cli.exceptions import RobotError


def dh_tip(q: np.ndarray) -> np.ndarray:
    """Tool-tip position by multiplying the standard DH transforms by hand."""
    T = np.eye(4)
    for (a, d, alpha, _, _), theta in zip(DH, q, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        T = T @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0, sa, ca, d],
                [0, 0, 0, 1],
            ]
        )
    return T[:3, 3]


def test_geometry_at_zero_matches_table_one(puma):
    # At θ = 0: x = a2 + a3, y = −d3, z = d4 + d6 (DH chain of Table I by hand).
    expected = np.array([0.4318 + 0.0203, -0.15005, 0.4318 + 0.25625])
    np.testing.assert_allclose(puma.tip_position(np.zeros(6)), expected, atol=1e-12)
    np.testing.assert_allclose(dh_tip(np.zeros(6)), expected, atol=1e-12)


def test_geometry_random_matches_dh_chain(puma):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, _ = random_state(puma, rng)
        np.testing.assert_allclose(puma.tip_position(q), dh_tip(q), atol=1e-12)


def test_limits_are_table_one(puma):
    np.testing.assert_array_equal(puma.lower, DH[:, 3])
    np.testing.assert_array_equal(puma.upper, DH[:, 4])


def test_inertia_symmetric_positive_definite(puma):
    rng = np.random.default_rng(0)
    for _ in range(50):
        q, qd = random_state(puma, rng)
        H = puma.terms(q, qd).inertia
        np.testing.assert_allclose(H, H.T, atol=0)
        assert np.linalg.eigvalsh(H).min() > 0


def test_rotor_inertia_on_the_diagonal():
    q = np.random.default_rng(1).uniform(-1, 1, 6)
    with_rotor = load_robot("puma560").terms(q, np.zeros(6)).inertia
    without = load_robot("puma560", rotor_inertia=False).terms(q, np.zeros(6)).inertia
    np.testing.assert_allclose(with_rotor - without, np.diag(MOTOR_INERTIA * GEAR_RATIO**2))


def test_jacobian_and_drift_match_finite_differences(puma):
    rng = np.random.default_rng(2)
    for _ in range(20):
        q, qd = random_state(puma, rng)
        terms = puma.terms(q, qd)
        h = 1e-6
        vel = (puma.tip_position(q + h * qd) - puma.tip_position(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(terms.jacobian @ qd, vel, atol=1e-8)
        # Along q(s) = q + s·qd the tip acceleration is exactly J̇θ̇.
        h = 1e-4
        acc = (
            puma.tip_position(q + h * qd) - 2 * puma.tip_position(q) + puma.tip_position(q - h * qd)
        ) / h**2
        np.testing.assert_allclose(terms.jdot_qd, acc, atol=2e-6)
        # Columns of J against finite differences per joint.
        for j in range(6):
            e = np.zeros(6)
            e[j] = 1e-6
            col = (puma.tip_position(q + e) - puma.tip_position(q - e)) / 2e-6
            np.testing.assert_allclose(terms.jacobian[:, j], col, atol=1e-8)


def test_bias_is_rnea_at_zero_acceleration(puma):
    rng = np.random.default_rng(4)
    for _ in range(10):
        q, qd = random_state(puma, rng)
        rnea = pin.rnea(puma.model, puma.model.createData(), q, qd, np.zeros(6))
        np.testing.assert_allclose(puma.terms(q, qd).bias, rnea, atol=1e-12)


def test_energy_identities(puma):
    """θ̇ᵀc = ½θ̇ᵀḢθ̇ (passivity) and g = ∂V/∂θ (potential energy), by finite differences."""
    rng = np.random.default_rng(5)
    data = puma.model.createData()
    for _ in range(10):
        q, qd = random_state(puma, rng)
        terms = puma.terms(q, qd)
        g = puma.terms(q, np.zeros(6)).bias
        c = terms.bias - g
        h = 1e-6
        Hdot = (puma.terms(q + h * qd, qd).inertia - puma.terms(q - h * qd, qd).inertia) / (2 * h)
        np.testing.assert_allclose(qd @ c, 0.5 * qd @ Hdot @ qd, rtol=1e-6, atol=1e-8)
        grad = np.zeros(6)
        for j in range(6):
            e = np.zeros(6)
            e[j] = h
            grad[j] = (
                pin.computePotentialEnergy(puma.model, data, q + e)
                - pin.computePotentialEnergy(puma.model, data, q - e)
            ) / (2 * h)
        np.testing.assert_allclose(g, grad, atol=1e-6)


def test_panda_position_and_pose_tasks():
    for task, m in (("position", 3), ("pose", 6)):
        robot = load_robot("panda", task=task)
        assert robot.n == 7 and robot.m == m
        q = 0.5 * (robot.lower + robot.upper)
        terms = robot.terms(q, np.zeros(7))
        assert terms.jacobian.shape == (m, 7)
        assert np.linalg.matrix_rank(terms.jacobian) == m


def test_urdf_path_and_bad_inputs(tmp_path):
    robot = load_robot(panda_urdf(), tip_frame="panda_link7")
    assert robot.tip_frame == "panda_link7"
    with pytest.raises(RobotError, match="tip_frame"):
        load_robot(panda_urdf())
    with pytest.raises(RobotError, match="frame not in the model"):
        load_robot(panda_urdf(), tip_frame="no_such_frame")
    with pytest.raises(RobotError, match="does not exist"):
        load_robot(tmp_path / "missing.urdf", tip_frame="x")
    with pytest.raises(RobotError, match="unknown robot"):
        load_robot("puma561")
    (tmp_path / "folder.urdf").mkdir()  # it said "does not exist"
    with pytest.raises(RobotError, match="is a folder, not a URDF file"):
        load_robot(tmp_path / "folder.urdf", tip_frame="x")


def test_a_urdf_that_is_not_xml_is_one_message_with_the_reason(tmp_path, capfd):
    # urdfdom printed its reason as two lines of its own on stderr, beside torqueopt's error.
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='r'>\n  <link name='a'>\n</robot>\n")
    with pytest.raises(RobotError) as info:
        load_robot(bad, tip_frame="x")
    assert "cannot parse URDF: not well-formed XML (mismatched tag: line 3" in str(info.value)
    assert capfd.readouterr().err == ""
