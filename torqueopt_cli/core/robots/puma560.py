"""The PUMA 560 with a long tool, built in Pinocchio from its DH table.

The robot of Zhang & Wang's Section V, with the joint ranges of their Table I
(docs/paper.md).

Standard DH: the transform from frame i-1 to frame i is
Rz(θᵢ)·Tz(dᵢ)·Tx(aᵢ)·Rx(αᵢ). Pinocchio joint i sits at the origin of DH frame
i-1 and rotates about its z axis, so the placement of joint i+1 in joint i is
the fixed part Tz(dᵢ)·Tx(aᵢ)·Rx(αᵢ), which is also where DH frame i (where the
inertial parameters are given) sits in joint i.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

# i: a [m], d [m], alpha [rad], theta_min, theta_max [rad]  (ranges: Zhang & Wang, Table I)
DH = np.array(
    [
        [0.0, 0.0, np.pi / 2, -2.775, 2.775],
        [0.4318, 0.0, 0.0, -3.892, 0.750],
        [0.0203, 0.15005, -np.pi / 2, -0.905, 4.049],
        [0.0, 0.4318, np.pi / 2, -1.919, 2.967],
        [0.0, 0.0, -np.pi / 2, -1.745, 1.745],
        [0.0, 0.25625, 0.0, -4.625, 4.625],
    ]
)
#: Per-joint torque limits τmax [N·m]: the PUMA 560 torque ranges of the torque-optimisation
#: literature (Hollerbach & Suh's weighting; `null_space.torque_ranges` in
#: docs/configuration.md), the default set of `[torque_limits]` for this robot. No velocity
#: limits are given.
TORQUE_RANGES = np.array([97.6, 186.4, 89.4, 24.2, 20.1, 21.3])
# i: mass [kg], centre of mass r in DH frame i [m], Ixx, Iyy, Izz about the CoM [kg·m²]
INERTIAL = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.35, 0.0],
        [17.4, -0.3638, 0.006, 0.2275, 0.13, 0.524, 0.539],
        [4.8, -0.0203, -0.0141, 0.070, 0.066, 0.086, 0.0125],
        [0.82, 0.0, 0.019, 0.0, 1.8e-3, 1.3e-3, 1.8e-3],
        [0.34, 0.0, 0.0, 0.0, 0.3e-3, 0.4e-3, 0.3e-3],
        [0.09, 0.0, 0.0, 0.032, 0.15e-3, 0.15e-3, 0.04e-3],
    ]
)
MOTOR_INERTIA = np.array([200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6])  # Jm [kg·m²]
GEAR_RATIO = np.array([-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686])  # G
GRAVITY = 9.81  # [m/s²] along −z of the base
TIP_FRAME = "tool_tip"


def dh_fixed(a: float, d: float, alpha: float) -> pin.SE3:
    """The constant part Tz(d)·Tx(a)·Rx(α) of one standard DH transform."""
    rot = pin.utils.rotate("x", alpha)
    # Tz(d)·Tx(a) translates by (a, 0, d) in the rotated-by-θ frame; Rx(α) comes last.
    return pin.SE3(rot, np.array([a, 0.0, d]))


def build_puma560(rotor_inertia: bool = True) -> pin.Model:
    """Build the PUMA 560 model of Zhang & Wang's Section V (long tool, Table I ranges).

    Args:
        rotor_inertia: Add Jm·G² to the diagonal of H (``model.armature``).

    Returns:
        A Pinocchio model with six revolute joints, Table I limits and an
        operational frame ``tool_tip`` at the origin of DH frame 6.
    """
    model = pin.Model()
    model.name = "puma560"
    model.gravity = pin.Motion(np.array([0.0, 0.0, -GRAVITY]), np.zeros(3))
    parent = 0
    placement = pin.SE3.Identity()
    lower, upper = [], []
    for i in range(6):
        a, d, alpha, qmin, qmax = DH[i]
        joint = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}")
        fixed = dh_fixed(a, d, alpha)
        mass, cx, cy, cz, ixx, iyy, izz = INERTIAL[i]
        inertia_in_dh = pin.Inertia(mass, np.array([cx, cy, cz]), np.diag([ixx, iyy, izz]))
        model.appendBodyToJoint(joint, fixed.act(inertia_in_dh), pin.SE3.Identity())
        model.addFrame(pin.Frame(f"link{i + 1}", joint, fixed, pin.FrameType.BODY))
        lower.append(qmin)
        upper.append(qmax)
        parent, placement = joint, fixed
    model.addFrame(pin.Frame(TIP_FRAME, parent, placement, pin.FrameType.OP_FRAME))
    model.lowerPositionLimit = np.array(lower)
    model.upperPositionLimit = np.array(upper)
    model.effortLimit = TORQUE_RANGES.copy()
    if rotor_inertia:
        model.armature = MOTOR_INERTIA * GEAR_RATIO**2
    return model
