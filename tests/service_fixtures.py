"""Real Zenoh on loopback for service tests: an in-process router, sessions that connect to it,
and an in-process daemon task. Everything opened here is undeclared and closed."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from pathlib import Path

import zenoh

from daemon.bus import declare_loop_subscriber, open_session
from daemon.config import BusConfig, IntentdConfig, parse_config
from daemon.service.daemon import IntentService
from tests.conftest import free_port


def router_bus(port: int) -> BusConfig:
    return BusConfig(mode="router", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)


def client_bus(port: int, mode: str = "client") -> BusConfig:
    return BusConfig(mode=mode, connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)


def service_config(port: int, model_dir: Path, **service) -> IntentdConfig:
    tree = {
        "bus": client_bus(port).model_dump(),
        # Tests publish in bursts faster than real time: a backlog there is not stale data
        # (tests of service.max_data_age_s set it).
        "service": {"model_dir": str(model_dir), "max_data_age_s": 3600.0, **service},
        "engine": {"decision": {"threshold": 0.55, "queue": 8}},
    }
    return parse_config(tree, {})


class Collector:
    """Subscribes on the loop and keeps decoded JSON messages per key."""

    def __init__(self, session: zenoh.Session, key: str, loop: asyncio.AbstractEventLoop) -> None:
        self.items: list[dict] = []
        self.sub = declare_loop_subscriber(session, key, loop, lambda r: self.items.append(json.loads(r.payload)))

    async def wait_for(self, n: int, timeout: float = 30.0) -> list[dict]:
        deadline = asyncio.get_running_loop().time() + timeout
        while len(self.items) < n:
            if asyncio.get_running_loop().time() > deadline:
                raise TimeoutError(f"got {len(self.items)} of {n} messages")
            await asyncio.sleep(0.02)
        return self.items

    def close(self) -> None:
        self.sub.undeclare()


@contextlib.asynccontextmanager
async def running_system(model_dir: Path, **service) -> AsyncIterator[tuple[IntentService, zenoh.Session, int]]:
    """Router + daemon (own client session) + a client session for the test."""
    port = free_port()
    router = open_session(router_bus(port))
    client = open_session(client_bus(port))
    svc = IntentService(service_config(port, model_dir, **service))
    stop = asyncio.Event()
    task = asyncio.create_task(svc.run(stop))
    try:
        await asyncio.wait_for(svc.ready.wait(), 10)
        await asyncio.sleep(0.3)  # let routes propagate through the router
        yield svc, client, port
    finally:
        stop.set()
        await asyncio.wait_for(task, 10)
        client.close()
        router.close()
