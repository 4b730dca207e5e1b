"""The monitor's subscriptions: read-only, bounded, every callback handed to the loop.

The monitor declares subscribers and liveliness subscribers only, and asks sources for their
descriptions (a ``get`` on ``<prefix>/<stream>/info``, as the daemon does on a late join); it
publishes nothing. What Zenoh's threads hand over is bounded by :class:`~daemon.bus.Backlog`
(EEG and the JSON keys apart, so a flood of EEG cannot starve the status); the excess is
counted in ``MonitorState.dropped``.
"""

from __future__ import annotations

import asyncio
import logging
import time

import zenoh

from daemon.bus import (
    Backlog,
    Received,
    declare_loop_liveliness_subscriber,
    declare_loop_subscriber,
    query_to_loop,
)
from daemon.monitor.state import MonitorState, Outcome
from daemon.wire.keys import info_key

log = logging.getLogger("intentd.monitor")

EEG_BACKLOG = 4096
JSON_BACKLOG = 1024
INFO_QUERY_EVERY_S = 1.0


class MonitorBus:
    """Feeds :class:`MonitorState` from a Zenoh session; :meth:`close` undeclares everything."""

    def __init__(self, state: MonitorState, session: zenoh.Session, loop: asyncio.AbstractEventLoop) -> None:
        self.state = state
        self.session = session
        self.loop = loop
        self.eeg_backlog = Backlog(EEG_BACKLOG)
        self.json_backlog = Backlog(JSON_BACKLOG)
        self._asked: dict[str, float] = {}
        self._subs: list[zenoh.Subscriber] = []

    def start(self) -> None:
        p, z, loop = self.state.prefix, self.session, self.loop
        self._subs.append(declare_loop_subscriber(z, f"{p}/*/eeg", loop, self.deliver, self.eeg_backlog))
        for key in (f"{p}/*/info", f"{p}/*/markers", f"{p}/*/decision", f"{p}/*/directive", f"{p}/*/status",
                    f"{p}/*/calibration",
                    f"{p}/daemon/*/streams", f"{p}/robot/state", f"{p}/robot/estop"):
            self._subs.append(declare_loop_subscriber(z, key, loop, self.deliver, self.json_backlog))
        self._subs.append(declare_loop_liveliness_subscriber(z, f"{p}/daemon/*", loop, self.deliver))
        query_to_loop(z, f"{p}/*/info", loop, self.deliver)  # the sources already running

    def deliver(self, item: Received) -> None:
        """On the loop: one message into the state; a chunk of an undescribed stream asks its source."""
        try:
            outcome = self.state.ingest(item.key, item.payload, item.kind, item.received or time.time())
        except Exception:  # noqa: BLE001 - a fault on one message must not stop the page
            self.state.malformed["internal"] += 1
            log.exception("monitor: message on %s dropped", item.key)
            return
        if outcome == Outcome.NEED_INFO:
            where = self.state.classify(item.key)
            assert where is not None
            stream = where[1]
            now = time.monotonic()
            if now - self._asked.get(stream, -INFO_QUERY_EVERY_S) >= INFO_QUERY_EVERY_S:
                self._asked[stream] = now
                if len(self._asked) > 4 * self.state.cfg.max_streams:
                    self._asked.clear()
                query_to_loop(self.session, info_key(self.state.prefix, stream), self.loop, self.deliver)

    def collect_drops(self) -> None:
        """Move the backlogs' overflow counts into the state (shown on the page)."""
        for backlog in (self.eeg_backlog, self.json_backlog):
            for key, n in backlog.take_dropped().items():
                self.state.dropped[key.rsplit("/", 1)[-1]] += n

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()
