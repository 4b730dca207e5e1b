"""Safety gate: which decisions and directives to accept, and whether the arm must stop right now.

The arm stops smoothly (ruckig to zero velocity) while any of these holds, highest first:
an engaged e-stop, a fault in the control loop, the deciding daemon's liveliness token is absent,
or no valid decision arrived for ``stale_after_s`` (the daemon publishes one per processed chunk,
so silence means the EEG path is down). Decisions are refused, counted by reason and logged when
malformed (any :class:`WireError` kind), too old or from the future (``t_published`` vs the wall
clock). Decisions only keep the arm alive; motion comes from directives (one per committed
intention), refused the same way (``directive_<kind>``), and also when their ``id`` was seen
before (a repeat must not start a second fetch) or their daemon's token is absent; a directive
is acted on when its side is left/right and its probability at least ``min_probability``.
Times: ``now`` is simulated time (the adapter's sim runs in step with the wall clock);
``wall`` is Unix time, the clock of ``t_published``.
"""

from __future__ import annotations

import logging
from collections import Counter, deque

from daemon.config.robot import RobotConfig
from daemon.wire import Decision, Directive, EStop, WireError, decode_json

log = logging.getLogger("intentd.robot.safety")

SEEN_IDS = 4096  # directive ids remembered for de-duplication (hours of directives)


class SafetyMonitor:
    def __init__(self, cfg: RobotConfig, prefix: str = "intentd") -> None:
        self.cfg = cfg
        self.token_prefix = f"{prefix}/daemon/"
        self.refused: Counter[str] = Counter()
        self.accepted = 0
        self.directives_accepted = 0
        self._seen: set[str] = set()
        self._seen_order: deque[str] = deque()
        self.last_decision_t: float | None = None  # sim time of the last valid decision
        self.daemon: str | None = None  # id of the daemon whose decisions we follow
        self.alive: set[str] = set()
        self.estop: str | None = None
        self.fault: str | None = None

    # --- inputs -------------------------------------------------------------------------
    def on_decision(self, payload: bytes | Decision, now: float, wall: float) -> Decision | None:
        """Validate a decision; return it if it is fresh (refusals are counted and logged).

        Any well-formed, fresh decision (also label ``none``) keeps the robot alive; it never
        moves the arm (that is what directives do, :meth:`on_directive`).
        """
        if isinstance(payload, Decision):
            d = payload
        else:
            try:
                d = decode_json(payload, Decision)
            except WireError as exc:
                self._refuse(exc.kind, str(exc))
                return None
        age = wall - d.t_published
        if age > self.cfg.max_decision_age_s:
            self._refuse("too_old", f"decision seq {d.seq} is {age:.3f} s old")
            return None
        if age < -self.cfg.max_clock_skew_s:
            self._refuse("future", f"decision seq {d.seq} is {-age:.3f} s in the future")
            return None
        self.accepted += 1
        self.last_decision_t = now
        if d.daemon:
            self.daemon = d.daemon
        return d

    def on_directive(self, payload: bytes | Directive, wall: float) -> Directive | None:
        """Validate a directive; return it if it is fresh, new and from a live daemon."""
        if isinstance(payload, Directive):
            d = payload
        else:
            try:
                d = decode_json(payload, Directive)
            except WireError as exc:
                self._refuse(f"directive_{exc.kind}", str(exc))
                return None
        if d.id in self._seen:
            # Not a fault (Zenoh may redeliver, a recorder may replay): counted, logged quietly.
            self.refused["directive_repeated"] += 1
            log.debug("directive %s seen before: ignored", d.id)
            return None
        age = wall - d.t_published
        if age > self.cfg.max_decision_age_s:
            self._refuse("directive_too_old", f"directive {d.id} is {age:.3f} s old")
            return None
        if age < -self.cfg.max_clock_skew_s:
            self._refuse("directive_future", f"directive {d.id} is {-age:.3f} s in the future")
            return None
        if self.cfg.require_liveliness and d.daemon and d.daemon not in self.alive:
            self._refuse("directive_not_alive", f"directive {d.id} from daemon {d.daemon} without a token")
            return None
        self._remember(d.id)
        self.directives_accepted += 1
        return d

    def _remember(self, directive_id: str) -> None:
        self._seen.add(directive_id)
        self._seen_order.append(directive_id)
        if len(self._seen_order) > SEEN_IDS:
            self._seen.discard(self._seen_order.popleft())

    def actionable(self, d: Directive) -> str | None:
        """The side to fetch if ``d`` names left/right with enough probability, else None."""
        if d.side not in ("left", "right"):
            return None
        if d.probability is None or d.probability < self.cfg.min_probability:
            self.refused["low_probability"] += 1
            return None
        return d.side

    def on_liveliness(self, key: str, alive: bool) -> None:
        """A liveliness token ``<prefix>/daemon/<id>`` appeared (alive) or vanished."""
        daemon_id = key[len(self.token_prefix):] if key.startswith(self.token_prefix) else key
        if alive:
            self.alive.add(daemon_id)
        else:
            self.alive.discard(daemon_id)
            log.warning("daemon %s liveliness token vanished", daemon_id)

    def on_estop(self, payload: bytes | EStop) -> EStop | None:
        try:
            msg = payload if isinstance(payload, EStop) else decode_json(payload, EStop)
        except WireError as exc:
            # A garbled e-stop is treated as an engage: stopping is the safe reading.
            self._refuse(f"estop_{exc.kind}", str(exc))
            self.estop = "malformed estop message"
            return None
        if msg.engage:
            self.estop = msg.reason or "estop"
            log.warning("e-stop engaged: %s", self.estop)
        else:
            self.estop = None
            self.fault = None  # releasing the e-stop is also the operator's fault reset
            log.info("e-stop released")
        return msg

    def on_fault(self, message: str) -> None:
        self.fault = message

    # --- state --------------------------------------------------------------------------
    def halt_reason(self, now: float) -> str | None:
        """Why the arm must be stopped at sim time ``now``, or None if it may move."""
        if self.estop is not None:
            return f"estop: {self.estop}"
        if self.fault is not None:
            return f"fault: {self.fault}"
        if self.cfg.require_liveliness:
            if self.daemon is not None and self.daemon not in self.alive:
                return "liveliness_lost"
            if self.daemon is None and not self.alive:
                return "no_daemon"
        if self.last_decision_t is None:
            return "no_decisions"
        if now - self.last_decision_t > self.cfg.stale_after_s:
            return "stale"
        return None

    def _refuse(self, kind: str, message: str) -> None:
        self.refused[kind] += 1
        log.warning("refused %s (%s): %s", "directive" if kind.startswith("directive") else "decision",
                    kind, message)
