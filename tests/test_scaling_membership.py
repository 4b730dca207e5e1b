"""Two daemons in one loop over a real Zenoh router: each serves the streams rendezvous hashing
with bounded loads gives it, says so on <prefix>/daemon/<id>/streams, and takes the other's when
that one stops."""

from __future__ import annotations

import asyncio

import numpy as np

from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.bus import open_session
from daemon.core.model import save_model
from daemon.service.assignment import assign
from daemon.service.daemon import IntentService
from tests.conftest import free_port
from tests.service_fixtures import Collector, client_bus, router_bus, service_config
from tests.tiny_model import CHANNELS, synthetic, tiny_model

DATA = synthetic(seed=6).data.astype(np.float32)
STREAMS = [f"m{i}" for i in range(6)]
IDS = ["alpha", "beta"]


def discovery_handovers(order: list[str], members: list[str], me: str) -> int:
    """Streams ``me`` opens and then hands over while the streams' first chunks arrive in
    ``order``: each new stream re-runs the bounded assignment, which can move one it serves."""
    known: list[str] = []
    serving: set[str] = set()
    n = 0
    for s in order:
        known.append(s)
        owners = assign(known, members)
        lost = {x for x in serving if owners[x] != me}
        n += len(lost)
        serving -= lost
        if owners[s] == me:
            serving.add(s)
    return n


def test_two_daemons_split_the_streams_and_one_takes_over(tmp_path):
    save_model(tiny_model(), tmp_path / "tiny.npz")
    port = free_port()
    router = open_session(router_bus(port))
    client = open_session(client_bus(port))
    expected = assign(STREAMS, IDS)
    assert set(expected.values()) == set(IDS)  # both get some (fixed ids: a fixed split)

    async def main():
        loop = asyncio.get_running_loop()
        cfg = lambda i: service_config(port, tmp_path, daemon_id=i, default_model=str(tmp_path / "tiny.npz"),  # noqa: E731
                                       status_hz=10.0)
        services = {i: IntentService(cfg(i)) for i in IDS}
        stops = {i: asyncio.Event() for i in IDS}
        tasks = {i: asyncio.create_task(services[i].run(stops[i])) for i in IDS}
        decisions = Collector(client, "intentd/*/decision", loop)
        status = Collector(client, "intentd/daemon/*/streams", loop)
        pubs: list[StreamPublisher] = []

        async def publish(n_chunks: int) -> None:
            for _ in range(n_chunks):
                for p in pubs:
                    i = p.seq % (len(DATA) - 16)
                    p.publish(DATA[i : i + 16], 1000.0 + p.seq / 160.0)
                await asyncio.sleep(0.01)

        try:
            await asyncio.wait_for(asyncio.gather(*(services[i].ready.wait() for i in IDS)), 15)
            await asyncio.sleep(0.3)
            # Sources as shipped: description put and answered by a queryable (the hand-over asks it).
            pubs.extend(StreamPublisher(client, "intentd", make_stream_info(s, list(CHANNELS), 160.0))
                        for s in STREAMS)
            await asyncio.sleep(0.2)
            await publish(1)  # every stream's first chunk: both daemons learn the same streams
            await asyncio.sleep(0.3)
            n0 = len(decisions.items)
            await publish(30)
            await asyncio.sleep(0.5)
            first = decisions.items[n0:]
            views = {m["daemon"]: m for m in status.items[-4:]}
            # The surviving daemon takes over at once after the other's clean stop.
            stops["beta"].set()
            await tasks["beta"]
            await asyncio.sleep(0.3)
            n = len(decisions.items)
            await publish(30)
            await asyncio.sleep(0.5)
            return first, views, decisions.items[n:], status.items[-1], services
        finally:
            for i in IDS:
                stops[i].set()
            await asyncio.gather(*tasks.values())
            for p in pubs:
                p.close()
            decisions.close()
            status.close()

    try:
        first, views, after, last_status, services = asyncio.run(main())
    finally:
        client.close()
        router.close()
    # Exclusive and as hashed: every stream decided, each by its owner only, once per chunk.
    by_stream = {s: {d["daemon"] for d in first if d["stream"] == s} for s in STREAMS}
    assert by_stream == {s: {expected[s]} for s in STREAMS}
    assert len(first) == 30 * len(STREAMS)
    for i in IDS:
        assert views[i]["members"] == IDS
        assert views[i]["streams"] == sorted(s for s in STREAMS if expected[s] == i)
    # After beta left: alpha decides every stream, the moved ones from a fresh window.
    assert {d["daemon"] for d in after} == {"alpha"}
    assert len(after) == 30 * len(STREAMS)
    moved = {s for s in STREAMS if expected[s] == "beta"}
    for s in moved:
        assert [d for d in after if d["stream"] == s][0]["reason"] == "warmup"
    assert last_status["daemon"] == "alpha" and last_status["members"] == ["alpha"]
    assert last_status["streams"] == STREAMS
    # Hand-overs happened only while the streams were being discovered, as predicted (none on
    # beta's leave: alpha only gains).
    for i in IDS:
        assert services[i].handed_over == discovery_handovers(STREAMS, IDS, i)
    assert services["alpha"].membership.changes >= 2
