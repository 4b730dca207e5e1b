"""The fetch task as a pure state machine in simulated time (no MuJoCo, no Zenoh).

idle -> reach (above the object) -> descend -> grasp (close, wait) -> lift -> transport (above
the hand-over point) -> place -> release (open, wait) -> retreat -> return (home) -> idle.
A phase ends when the TCP is within tolerance of its waypoint and nearly at rest (or, for grasp
and release, when the fingers had their time). A phase that takes longer than
``phase_timeout_s`` aborts the task and sends the arm home (phase ``abort``).

Decisions during a task follow ``retarget_policy``: ``ignore`` keeps the current task;
``retarget_before_grasp`` switches side while the phase is still reach or descend (the attractor
and ruckig make the switch smooth); once the fingers close, decisions are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from daemon.config.robot import RobotConfig

PHASES = (
    "idle", "reach", "descend", "grasp", "lift", "transport",
    "place", "release", "retreat", "return", "abort",
)
RETARGETABLE = ("reach", "descend")


@dataclass(frozen=True)
class Observation:
    """What the task needs to know about the world at one instant."""

    t: float  # task clock, s (does not advance while the robot is halted)
    tcp_pos: np.ndarray
    rot_error: float  # rad, TCP orientation vs the task orientation
    tcp_speed: float  # m/s
    holding: bool
    objects: dict[str, np.ndarray]  # side -> object centre


@dataclass(frozen=True)
class Command:
    phase: str
    side: str | None
    target_pos: np.ndarray
    gripper_closed: bool


@dataclass
class Event:
    kind: str  # started, retargeted, grasped, grasp_failed, released, done, aborted
    t: float
    side: str | None
    detail: dict = field(default_factory=dict)


class FetchTask:
    """Waypoint sequencing for one fetch at a time; call :meth:`update` every control tick."""

    def __init__(self, cfg: RobotConfig, home_pos: np.ndarray) -> None:
        self.cfg = cfg
        self.home_pos = np.array(home_pos, dtype=float)
        self.handover = np.array(cfg.handover_pos, dtype=float)
        self.phase = "idle"
        self.side: str | None = None
        self.target = self.home_pos.copy()
        self.closed = False
        self._phase_t = 0.0
        self._pending: str | None = None
        self._t_end = -np.inf  # task clock at the end of the last task
        self._wall_end = -np.inf  # t_published threshold for re-arming (cooldown)
        self.events: list[Event] = []

    # --- decisions ----------------------------------------------------------------------
    def request(self, side: str, t_published: float, t_wall: float) -> str:
        """A confident decision for ``side``; returns what was done (for logs and counters)."""
        if t_published < self._wall_end:
            return "ignored_cooldown"
        if self.phase == "idle":
            if self._pending is None:
                self._pending = side
            return "started"
        if side == self.side:
            return "ignored_same_side"
        if self.cfg.retarget_policy == "retarget_before_grasp" and self.phase in RETARGETABLE:
            self._pending = side
            return "retargeted"
        return "ignored_busy"

    def mark_task_end(self, t_wall: float) -> None:
        """Decisions published before ``t_wall + cooldown_s`` will not start a new task."""
        self._wall_end = t_wall + self.cfg.cooldown_s

    # --- stepping -----------------------------------------------------------------------
    def _enter(self, phase: str, t: float, target: np.ndarray | None = None) -> None:
        self.phase = phase
        self._phase_t = t
        if target is not None:
            self.target = np.array(target, dtype=float)

    def _reached(self, obs: Observation) -> bool:
        c = self.cfg
        return (
            math.hypot(*(obs.tcp_pos - self.target).tolist()) < c.position_tolerance_m
            and obs.rot_error < c.orientation_tolerance_rad
            and obs.tcp_speed < c.settle_speed_m_s
        )

    def update(self, obs: Observation) -> Command:
        c, t = self.cfg, obs.t
        up = np.array([0.0, 0.0, 1.0])
        if self._pending is not None:
            side, self._pending = self._pending, None
            kind = "started" if self.phase == "idle" else "retargeted"
            self.side = side
            self.closed = False
            self.events.append(Event(kind, t, side))
            self._enter("reach", t, obs.objects[side] + c.pregrasp_height_m * up)
        elif self.phase not in ("idle", "grasp", "release") and t - self._phase_t > c.phase_timeout_s:
            self.events.append(Event("aborted", t, self.side, {"phase": self.phase}))
            self.closed = False
            self._enter("abort", t, self.home_pos)
        elif self.phase == "reach" and self._reached(obs):
            self._enter("descend", t, obs.objects[self.side])
        elif self.phase == "descend" and self._reached(obs):
            err = float(np.linalg.norm(obs.tcp_pos - obs.objects[self.side]))
            self.events.append(Event("grasp_started", t, self.side, {"tcp_object_error_m": err}))
            self.closed = True
            self._enter("grasp", t)
        elif self.phase == "grasp" and t - self._phase_t >= c.grasp_close_s:
            if obs.holding:
                self.events.append(Event("grasped", t, self.side))
                self._enter("lift", t, self.target + c.lift_height_m * up)
            else:
                self.events.append(Event("grasp_failed", t, self.side))
                self.closed = False
                self._enter("abort", t, self.home_pos)
        elif self.phase == "lift" and self._reached(obs):
            self._enter("transport", t, self.handover + c.pregrasp_height_m * up)
        elif self.phase == "transport" and self._reached(obs):
            self._enter("place", t, self.handover)
        elif self.phase == "place" and self._reached(obs):
            self.closed = False
            self._enter("release", t)
        elif self.phase == "release" and t - self._phase_t >= c.release_s:
            self.events.append(Event("released", t, self.side))
            self._enter("retreat", t, self.handover + c.pregrasp_height_m * up)
        elif self.phase == "retreat" and self._reached(obs):
            self._enter("return", t, self.home_pos)
        elif self.phase in ("return", "abort") and self._reached(obs):
            self.events.append(Event("done" if self.phase == "return" else "aborted_home", t, self.side))
            self._t_end = t
            self._enter("idle", t, self.home_pos)
            self.side = None
        return Command(self.phase, self.side, self.target, self.closed)
