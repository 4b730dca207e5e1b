"""The loop every device bridge runs: poll, re-chunk, publish, until stopped or out of time.

Device modules (:mod:`~adapters.sources.lsl`, :mod:`~adapters.sources.brainflow_source`) only
open the device, convert what one poll returns and handle their markers; chunking, the final
flush, the counts and the publisher's lifetime are the same for every device and live here.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from adapters.sources.publisher import BridgeStats, Rechunker, StreamPublisher
from daemon.wire import StreamInfo

#: What one poll of a device gives: samples (n, n_channels) in microvolts, Unix timestamps (n,).
Poll = tuple[np.ndarray, np.ndarray]


def run_bridge(
    session: zenoh.Session,
    prefix: str,
    info: StreamInfo,
    read: Callable[[int], Poll | None],
    *,
    chunk: int,
    poll_s: float,
    sleep_after_data: bool,
    duration: float | None = None,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
    on_start: Callable[[StreamPublisher], None] | None = None,
    after_read: Callable[[StreamPublisher], int] | None = None,
    at_end: Callable[[StreamPublisher], int] | None = None,
) -> BridgeStats:
    """Publish what ``read`` returns as ``info`` in chunks of ``chunk`` until ``stop``/``duration``.

    Parameters
    ----------
    session, prefix, info
        Where and what to publish; the publisher is declared here and closed on return.
    read : callable
        ``read(first)`` polls the device without blocking; ``first`` is the stream index its
        first sample will get. None when nothing arrived.
    chunk : int
        Samples per published chunk; the rest is flushed at the end.
    poll_s : float
        Sleep between polls.
    sleep_after_data : bool
        Also sleep after a poll that returned samples (devices that hand over their whole buffer
        at once); otherwise poll again at once, as more may be waiting.
    duration, stop, ready
        Run time (forever by default), the event that ends the loop, the event set once the
        publisher is declared and ``on_start`` has run.
    on_start : callable, optional
        Called with the declared publisher before ``ready`` is set.
    after_read, at_end : callable, optional
        Called after each poll (its chunks already published) and after the final flush; they
        publish the device's markers and return how many.

    Returns
    -------
    BridgeStats
    """
    stop = stop or threading.Event()
    stats = BridgeStats()
    rechunker = Rechunker(len(info.channels), chunk)
    end = None if duration is None else time.monotonic() + duration
    publisher = StreamPublisher(session, prefix, info)
    try:
        if on_start:
            on_start(publisher)
        if ready:
            ready.set()
        while not stop.is_set() and (end is None or time.monotonic() < end):
            got = read(stats.samples)
            if got is not None:
                samples, timestamps = got
                for block, t0 in rechunker.push(samples, timestamps):
                    publisher.publish(block, t0)
                    stats.chunks += 1
                stats.samples += len(timestamps)
            if after_read:
                stats.markers += after_read(publisher)
            if got is None or sleep_after_data:
                stop.wait(poll_s)
        if rechunker.pending:
            block, times = rechunker.flush()
            publisher.publish(block, times[0])
            stats.chunks += 1
        if at_end:
            stats.markers += at_end(publisher)
    finally:
        publisher.close()
    return stats
