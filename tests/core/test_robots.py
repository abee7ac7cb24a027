"""The robot models (`core/robots/`) against independent identities; their limits and joint
counts."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import ROBOT_TOML, _chain_urdf, _text_config, one_error_line, random_state, runner

from torqueopt_cli.cli import app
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


@pytest.mark.parametrize(
    ("joints", "task", "expected"),
    [
        (0, "position", "has no movable joints, fewer than the 3 coordinates of a position task"),
        (2, "position", "has 2 movable joints, fewer than the 3 coordinates of a position task"),
        (4, "pose", "has 4 movable joints, fewer than the 6 coordinates of a pose task"),
    ],
)
def test_a_robot_with_too_few_joints_is_refused_at_validation(tmp_path, joints, task, expected):
    (tmp_path / "arm.urdf").write_text(_chain_urdf(joints, "arm"))
    path = _text_config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task=task))
    sweep = _text_config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task=task)
                    + "[sweep.grid]\n'feedback.kp' = [0, 1]\n", "sweep.toml")  # fmt: skip
    for args in (["validate", str(path)], ["run", str(path), "-o", str(tmp_path / "o")],
                 ["validate", str(sweep)]):  # fmt: skip
        error = one_error_line(runner.invoke(app, args))
        assert f"{args[1]}: robot.name: robot 'arm' {expected}" in error
    assert not (tmp_path / "o").exists()


def test_a_robot_with_enough_joints_runs(tmp_path):
    (tmp_path / "arm.urdf").write_text(_chain_urdf(4, "arm"))
    path = _text_config(tmp_path, ROBOT_TOML.format(urdf="arm.urdf", task="position"))
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 0, result.output


def test_robot_limits_are_the_defaults():
    panda = load_robot("panda")
    np.testing.assert_array_equal(panda.velocity_max, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_array_equal(panda.effort_max, [87.0] * 4 + [12.0] * 3)
    puma = load_robot("puma560")
    np.testing.assert_array_equal(puma.effort_max, [97.6, 186.4, 89.4, 24.2, 20.1, 21.3])
    assert not np.isfinite(puma.velocity_max).any()  # none given for the PUMA 560
