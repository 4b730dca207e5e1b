"""Ruckig online trajectory generation on the joints: jerk-limited, re-planned every control tick.

Every tick ruckig starts from the previous output state (position, velocity, acceleration), so a
new target - a new velocity from the attractor, or zero velocity to stop - always joins
continuously in velocity and acceleration, with |jerk| within the limit. Ruckig's community
edition does not enforce position limits in the velocity interface: :class:`JointTrajectory` and
:func:`limit_velocity` do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    Synchronization,
)


@dataclass(frozen=True)
class Limits:
    """Joint limits in SI units (rad, rad/s, rad/s^2, rad/s^3), arrays of shape (n,)."""

    q_min: np.ndarray
    q_max: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray


def braking_speed(distance: float, a: float, j: float) -> float:
    """Largest speed from which a jerk-limited stop fits in ``distance`` (conservative).

    Stopping from speed v (starting at zero acceleration) takes at most v^2/(2a) + v a/(2j)
    (ramp the deceleration up and down at jerk j, hold a in between); solve for v.
    """
    d = max(distance, 0.0)
    c = a / (2.0 * j)
    return a * (-c + math.sqrt(c * c + 2.0 * d / a))


def limit_velocity(
    q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, qd_des: np.ndarray, lim: Limits, margin: float
) -> np.ndarray:
    """Clamp a desired joint velocity so the arm can always stop before ``limit - margin``.

    The current acceleration towards a limit adds distance before the deceleration even starts;
    it is accounted for with the time it takes to remove it (a/j) at the current speed.
    Joint by joint in plain floats: for 7 joints that is several times cheaper than numpy's
    per-call cost, every control tick.
    """
    out = []
    for qi, vi, ai, want, q_lo, q_hi, v_max, a_max, j_max in zip(
        q.tolist(), qd.tolist(), qdd.tolist(), qd_des.tolist(), lim.q_min.tolist(), lim.q_max.tolist(),
        lim.v.tolist(), lim.a.tolist(), lim.j.tolist(), strict=True,
    ):
        # Extra travel while the present acceleration is being removed, counted only towards
        # the limit it pushes to: v a / j + a^3 / (6 j^2) (its negative towards the lower one).
        extra = abs(vi * ai / j_max + ai**3 / (6 * j_max**2))
        # 0.8: headroom for the one-tick lag between this clamp and ruckig following it.
        v_up = 0.8 * braking_speed((q_hi - margin) - qi - (extra if ai > 0 else 0.0), a_max, j_max)
        v_down = 0.8 * braking_speed(qi - (q_lo + margin) - (extra if ai < 0 else 0.0), a_max, j_max)
        out.append(min(max(want, -min(v_down, v_max)), min(v_up, v_max)))
    return np.array(out)


class JointTrajectory:
    """Ruckig in the velocity interface, one update per control tick of ``dt`` seconds."""

    def __init__(self, dt: float, limits: Limits, q0: np.ndarray) -> None:
        n = len(q0)
        self.dt = dt
        self.limits = limits
        self._otg = Ruckig(n, dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.synchronization = Synchronization.Time
        self._inp.max_velocity = limits.v.tolist()
        self._inp.max_acceleration = limits.a.tolist()
        self._inp.max_jerk = limits.j.tolist()
        self.limit_clamps = 0  # times the last-resort position clamp fired (should stay 0)
        self._scale: tuple[float, float] | None = None  # the limit fractions ruckig plans with
        self.reset(q0)

    def set_limit_scale(self, accel: float, jerk: float) -> None:
        """Plan with fractions of the acceleration and jerk limits (<= 1: never above them)."""
        if (accel, jerk) == self._scale:
            return  # set every tick, changed a few times per fetch
        self._scale = (accel, jerk)
        self._inp.max_acceleration = (self.limits.a * min(accel, 1.0)).tolist()
        self._inp.max_jerk = (self.limits.j * min(jerk, 1.0)).tolist()

    def reset(self, q: np.ndarray) -> None:
        """Start at rest at ``q``."""
        n = len(q)
        self.q = np.array(q, dtype=float)
        self.qd = np.zeros(n)
        self.qdd = np.zeros(n)
        self._inp.current_position = self.q.tolist()
        self._inp.current_velocity = [0.0] * n
        self._inp.current_acceleration = [0.0] * n
        self._inp.target_acceleration = [0.0] * n

    def track(self, qd_target: np.ndarray) -> None:
        """Advance one tick towards joint velocity ``qd_target`` (clipped to the speed limits)."""
        v = np.minimum(np.maximum(qd_target, -self.limits.v), self.limits.v)  # np.clip, without its wrapper
        self._inp.target_velocity = v.tolist()  # (the target acceleration is 0, set in reset)
        result = self._otg.update(self._inp, self._out)
        if result not in (Result.Working, Result.Finished):
            # Time synchronisation can be infeasible for odd states: fall back to per-joint.
            self._inp.synchronization = Synchronization.No
            result = self._otg.update(self._inp, self._out)
            self._inp.synchronization = Synchronization.Time
            if result not in (Result.Working, Result.Finished):
                raise RuntimeError(f"ruckig failed: {result}")
        out = self._out
        q, qd, qdd = np.array((out.new_position, out.new_velocity, out.new_acceleration))
        out_of_range = (q < self.limits.q_min) | (q > self.limits.q_max)
        if out_of_range.any():
            # Last resort (never expected): hold the limit. Counted so tests can assert it is 0.
            self.limit_clamps += 1
            q = np.clip(q, self.limits.q_min, self.limits.q_max)
            qd = np.where(out_of_range, 0.0, qd)
            qdd = np.where(out_of_range, 0.0, qdd)
            self._inp.current_position = q.tolist()
            self._inp.current_velocity = qd.tolist()
            self._inp.current_acceleration = qdd.tolist()
        else:
            self._out.pass_to_input(self._inp)
        self.q, self.qd, self.qdd = q, qd, qdd

    def brake(self) -> None:
        """Advance one tick of a jerk-limited stop (target velocity zero)."""
        self.track(np.zeros_like(self.q))

    @property
    def at_rest(self) -> bool:
        return bool(np.abs(self.qd).max() < 1e-6 and np.abs(self.qdd).max() < 1e-6)
