"""The operator's console: a read-only client of the bus that serves a live page.

Layers: imports wire, bus and config only. :mod:`daemon.monitor.quality` is the pure signal
quality math, :mod:`daemon.monitor.state` the bounded picture of the bus, :mod:`~.bus` the
subscriptions, :mod:`~.server` the aiohttp page. :func:`start_monitor` wires them together.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import zenoh

from daemon.config import IntentdConfig
from daemon.monitor.bus import MonitorBus
from daemon.monitor.server import MonitorServer
from daemon.monitor.state import MonitorState


@dataclass
class Monitor:
    state: MonitorState
    bus: MonitorBus
    server: MonitorServer

    @property
    def url(self) -> str:
        return self.server.url

    async def close(self) -> None:
        await self.server.close()
        self.bus.close()


async def start_monitor(cfg: IntentdConfig, session: zenoh.Session) -> Monitor:
    """Subscribe on ``session`` and serve the page; ``await monitor.close()`` when done (the
    session stays the caller's)."""
    state = MonitorState(cfg.monitor, cfg.bus.prefix)
    bus = MonitorBus(state, session, asyncio.get_running_loop())
    bus.start()
    server = MonitorServer(cfg.monitor, state, collect=bus.collect_drops)
    try:
        await server.start()
    except BaseException:
        bus.close()
        raise
    return Monitor(state, bus, server)


__all__ = ["Monitor", "MonitorBus", "MonitorServer", "MonitorState", "start_monitor"]
