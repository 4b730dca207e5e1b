"""Asyncio + Zenoh glue: decisions, directives, liveliness and e-stop in; robot state out; sim in real time.

Zenoh callbacks only hand bytes to the loop (daemon.bus); everything else happens on the loop
thread, between control batches, so the simulation needs no locks. The loop runs as many
control ticks as the wall clock asks for, then sleeps; if it falls behind by more than
``MAX_LAG_S`` (a stalled machine) it skips ahead instead of bursting, and counts an overrun.

Faults: an exception anywhere in a control batch (not only inside ``RobotSim.tick``, which
brakes on its own faults) is reported as a fault (``fault: ...`` on the robot state, counted in
``loop_faults``) and the loop keeps ticking, so the arm brakes smoothly instead of freezing
where it was; after ``MAX_CONSECUTIVE_FAULTS`` failing batches in a row the loop gives up.
The Zenoh session reconnects by itself after a router restart (daemon.bus.session); while the
router is away the deciding daemon's liveliness token vanishes, so the arm holds.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable

import zenoh

from adapters.robot.render import FrameRecorder
from adapters.robot.sim import RobotSim
from daemon.bus import Received, declare_loop_liveliness_subscriber, declare_loop_subscriber
from daemon.config import IntentdConfig
from daemon.wire.keys import decision_key, directive_key, robot_estop_key, robot_state_key

log = logging.getLogger("intentd.robot.adapter")

MAX_LAG_S = 0.25
SLEEP_S = 0.002
MAX_CONSECUTIVE_FAULTS = 100


class RobotAdapter:
    """The robot adapter. ``session`` None runs without a bus (drive ``self.sim`` directly)."""

    def __init__(
        self,
        config: IntentdConfig,
        session: zenoh.Session | None = None,
        *,
        recorder: FrameRecorder | bool = False,
        telemetry: bool = False,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.config = config
        self.session = session
        self.prefix = config.bus.prefix
        self.sim = RobotSim(config.robot, prefix=self.prefix, wall_clock=wall_clock, telemetry=telemetry)
        rc = config.robot
        if recorder is True:
            recorder = FrameRecorder.from_config(self.sim.model, rc)
        self.recorder: FrameRecorder | None = recorder or None
        self.overruns = 0
        self.handler_errors = 0
        self.states_published = 0
        self.loop_faults = 0
        self._failing = 0  # consecutive failing control batches
        self.on_state: Callable[[RobotSim], None] | None = None  # hook, e.g. for tests

    # --- bus handlers (run on the loop thread) ------------------------------------------
    def _guard(self, fn: Callable[[Received], None]) -> Callable[[Received], None]:
        def handler(item: Received) -> None:
            try:
                fn(item)
            except Exception:  # noqa: BLE001 - a bad message must not kill the loop
                self.handler_errors += 1
                log.exception("error handling %s", item.key)

        return handler

    def _on_decision(self, item: Received) -> None:
        if item.kind == "put":
            result = self.sim.handle_decision(item.payload)  # keep-alive only
            log.debug("decision on %s at t=%.3f: %s", item.key, self.sim.t, result)

    def _on_directive(self, item: Received) -> None:
        if item.kind == "put":
            result = self.sim.handle_directive(item.payload)
            log.info("directive on %s at t=%.3f: %s", item.key, self.sim.t, result)

    def _on_liveliness(self, item: Received) -> None:
        self.sim.handle_liveliness(item.key, item.kind == "put")

    def _on_estop(self, item: Received) -> None:
        if item.kind == "put":
            self.sim.handle_estop(item.payload)

    # --- main loop ----------------------------------------------------------------------
    async def run(self, stop_event: asyncio.Event, duration: float | None = None) -> dict:
        """Run in real time until ``stop_event`` is set (or ``duration`` s); return the summary."""
        loop = asyncio.get_running_loop()
        declared: list = []
        publisher = None
        if self.session is not None:
            p = self.prefix
            stream = self.config.robot.stream or "*"
            decisions = decision_key(p, stream)
            declared.append(declare_loop_subscriber(self.session, decisions, loop, self._guard(self._on_decision)))
            declared.append(
                declare_loop_subscriber(self.session, directive_key(p, stream), loop, self._guard(self._on_directive))
            )
            declared.append(declare_loop_subscriber(self.session, robot_estop_key(p), loop, self._guard(self._on_estop)))
            declared.append(
                declare_loop_liveliness_subscriber(self.session, f"{p}/daemon/*", loop, self._guard(self._on_liveliness))
            )
            publisher = self.session.declare_publisher(
                robot_state_key(p), encoding=zenoh.Encoding.APPLICATION_JSON
            )
        sim = self.sim
        state_period = 1.0 / self.config.robot.state_hz
        next_state = sim.t
        t0 = time.monotonic() - sim.t
        try:
            while not stop_event.is_set():
                now = time.monotonic() - t0
                if duration is not None and sim.t >= duration:
                    break
                if now - sim.t > MAX_LAG_S:
                    self.overruns += 1
                    t0 = time.monotonic() - sim.t  # skip ahead: never burst to catch up
                    now = sim.t + sim.dt
                try:
                    while sim.t + 1e-9 < now:
                        sim.tick()
                        if self.recorder is not None:
                            self.recorder.capture(sim.data)
                        if sim.t + 1e-9 >= next_state:
                            next_state += state_period
                            self._publish_state(publisher)
                    self._failing = 0
                except Exception as exc:  # noqa: BLE001 - a fault stops the arm, never the loop
                    self._loop_fault(exc)
                    t0 = time.monotonic() - sim.t  # do not burst to catch up after a fault
                await asyncio.sleep(SLEEP_S)
        finally:
            for sub in declared:
                sub.undeclare()
            if publisher is not None:
                publisher.undeclare()
        return self.summary()

    def _loop_fault(self, exc: Exception) -> None:
        self.loop_faults += 1
        self._failing += 1
        message = f"control loop: {type(exc).__name__}: {exc}"
        if self.sim.safety.fault != message:
            log.exception("control loop fault; stopping the arm smoothly")
        self.sim.safety.on_fault(message)
        if self._failing >= MAX_CONSECUTIVE_FAULTS:
            raise RuntimeError(f"{self._failing} control batches failed in a row") from exc

    def _publish_state(self, publisher) -> None:
        """Publish the robot state; a failure is logged and counted, the control loop goes on."""
        try:
            if publisher is not None:
                publisher.put(self.sim.state().encode())
                self.states_published += 1
            if self.on_state is not None:
                self.on_state(self.sim)
        except Exception:  # noqa: BLE001 - reporting must never stop the arm's control
            self.handler_errors += 1
            log.exception("publishing the robot state failed")

    def summary(self) -> dict:
        """Fetches per trial (side, outcome, errors) plus counters, JSON-ready."""
        out = self.sim.summary()
        out.update(
            overruns=self.overruns,
            handler_errors=self.handler_errors,
            loop_faults=self.loop_faults,
            states_published=self.states_published,
            t_sim=self.sim.t,
        )
        return out
