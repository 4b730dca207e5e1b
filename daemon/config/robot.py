"""Robot adapter configuration (owned by adapters/robot).

Angles are in degrees here (readable, matches the KUKA datasheet); the adapter converts to
radians once at start. Sides (``left``/``right``) are the *person's* sides: the person sits
across the table facing the robot, so the person's right is the robot's left (+y).
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from daemon.config.base import Section

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Coord = Annotated[float, Field(ge=-3.0, le=3.0, allow_inf_nan=False)]
Deg = Annotated[float, Field(ge=-360.0, le=360.0, allow_inf_nan=False)]

Seven = tuple[Pos, Pos, Pos, Pos, Pos, Pos, Pos]
SevenDeg = tuple[Deg, Deg, Deg, Deg, Deg, Deg, Deg]
Six = tuple[Pos, Pos, Pos, Pos, Pos, Pos]
XY = tuple[Coord, Coord]
XYZ = tuple[Coord, Coord, Coord]


class RobotConfig(Section):
    stream: str | None = Field(
        None, pattern=r"^[^/*$?#\s]+$",
        description="follow the decisions and directives of this stream only; null: of every stream",
    )
    # --- safety -------------------------------------------------------------------------
    stale_after_s: float = Field(0.5, gt=0, le=60, description="stop smoothly when no decision for this long")
    max_decision_age_s: float = Field(
        1.0, gt=0, le=60, description="refuse a decision or directive whose t_published is older than this (wall clock)"
    )
    max_clock_skew_s: float = Field(
        0.5, ge=0, le=60, description="refuse a decision or directive whose t_published lies further than this in the future"
    )
    require_liveliness: bool = Field(
        True, description="stop while the liveliness token of the deciding daemon is absent"
    )
    min_probability: float = Field(
        0.5, ge=0.0, le=1.0, description="act on a directive only when its probability is at least this"
    )
    retarget_policy: Literal["ignore", "retarget_before_grasp"] = Field(
        "retarget_before_grasp",
        description="directives during a task: ignore them, or switch side while still reaching (before the grasp)",
    )
    cooldown_s: float = Field(
        1.0, ge=0, le=600, description="after a task ends, ignore directives published before end + this"
    )
    tracking_error_soft_rad: float = Field(
        0.02, gt=0, le=1, description="anti-wind-up: slow the reference when it leads the arm by more than this"
    )
    tracking_error_hard_rad: float = Field(
        0.15, gt=0, le=3, description="stop smoothly (fault) when the reference leads the arm by more than this"
    )
    # --- scene --------------------------------------------------------------------------
    mjcf_path: str | None = Field(
        None,
        description="MJCF scene to load instead of the built-in iiwa 7 scene (names: see docs/robot.md)",
    )
    object_left_xy: XY = Field((0.55, -0.30), description="object on the person's left, table x, y in m")
    object_right_xy: XY = Field((0.55, 0.30), description="object on the person's right, table x, y in m")
    object_size_m: float = Field(0.05, ge=0.02, le=0.07, description="edge of the cube objects in m")
    object_mass_kg: float = Field(0.1, gt=0, le=1.0, description="mass of each object in kg")
    handover_pos: XYZ = Field(
        (0.72, 0.0, 0.88), description="hand-over point (object centre) in front of the person, m"
    )
    person_xy: XY = Field((1.25, 0.0), description="where the person sits (across the table), m")
    respawn_objects: bool = Field(
        True, description="put a delivered object back on its spot when the robot is home (repeat trials)"
    )
    # --- arm limits (KUKA LBR iiwa 7 R800) ----------------------------------------------
    joint_limits_deg: Seven = Field(
        (170, 120, 170, 120, 170, 120, 175), description="symmetric joint position limits +-deg"
    )
    joint_limit_margin_deg: float = Field(
        3.0, ge=0, le=30, description="the controller keeps this far from the position limits"
    )
    max_velocity_deg_s: Seven = Field(
        (98, 98, 100, 130, 140, 180, 180), description="joint speed limits in deg/s"
    )
    max_acceleration_deg_s2: Seven = Field(
        (600, 600, 700, 800, 900, 1000, 1000), description="joint acceleration limits in deg/s^2"
    )
    max_jerk_deg_s3: Seven = Field(
        (12000, 12000, 12000, 14000, 15000, 18000, 18000), description="joint jerk limits in deg/s^3"
    )
    planning_fraction: float = Field(
        0.95, gt=0.1, le=1.0, description="ruckig plans with this fraction of the acceleration and jerk limits"
    )
    contact_jerk_fraction: float = Field(
        0.3, gt=0.01, le=1.0, description="fraction of the jerk limits while lifting and placing the object"
    )
    home_q_deg: SevenDeg = Field(
        (0, 25, 0, -95, 0, 60, 0), description="home joint configuration (deg), also the null-space posture"
    )
    # --- controller ---------------------------------------------------------------------
    control_hz: Literal[500, 1000] = Field(500, description="control rate (ruckig cycle) in Hz")
    physics_substeps: int = Field(2, ge=1, le=20, description="MuJoCo steps per control tick (physics at control_hz * this)")
    attractor_gain: Six = Field(
        (3.0, 3.0, 3.0, 4.0, 4.0, 4.0),
        description="A = -diag(gain) of xdot = A (x - x*), 1/s; (x, y, z, rx, ry, rz)",
    )
    attractor_matrix: list[list[float]] | None = Field(
        None, description="full 6x6 A (negative definite) instead of -diag(attractor_gain)"
    )
    max_linear_speed_m_s: float = Field(0.3, gt=0, le=2.0, description="task-space speed cap of the gripper, m/s")
    max_angular_speed_rad_s: float = Field(1.0, gt=0, le=6.0, description="task-space angular speed cap, rad/s")
    dls_damping: float = Field(0.05, gt=0, le=1.0, description="damped least squares lambda")
    nullspace_gain: float = Field(1.0, ge=0, le=20, description="null-space pull towards the home posture, 1/s")
    position_tolerance_m: float = Field(0.004, gt=0, le=0.05, description="a waypoint is reached within this")
    orientation_tolerance_rad: float = Field(0.05, gt=0, le=0.5, description="orientation tolerance of a waypoint")
    settle_speed_m_s: float = Field(0.02, gt=0, le=0.5, description="a waypoint is reached below this speed")
    phase_timeout_s: float = Field(10.0, gt=0, le=120, description="a task phase that takes longer aborts the task")
    # --- task ---------------------------------------------------------------------------
    pregrasp_height_m: float = Field(0.10, ge=0.03, le=0.4, description="approach height above the object, m")
    lift_height_m: float = Field(0.15, ge=0.03, le=0.4, description="lift height after the grasp, m")
    grasp_close_s: float = Field(0.6, gt=0, le=5, description="time given to the fingers to close, s")
    release_s: float = Field(0.5, gt=0, le=5, description="time given to the fingers to open, s")
    gripper_force_n: float = Field(15.0, gt=0, le=100, description="finger force limit, N")
    # --- bus / output -------------------------------------------------------------------
    state_hz: float = Field(25.0, gt=0, le=200, description="robot state messages per second")
    record_width: int = Field(480, ge=64, le=1920, description="width of recorded frames, px")
    record_height: int = Field(360, ge=64, le=1080, description="height of recorded frames, px")
    record_fps: float = Field(15.0, gt=0, le=60, description="frames per simulated second when recording")
    record_antialias: int = Field(
        4, ge=0, le=16, description="multisamples per pixel when rendering (0: off, about 2x faster under OSMesa)"
    )
    record_shadows: bool = Field(
        True, description="render shadows (off: about 5x faster under OSMesa, where they cost most of a frame)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> RobotConfig:
        if self.tracking_error_soft_rad >= self.tracking_error_hard_rad:
            raise ValueError("tracking_error_soft_rad must be below tracking_error_hard_rad")
        for i, (q, lim) in enumerate(zip(self.home_q_deg, self.joint_limits_deg, strict=True)):
            if abs(q) > lim - self.joint_limit_margin_deg:
                raise ValueError(f"home_q_deg[{i}] = {q} is outside the limits minus margin")
        if self.attractor_matrix is not None:
            a = np.asarray(self.attractor_matrix, dtype=float)
            if a.shape != (6, 6) or not np.all(np.isfinite(a)):
                raise ValueError("attractor_matrix must be a finite 6x6 matrix")
            if np.max(np.linalg.eigvalsh(0.5 * (a + a.T))) >= 0:
                raise ValueError("attractor_matrix must be negative definite")
        return self
