"""The robot object: a Pinocchio model with a tool-tip frame and a task.

`Robot.terms` runs the Pinocchio computations once per control step and
returns every quantity the methods need (in the style of pink's
`Configuration`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from torqueopt_cli.exceptions import RobotError

TASKS = {"position": 3, "pose": 6}


class RobotTerms(NamedTuple):
    """Kinematic and dynamic terms of one robot state.

    Attributes:
        position: Task coordinates, shape (m,): tool-tip position in [m]
            (and, for a pose task, the rotation vector log3(R) in [rad]).
        rotation: Tool-tip orientation in the base frame, shape (3, 3); pose tasks
            only (None for a position task, to keep the per-step cost down).
        jacobian: Task Jacobian J, shape (m, n), base-frame axes.
        jdot_qd: Drift acceleration J̇θ̇, shape (m,), in [m/s²] (and [rad/s²]).
        inertia: Joint-space inertia H including rotor inertia, shape (n, n).
        bias: Coriolis, centrifugal and gravity torques b = c + g, shape (n,), [N·m].
    """

    position: np.ndarray
    rotation: np.ndarray | None
    jacobian: np.ndarray
    jdot_qd: np.ndarray
    inertia: np.ndarray
    bias: np.ndarray


def _given(values) -> np.ndarray:
    """A model's per-joint limits, ∞ where none is given (Pinocchio's default is the
    largest double; a URDF may say 0 or leave a continuous joint without one)."""
    v = np.array(values, dtype=float)
    return np.where(np.isfinite(v) & (v > 0.0) & (v < 1e300), v, np.inf)


class Robot:
    """A serial manipulator with a tool-tip frame and a task.

    Args:
        model: Pinocchio model (revolute or prismatic joints, nq == nv).
        tip_frame: Name of the operational frame whose motion is the task.
        task: ``"position"`` (m = 3) or ``"pose"`` (m = 6).
        name: Display name.
    """

    def __init__(self, model: pin.Model, tip_frame: str, task: str = "position", name: str = ""):
        if task not in TASKS:
            raise RobotError("robot.task", f"must be one of {sorted(TASKS)}", task)
        if model.nq != model.nv:
            raise RobotError(
                "robot", "only robots with nq == nv (revolute/prismatic joints) are supported"
            )
        if model.nv < TASKS[task]:  # J (m × n) would have rank n < m: no step could be taken
            what = "no movable joints" if model.nv == 0 else f"{model.nv} movable joints"
            raise RobotError(
                "robot.name",
                f"robot '{name or model.name}' has {what}, fewer than the {TASKS[task]} "
                f"coordinates of a {task} task (robot.task); it needs at least {TASKS[task]}",
            )
        if not model.existFrame(tip_frame):
            frames = [f.name for f in model.frames if f.name != "universe"]
            raise RobotError(
                "robot.tip_frame",
                f"frame not in the model; available: {', '.join(frames[-8:])}",
                tip_frame,
            )
        self.model = model
        self.data = model.createData()
        self.name = name or model.name
        self.task = task
        self.tip_frame = tip_frame
        self.tip_id = model.getFrameId(tip_frame)
        self.n = model.nv
        self.m = TASKS[task]
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        #: θ̇max [rad/s] and τmax [N·m] per joint from the model (∞: none given).
        self.velocity_max = _given(model.velocityLimit)
        self.effort_max = _given(model.effortLimit)
        self._zero = np.zeros(self.n)
        self._reach: float | None = None
        self._sampled_reach: float | None = None
        self._frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    @property
    def base_point(self) -> np.ndarray:
        """Origin of the first joint in the base frame [m] (its position never moves)."""
        return np.array(self.model.jointPlacements[1].translation)

    @property
    def reach(self) -> float:
        """Largest distance of the tool tip from `base_point` within the joint limits [m].

        Computed once, numerically: L-BFGS-B maximisation of the distance from
        16 seeded starting configurations, capped by the sum of the link
        lengths (the distances between consecutive joint origins plus the tip
        offset), which no configuration can exceed.
        """
        if self._reach is None:
            self._reach = self._compute_reach()
        return self._reach

    def sampled_reach(self, samples: int = 256) -> float:
        """A distance the tip surely reaches [m]: the farthest of seeded random configurations.

        Cheap (one forward kinematics per sample); a path that stays within it
        needs no `reach` optimisation.
        """
        if self._sampled_reach is None:
            rng = np.random.default_rng(0)
            lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
            hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
            base = self.base_point
            self._sampled_reach = max(
                float(np.linalg.norm(self.tip_position(q) - base))
                for q in rng.uniform(lo, hi, size=(samples, self.n))
            )
        return self._sampled_reach

    def _compute_reach(self) -> float:
        from scipy.optimize import minimize

        model = self.model
        links = sum(
            float(np.linalg.norm(model.jointPlacements[j].translation))
            for j in range(2, model.njoints)
        )
        cap = links + float(np.linalg.norm(model.frames[self.tip_id].placement.translation))
        base = self.base_point
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)

        def negative_sq_distance(q):
            d = self.tip_position(q) - base
            return -float(d @ d)

        rng = np.random.default_rng(0)
        best = 0.0
        for q0 in rng.uniform(lo, hi, size=(16, self.n)):
            res = minimize(
                negative_sq_distance, q0, method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True))
            )
            best = max(best, float(np.sqrt(-res.fun)))
        return min(best, cap)

    @property
    def joint_names(self) -> list[str]:
        """Names of the n actuated joints, in order."""
        return [self.model.names[j] for j in range(1, self.model.njoints)]

    def terms(self, q: np.ndarray, qd: np.ndarray, copy: bool = True) -> RobotTerms:
        """Compute all terms at one state, with one Pinocchio pass each.

        Args:
            q: Joint positions θ in [rad] (or [m]), shape (n,).
            qd: Joint velocities θ̇ in [rad/s], shape (n,).
            copy: False returns `inertia`, `bias` and `position` as views of the
                Pinocchio data, valid until the next call (the simulation loop
                stores them at once; this saves three copies per step).

        Returns:
            The terms at (q, qd).
        """
        data = self.data
        oMf, jac, acc = self.pinocchio_pass(q, qd)
        if self.m == 3:
            if copy:
                return RobotTerms(
                    oMf.translation.copy(), None, jac[:3], acc.linear, data.M.copy(),
                    data.nle.copy(),
                )  # fmt: skip
            return RobotTerms(oMf.translation, None, jac[:3], acc.linear, data.M, data.nle)
        rotation = oMf.rotation.copy()
        position = np.concatenate([oMf.translation, pin.log3(rotation)])
        jdot_qd = np.concatenate([acc.linear, acc.angular])
        inertia, bias = (data.M.copy(), data.nle.copy()) if copy else (data.M, data.nle)
        return RobotTerms(position, rotation, jac, jdot_qd, inertia, bias)

    def pinocchio_pass(self, q: np.ndarray, qd: np.ndarray):
        """The Pinocchio calls of one state; H and b are left in ``data.M``, ``data.nle``.

        Returns:
            (oMf, J, a): tip placement (SE3), frame Jacobian (6, n) and classical drift
            acceleration (Motion), base-frame axes (LOCAL_WORLD_ALIGNED).
        """
        model, data, fid = self.model, self.data, self.tip_id
        # One pass: kinematics with zero acceleration (so data.a holds the drift),
        # the joint Jacobians, H (both triangles) and b = RNEA(q, qd, 0).
        pin.computeAllTerms(model, data, q, qd)
        oMf = pin.updateFramePlacement(model, data, fid)
        jac = pin.getFrameJacobian(model, data, fid, self._frame)
        return oMf, jac, pin.getFrameClassicalAcceleration(model, data, fid, self._frame)

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        """Tool-tip position in the base frame, in [m], shape (3,)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tip_id].translation.copy()

    def tip_rotation(self, q: np.ndarray) -> np.ndarray:
        """Tool-tip orientation in the base frame, shape (3, 3)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tip_id].rotation.copy()
