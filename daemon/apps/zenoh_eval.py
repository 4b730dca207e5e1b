"""Real-time evaluation through Zenoh: replay a recording to an in-process daemon, collect decisions.

An in-process router (or the given endpoint), a :class:`daemon.service.daemon.IntentService`
with the model as its default model, a :class:`adapters.sources.publisher.StreamPublisher`
driven by :func:`adapters.sources.replay.replay` (``speed`` x real time) and a subscriber on the
stream's decisions. The result is a :class:`~daemon.offline.evaluation.Trace` of the published
decisions, scored like the full-speed path's ``published`` trace.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from adapters.sources.publisher import StreamPublisher
from adapters.sources.replay import replay
from daemon.bus import declare_loop_subscriber, free_port, open_session
from daemon.config import BusConfig, parse_config
from daemon.config.engine import DecisionConfig
from daemon.datasets import Recording
from daemon.offline.evaluation import LABEL_CODE, Trace, stream_info_of
from daemon.service.daemon import IntentService
from daemon.wire.keys import decision_key

STREAM = "eval"



async def _wait(predicate, timeout: float, what: str) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not predicate():
        if loop.time() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        await asyncio.sleep(0.01)


async def stream_zenoh_async(
    model_path: str | Path,
    recording: Recording,
    chunk: int = 16,
    speed: float = 1.0,
    decision: DecisionConfig | None = None,
    timeout: float = 600.0,
    progress: Callable[[int], object] | None = None,
) -> Trace:
    """Replay ``recording`` over a loopback Zenoh router to an in-process daemon.

    Parameters
    ----------
    model_path : path
        The model artifact the daemon serves (its default model).
    recording : Recording
        Samples in microvolts at the recording's rate.
    chunk : int
        Samples per published chunk; the daemon publishes one decision per chunk.
    speed : float
        Replay pace (1.0 = real time).
    decision : DecisionConfig, optional
        Decision stage of the daemon (default: the model's).
    timeout : float
        Give up (TimeoutError) when decisions stop arriving for this long.
    progress : callable, optional
        Called with the size of each replayed chunk (a tqdm bar's ``update``).
    """
    from daemon.core.model import load_model

    decision = decision or load_model(model_path).engine.decision
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    client_bus = BusConfig(mode="client", connect=[ep], multicast_scouting=False)
    router = open_session(BusConfig(mode="router", listen=[ep], multicast_scouting=False))
    client = open_session(client_bus)
    loop = asyncio.get_running_loop()
    got: list[tuple[int, float, int]] = []

    def on_decision(item) -> None:  # runs on the loop, never blocks a Zenoh thread
        d = json.loads(item.payload)
        got.append((int(d["seq"]), np.nan if d["p_right"] is None else float(d["p_right"]), LABEL_CODE[d["label"]]))

    with tempfile.TemporaryDirectory() as empty:
        cfg = parse_config({
            "bus": client_bus.model_dump(),
            "engine": {"decision": decision.model_dump()},
            # Replayed faster than real time on purpose: the backlog is expected, not stale data.
            "service": {"model_dir": empty, "default_model": str(Path(model_path).resolve()),
                        "queue_chunks": 1_000_000, "max_data_age_s": 3600.0},
        }, {})
        svc = IntentService(cfg)
        stop = asyncio.Event()
        task = asyncio.create_task(svc.run(stop))
        sub = declare_loop_subscriber(client, decision_key(cfg.bus.prefix, STREAM), loop, on_decision)
        publisher = None
        try:
            await asyncio.wait_for(svc.ready.wait(), 30)
            publisher = StreamPublisher(client, cfg.bus.prefix, stream_info_of(recording, STREAM))
            await _wait(lambda: STREAM in svc.streams and svc.streams[STREAM].session.info is not None,
                        30, "the daemon to receive the stream description")
            await _wait(lambda: publisher.eeg_publisher.matching_status.matching, 30, "the daemon's EEG route")
            halt = threading.Event()
            replay_task = asyncio.create_task(
                asyncio.to_thread(replay, recording, publisher, chunk=chunk, speed=speed, stop=halt,
                                  progress=progress))
            n_chunks = -(-recording.n_samples // chunk)
            last = recording.n_samples - 1
            try:
                count = 0
                idle_deadline = loop.time() + timeout
                while not (got and got[-1][0] >= last):
                    if len(got) != count:
                        count, idle_deadline = len(got), loop.time() + timeout
                    if loop.time() > idle_deadline:
                        raise TimeoutError(f"got {len(got)} of {n_chunks} decisions")
                    await asyncio.sleep(0.02)
            finally:
                halt.set()
                await replay_task
        finally:
            sub.undeclare()
            if publisher is not None:
                publisher.close()
            stop.set()
            await asyncio.wait_for(task, 30)
            client.close()
            router.close()
    arr = np.array(got, dtype=float).reshape(-1, 3)
    return Trace(arr[:, 0].astype(np.int64), arr[:, 1], arr[:, 2].astype(np.int64))


def stream_zenoh(model_path: str | Path, recording: Recording, **kwargs) -> Trace:
    """Blocking wrapper of :func:`stream_zenoh_async`."""
    return asyncio.run(stream_zenoh_async(model_path, recording, **kwargs))
