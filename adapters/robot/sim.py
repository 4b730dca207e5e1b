"""MuJoCo stepping of the whole robot: safety gate -> task -> controller -> ruckig -> servos.

:class:`RobotSim` is deterministic and advances in simulated time only (``tick()`` = one
control period), so tests and the in-process demo drive it without Zenoh; the adapter
(adapter.py) calls the same ``tick()`` in step with the wall clock.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from adapters.robot.controller import Pose, TaskSpaceController, joint_limits
from adapters.robot.kinematics import Kinematics, norm, rotation_angle
from adapters.robot.safety import SafetyMonitor
from adapters.robot.scene import SIDES, load_model
from adapters.robot.task import FetchTask, Observation
from adapters.robot.trajectory import JointTrajectory
from daemon.config.robot import RobotConfig
from daemon.wire import Decision, Directive, EStop, RobotState
from daemon.wire.messages import RobotFetch

log = logging.getLogger("intentd.robot.sim")

EPOCH = 1_765_000_000.0  # Unix time that sim time 0 stands for when no wall clock is given
# Phases that start with the held object touching something (table, hand): jerk is planned
# lower there, because contact friction makes the servos lag and then catch up in a burst.
GENTLE_PHASES = ("lift", "place", "release")


def span(index: np.ndarray) -> slice | np.ndarray:
    """``index`` as a slice when it is a run of consecutive addresses, else unchanged (for
    writes: reading through a slice gives a view, not a copy)."""
    idx = np.asarray(index)
    if idx.ndim == 1 and len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


@dataclass
class Fetch:
    """One trial: which side was fetched and how well."""

    side: str
    t_start: float
    # The wall clock when it started: sim time drifts from it when a stalled machine makes the
    # real-time loop skip ahead (adapter.MAX_LAG_S), so trials are matched on this one.
    t_start_wall: float
    grasp_error_m: float | None = None
    grasped: bool = False
    delivered: bool = False
    delivery_error_m: float | None = None
    retargeted_from: list[str] = field(default_factory=list)
    t_done: float | None = None
    outcome: str = "running"  # running, delivered, grasp_failed, aborted

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Telemetry:
    """Per-tick record for tests and analysis (enabled with ``RobotSim(telemetry=True)``)."""

    t: list[float] = field(default_factory=list)
    q_ref: list[np.ndarray] = field(default_factory=list)
    qd_ref: list[np.ndarray] = field(default_factory=list)
    qdd_ref: list[np.ndarray] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    qd: list[np.ndarray] = field(default_factory=list)
    tcp: list[np.ndarray] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    halt: list[str | None] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


class RobotSim:
    """The simulated robot and its control stack; one :meth:`tick` per control period."""

    def __init__(
        self,
        cfg: RobotConfig,
        *,
        prefix: str = "intentd",
        wall_clock: Callable[[], float] | None = None,
        telemetry: bool = False,
    ) -> None:
        self.cfg = cfg
        self.model, self.info = load_model(cfg)
        self.data = mujoco.MjData(self.model)
        self.dt = 1.0 / cfg.control_hz
        self.substeps = max(1, round(self.dt / self.model.opt.timestep))
        self.wall_clock = wall_clock or (lambda: EPOCH + float(self.data.time))
        self.limits = joint_limits(cfg)
        self.q_home = np.radians(cfg.home_q_deg)
        self.kin = Kinematics(self.model, self.info)
        self.controller = TaskSpaceController(cfg, self.kin)
        self.traj = JointTrajectory(self.dt, self.limits, self.q_home)
        home_pos, self.task_rot = self.kin.pose(self.q_home)  # grasp orientation = home's
        self.home_pos = home_pos
        self.task = FetchTask(cfg, home_pos)
        self.safety = SafetyMonitor(cfg, prefix)
        self.fetches: list[Fetch] = []
        self.decisions: Counter[str] = Counter()
        self.directives: Counter[str] = Counter()
        self.telemetry = Telemetry() if telemetry else None
        self.task_clock = 0.0
        self.halt: str | None = None
        self._events_seen = 0
        self._tcp_prev: np.ndarray | None = None
        self.tcp_speed = 0.0
        self._acc = np.zeros(self.model.nv)
        self._tau = np.zeros(self.model.nv)
        self._pads = {int(p) for p in self.info.pads}
        # Actuator and dof addresses as slices where they are contiguous (the built-in scene):
        # the per-tick writes then skip numpy's fancy indexing.
        i = self.info
        self._servo, self._grip, self._dof = span(i.servo), span(i.grip), span(i.dof)
        self._ff = None if i.feedforward is None else span(i.feedforward)
        self._tff = None if i.torque_ff is None else span(i.torque_ff)
        self._reset_world()

    # --- world --------------------------------------------------------------------------
    def _reset_world(self) -> None:
        m, d, i = self.model, self.data, self.info
        mujoco.mj_resetData(m, d)
        d.qpos[i.qpos] = self.q_home
        d.qpos[i.finger_qpos] = i.finger_open
        d.ctrl[i.servo] = self.q_home
        d.ctrl[i.grip] = i.finger_open
        mujoco.mj_forward(m, d)
        self._object_home = {s: d.qpos[i.object_qpos[s] : i.object_qpos[s] + 7].copy() for s in SIDES}
        self._tcp_prev = d.site_xpos[i.tcp].copy()

    def respawn(self, side: str) -> None:
        """Put the object of ``side`` back on its spot (the person put it back)."""
        a = self.info.object_qpos[side]
        self.data.qpos[a : a + 7] = self._object_home[side]
        dof = self.model.jnt_dofadr[self.model.body_jntadr[self.info.object_body[side]]]
        self.data.qvel[dof : dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    @property
    def t(self) -> float:
        return float(self.data.time)

    def q(self) -> np.ndarray:
        return self.data.qpos[self.info.qpos].copy()

    def qd(self) -> np.ndarray:
        return self.data.qvel[self.info.dof].copy()

    def tcp_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.info.tcp].copy()

    def object_pos(self, side: str) -> np.ndarray:
        return self.data.xpos[self.info.object_body[side]].copy()

    def holding(self, side: str | None = None) -> bool:
        """Both finger pads touch the object (of ``side``, or either)."""
        sides = SIDES if side is None else (side,)
        d = self.data
        n = d.ncon
        if n == 0:
            return False
        # A dozen contacts: plain sets beat numpy's per-call cost (checked every tick of a fetch).
        contact = d.contact
        pairs = list(zip(contact.geom1[:n].tolist(), contact.geom2[:n].tolist(), strict=True))
        for s in sides:
            g = self.info.object_geom[s]
            touching = {b for a, b in pairs if a == g} | {a for a, b in pairs if b == g}
            if self._pads <= touching:
                return True
        return False

    # --- inputs (called by the adapter, the demo or tests) ------------------------------
    def handle_decision(self, payload: bytes | Decision, wall: float | None = None) -> str:
        """Feed one decision (keep-alive only: decisions never move the arm); returns
        ``accepted`` or ``refused:<kind>``."""
        wall = self.wall_clock() if wall is None else wall
        before = Counter(self.safety.refused)
        d = self.safety.on_decision(payload, self.t, wall)
        result = "accepted" if d is not None else f"refused:{self._new_refusal(before)}"
        self.decisions[result] += 1
        return result

    def handle_directive(self, payload: bytes | Directive, wall: float | None = None) -> str:
        """Feed one directive; returns what became of it (refused:<kind>, not_actionable,
        ignored_halted, or the task's answer: started, retargeted, ignored_busy, ...)."""
        wall = self.wall_clock() if wall is None else wall
        before = Counter(self.safety.refused)
        d = self.safety.on_directive(payload, wall)
        if d is None:
            result = f"refused:{self._new_refusal(before)}"
        else:
            side = self.safety.actionable(d)
            if side is None:
                result = "not_actionable"
            elif self.safety.halt_reason(self.t) is not None:
                result = "ignored_halted"
            else:
                result = self.task.request(side, d.t_published, wall)
        self.directives[result] += 1
        return result

    def _new_refusal(self, before: Counter[str]) -> str:
        return next(iter((self.safety.refused - before).keys()), "refused")

    def handle_liveliness(self, key: str, alive: bool) -> None:
        self.safety.on_liveliness(key, alive)

    def handle_estop(self, payload: bytes | EStop) -> None:
        self.safety.on_estop(payload)

    # --- stepping -----------------------------------------------------------------------
    def _observe(self) -> Observation:
        d, i = self.data, self.info
        rot = d.site_xmat[i.tcp].reshape(3, 3)
        return Observation(
            t=self.task_clock,
            tcp_pos=d.site_xpos[i.tcp].copy(),
            rot_error=rotation_angle(self.task_rot, rot),
            tcp_speed=self.tcp_speed,
            holding=self.holding(self.task.side) if self.task.side else False,
            objects={s: self.object_pos(s) for s in SIDES},
        )

    def tick(self) -> None:
        """Advance one control period (all physics substeps)."""
        d, i = self.data, self.info
        was_halted = self.halt is not None
        self.halt = self.safety.halt_reason(self.t)
        try:
            if self.halt is not None:
                # Stopping has priority over gentleness: brake with the full planning limits.
                self.traj.set_limit_scale(self.cfg.planning_fraction, self.cfg.planning_fraction)
                self.traj.brake()
            else:
                if was_halted and self.traj.at_rest:
                    # Resuming after a stop: if the arm was pushed away meanwhile, restart the
                    # reference where the arm is (at rest) instead of snapping back to it.
                    q_meas = d.qpos[i.qpos]
                    if np.abs(self.traj.q - q_meas).max() > self.cfg.tracking_error_soft_rad:
                        self.traj.reset(q_meas.copy())
                self.task_clock += self.dt
                cmd = self.task.update(self._observe())
                self._handle_events()
                target = Pose(cmd.target_pos, self.task_rot)
                q_meas = d.qpos[i.qpos]
                out = self.controller.step(self.traj.q, self.traj.qd, self.traj.qdd, target, q_meas)
                lag = float(np.abs(self.traj.q - q_meas).max())
                if lag > self.cfg.tracking_error_hard_rad:
                    raise RuntimeError(f"tracking error {lag:.3f} rad exceeds the hard limit")
                gentle = cmd.phase in GENTLE_PHASES
                j = self.cfg.contact_jerk_fraction if gentle else self.cfg.planning_fraction
                self.traj.set_limit_scale(self.cfg.planning_fraction, j)
                self.traj.track(out.qd)
                d.ctrl[self._grip] = 0.0 if cmd.gripper_closed else i.finger_open
        except Exception as exc:  # noqa: BLE001 - any failure must stop the arm, not crash it
            log.exception("control loop fault; stopping the arm")
            self.safety.on_fault(f"{type(exc).__name__}: {exc}")
            self.halt = self.safety.halt_reason(self.t)
            try:
                self.traj.set_limit_scale(self.cfg.planning_fraction, self.cfg.planning_fraction)
                self.traj.brake()
            except Exception:  # noqa: BLE001 - ruckig itself failed: hold the reference
                log.exception("braking failed; holding the last reference")
        d.ctrl[self._servo] = self.traj.q
        if self._ff is not None:
            d.ctrl[self._ff] = self.traj.qd
        if self._tff is not None:
            # M(q) qdd_ref from the mass matrix of the last step (gravity: gravcomp in the MJCF).
            self._acc[:] = 0.0
            self._acc[self._dof] = self.traj.qdd
            mujoco.mj_mulM(self.model, d, self._tau, self._acc)
            d.ctrl[self._tff] = self._tau[self._dof]
        mujoco.mj_step(self.model, d, self.substeps)
        tcp = d.site_xpos[i.tcp]
        self.tcp_speed = norm(tcp - self._tcp_prev) / self.dt
        self._tcp_prev = tcp.copy()
        if self.telemetry is not None:
            tl = self.telemetry
            tl.t.append(self.t)
            tl.q_ref.append(self.traj.q.copy())
            tl.qd_ref.append(self.traj.qd.copy())
            tl.qdd_ref.append(self.traj.qdd.copy())
            tl.q.append(self.q())
            tl.qd.append(self.qd())
            tl.tcp.append(tcp.copy())
            tl.phase.append(self.task.phase)
            tl.halt.append(self.halt)

    def _handle_events(self) -> None:
        """Turn task events into the fetch summary (and respawn delivered objects)."""
        events = self.task.events
        for ev in events[self._events_seen :]:
            cur = self.fetches[-1] if self.fetches else None
            if ev.kind == "started":
                self.fetches.append(Fetch(side=ev.side, t_start=self.t, t_start_wall=self.wall_clock()))
            elif ev.kind == "retargeted" and cur is not None:
                cur.retargeted_from.append(cur.side)
                cur.side = ev.side
            elif cur is None:
                continue
            elif ev.kind == "grasp_started":
                cur.grasp_error_m = ev.detail["tcp_object_error_m"]
            elif ev.kind == "grasped":
                cur.grasped = True
            elif ev.kind == "grasp_failed":
                cur.outcome = "grasp_failed"
            elif ev.kind == "aborted":
                cur.outcome = "aborted"
            elif ev.kind in ("done", "aborted_home"):
                cur.t_done = self.t
                err = float(np.linalg.norm(self.object_pos(cur.side) - np.asarray(self.cfg.handover_pos)))
                cur.delivery_error_m = err
                if ev.kind == "done":
                    cur.delivered = err < 0.02
                    cur.outcome = "delivered" if cur.delivered else "dropped"
                self.task.mark_task_end(self.wall_clock())
                if self.cfg.respawn_objects:
                    self.respawn(cur.side)
                log.info("fetch %s: %s", cur.side, cur.outcome)
        self._events_seen = len(events)

    def run(self, seconds: float, every: Callable[[RobotSim], None] | None = None) -> None:
        """Tick for ``seconds`` of simulated time, calling ``every(self)`` after each tick."""
        for _ in range(round(seconds / self.dt)):
            self.tick()
            if every is not None:
                every(self)

    # --- output -------------------------------------------------------------------------
    def state(self) -> RobotState:
        """The wire message of the current state."""
        stopped = self.halt is not None
        return RobotState(
            t=self.t,
            task=self.task.phase,
            target=self.task.side,
            ee_pos=[float(v) for v in self.tcp_pos()],
            q=[float(v) for v in self.q()],
            qd=[float(v) for v in self.qd()],
            holding=self.holding(self.task.side) if self.task.side else False,
            stopped=stopped,
            reason=self.halt,
            fetch=self._last_fetch(),
        )

    def _last_fetch(self) -> RobotFetch | None:
        if not self.fetches:
            return None
        f = self.fetches[-1]
        return RobotFetch(n=len(self.fetches), side=f.side, outcome=f.outcome, t_start=f.t_start_wall)

    def summary(self) -> dict:
        """Fetches per trial plus counters, JSON-ready."""
        return {
            "fetches": [f.as_dict() for f in self.fetches],
            "decisions": dict(self.decisions),
            "directives": dict(self.directives),
            "refused": dict(self.safety.refused),
            "limit_clamps": self.traj.limit_clamps,
            "fault": self.safety.fault,
        }
