"""Task-space attractor -> damped least squares with a null-space posture -> joint velocity.

``xdot = A (x - x*)`` with A negative definite pulls the TCP towards the target pose (position
and orientation, a 6-vector), capped in speed. Damped least squares maps it to joint velocities
(well-behaved near singularities); the null-space term pulls the elbow towards the home posture
without disturbing the TCP. The result is clamped to the speed limits and to what the arm can
still stop from before its position limits; ruckig (trajectory.py) then makes it jerk-limited.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adapters.robot.kinematics import Kinematics, damped_pinv_solve, norm, rotation_error
from adapters.robot.trajectory import Limits, limit_velocity
from daemon.config.robot import RobotConfig


@dataclass(frozen=True)
class Pose:
    """Target pose of the TCP: position (3,) and rotation matrix (3, 3), world frame."""

    pos: np.ndarray
    rot: np.ndarray


@dataclass
class ControlOutput:
    qd: np.ndarray  # desired joint velocity handed to ruckig
    pos_error: float  # |p - p*| at the reference state, m
    rot_error: float  # |log(R* R^T)|, rad
    windup_scale: float  # 1 = free, < 1 = reference held back because the arm lags


def joint_limits(cfg: RobotConfig) -> Limits:
    """The configured joint limits in SI units."""
    q = np.radians(cfg.joint_limits_deg)
    return Limits(
        q_min=-q,
        q_max=q,
        v=np.radians(cfg.max_velocity_deg_s),
        a=np.radians(cfg.max_acceleration_deg_s2),
        j=np.radians(cfg.max_jerk_deg_s3),
    )


def attractor_matrix(cfg: RobotConfig) -> np.ndarray:
    """A of xdot = A (x - x*): the configured matrix, or -diag(attractor_gain)."""
    if cfg.attractor_matrix is not None:
        return np.asarray(cfg.attractor_matrix, dtype=float)
    return -np.diag(np.asarray(cfg.attractor_gain, dtype=float))


class TaskSpaceController:
    """Desired joint velocity for one control tick."""

    def __init__(self, cfg: RobotConfig, kin: Kinematics) -> None:
        self.kin = kin
        self.A = attractor_matrix(cfg)
        self.v_lin = cfg.max_linear_speed_m_s
        self.v_ang = cfg.max_angular_speed_rad_s
        self.damping = cfg.dls_damping
        self.k_null = cfg.nullspace_gain
        self.q_posture = np.radians(cfg.home_q_deg)
        self.limits = joint_limits(cfg)
        self.margin = np.radians(cfg.joint_limit_margin_deg)
        self.err_soft = cfg.tracking_error_soft_rad
        self.err_hard = cfg.tracking_error_hard_rad
        self._inv_v = 1.0 / (0.95 * self.limits.v)  # joint speed over 95 % of its limit

    def step(
        self,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
        target: Pose,
        q_meas: np.ndarray,
    ) -> ControlOutput:
        p, r, jac = self.kin.pose_jacobian(q_ref)
        x_err = np.concatenate((p - target.pos, -rotation_error(target.rot, r)))  # x - x*
        xdot = self.A @ x_err
        # Speed caps keep the direction (scale, don't clip per axis).
        lin, ang = norm(xdot[:3]), norm(xdot[3:])
        if lin > self.v_lin:
            xdot[:3] *= self.v_lin / lin
        if ang > self.v_ang:
            xdot[3:] *= self.v_ang / ang
        # Anti-wind-up: the reference is an integrator; if the real arm lags (blocked, overloaded
        # servo), stop integrating ahead of it instead of building up a large jump.
        lag = float(np.abs(q_ref - q_meas).max())
        scale = min(max((self.err_hard - lag) / (self.err_hard - self.err_soft), 0.0), 1.0)
        qd, null = damped_pinv_solve(jac, xdot * scale, self.damping)
        qd = qd + null @ (self.k_null * (self.q_posture - q_ref)) * scale
        # Joint speed limit: scale the whole vector so the TCP keeps its direction.
        ratio = float((np.abs(qd) * self._inv_v).max())
        if ratio > 1.0:
            qd = qd / ratio
        qd = limit_velocity(q_ref, qd_ref, qdd_ref, qd, self.limits, self.margin)
        return ControlOutput(
            qd=qd,
            pos_error=norm(x_err[:3]),
            rot_error=norm(x_err[3:]),
            windup_scale=scale,
        )
