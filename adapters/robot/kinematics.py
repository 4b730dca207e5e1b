"""Forward kinematics and Jacobians of the arm's TCP, on a private MjData.

The controller plans on the *reference* joint state (the ruckig output), not on the simulated
one, so kinematics runs on its own MjData: it never disturbs the simulation.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from scipy.linalg.lapack import dgesdd

from adapters.robot.scene import SceneInfo


class Kinematics:
    """TCP pose and 6x7 geometric Jacobian (linear rows first) as functions of the 7 arm joints."""

    def __init__(self, model: mujoco.MjModel, info: SceneInfo) -> None:
        self.model = model
        self.info = info
        self._data = mujoco.MjData(model)
        # mj_jacSite writes the two halves of one (6, nv) buffer: [linear; angular] rows.
        self._jac6 = np.zeros((6, model.nv))
        self._jacp, self._jacr = self._jac6[:3], self._jac6[3:]

    def _set(self, q: np.ndarray) -> None:
        self._data.qpos[self.info.qpos] = q
        mujoco.mj_kinematics(self.model, self._data)

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position (3,) and rotation matrix (3, 3) in the world frame."""
        self._set(q)
        s = self.info.tcp
        return self._data.site_xpos[s].copy(), self._data.site_xmat[s].reshape(3, 3).copy()

    def pose_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """TCP position, rotation and the 6x7 Jacobian [linear; angular] at ``q``."""
        self._set(q)
        mujoco.mj_comPos(self.model, self._data)  # mj_jacSite needs the com-based frames
        mujoco.mj_jacSite(self.model, self._data, self._jacp, self._jacr, self.info.tcp)
        jac = self._jac6[:, self.info.dof]
        s = self.info.tcp
        return self._data.site_xpos[s].copy(), self._data.site_xmat[s].reshape(3, 3).copy(), jac


def _angle(trace: float) -> float:
    """Angle of a rotation matrix from its trace: acos((tr R - 1) / 2), clipped."""
    return math.acos(min(max((trace - 1.0) / 2.0, -1.0), 1.0))


def rotation_angle(r_target: np.ndarray, r: np.ndarray) -> float:
    """|log(R* R^T)|: the angle of the rotation that turns ``r`` into ``r_target`` (the norm of
    :func:`rotation_error`, without forming the vector)."""
    (a, _, _), (_, e, _), (_, _, i) = (r_target @ r.T).tolist()
    return _angle(a + e + i)


def rotation_error(r_target: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame) that turns ``r`` into ``r_target``: log(R* R^T)."""
    re = r_target @ r.T
    # Scalars in plain floats: twice per control tick, numpy's per-call cost was most of it.
    (a, b, c), (d, e, f), (g, h, i) = re.tolist()
    angle = _angle(a + e + i)
    skew = np.array([h - f, c - g, d - b])
    if angle < 1e-9:
        return 0.5 * skew
    if np.pi - angle < 1e-6:
        # Near 180 deg the skew part vanishes: take the axis from the symmetric part.
        axis = np.sqrt(np.clip((np.diag(re) + 1.0) / 2.0, 0.0, None))
        k = int(np.argmax(axis))
        axis = np.sign(re[k] + re[:, k] + 1e-12) * axis
        return angle * axis / np.linalg.norm(axis)
    return angle / (2.0 * math.sin(angle)) * skew


def norm(v: np.ndarray) -> float:
    """Euclidean norm of a short vector as a float (``np.linalg.norm`` costs ~3 us a call)."""
    return math.hypot(*v.tolist())


def damped_pinv_solve(jac: np.ndarray, xdot: np.ndarray, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """Damped least squares via SVD: qdot = sum s/(s^2 + l^2) v u^T xdot, and the null projector.

    The projector I - V V^T is the exact one of the Jacobian's row space (the damped inverse's
    J^# J is not a projector; using it would leak the posture term into the task space and leave
    a steady-state error of millimetres).
    """
    # LAPACK's gesdd directly, as np.linalg.svd calls it, without its wrapper's checks (~20 us).
    u, s, vt, info = dgesdd(jac, full_matrices=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"SVD did not converge (gesdd info {info})")
    qdot = vt.T @ ((s / (s * s + damping * damping)) * (u.T @ xdot))
    null = np.eye(jac.shape[1]) - vt.T @ vt
    return qdot, null
