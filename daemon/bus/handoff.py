"""Hand-off from Zenoh's callback threads into an asyncio loop.

Zenoh runs callbacks on its own threads; a callback that blocks can hang the process at exit.
The callbacks here copy what they need out of the sample and schedule a function on the loop
with ``loop.call_soon_threadsafe``; they never wait for the loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import zenoh


@dataclass(frozen=True)
class Received:
    """What a subscriber callback hands to the loop: plain bytes and strings, no Zenoh objects."""

    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None
    kind: str  # "put" or "delete"
    received: float = 0.0  # wall-clock time (s) when Zenoh handed the sample over


def to_received(sample: zenoh.Sample) -> Received:
    attachment = sample.attachment
    return Received(
        key=str(sample.key_expr),
        payload=sample.payload.to_bytes(),
        encoding=str(sample.encoding),
        attachment=attachment.to_bytes() if attachment is not None else None,
        kind="delete" if sample.kind == zenoh.SampleKind.DELETE else "put",
        received=time.time(),
    )


class Backlog:
    """Bounds what Zenoh threads have handed to the loop but the loop has not yet run.

    ``loop.call_soon_threadsafe`` queues without limit: a publisher flooding faster than the
    loop drains would grow memory without bound. Beyond ``limit`` items in flight a sample is
    dropped in the Zenoh thread and counted per key (``dropped``); the lock is held for a
    counter update only, never while waiting for the loop.
    """

    def __init__(self, limit: int) -> None:
        if limit < 1:
            raise ValueError("backlog limit must be >= 1")
        self.limit = limit
        self.in_flight = 0
        self.high_water = 0
        self.dropped: Counter[str] = Counter()
        self._lock = threading.Lock()

    def admit(self, key: str) -> bool:
        with self._lock:
            if self.in_flight >= self.limit:
                self.dropped[key] += 1
                return False
            self.in_flight += 1
            self.high_water = max(self.high_water, self.in_flight)
            return True

    def release(self) -> None:
        with self._lock:
            self.in_flight -= 1

    def take_dropped(self) -> Counter[str]:
        """The drops counted since the last call (and reset them)."""
        with self._lock:
            out, self.dropped = self.dropped, Counter()
        return out


def loop_callback(
    loop: asyncio.AbstractEventLoop,
    deliver: Callable[[Received], None],
    backlog: Backlog | None = None,
) -> Callable[[zenoh.Sample], None]:
    """A Zenoh callback that converts the sample and calls ``deliver`` on ``loop``."""
    if backlog is None:

        def callback(sample: zenoh.Sample) -> None:
            item = to_received(sample)
            # The loop may already be closed during shutdown: drop silently, never block.
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(deliver, item)

        return callback

    def run(item: Received) -> None:
        backlog.release()
        deliver(item)

    def bounded(sample: zenoh.Sample) -> None:
        if not backlog.admit(str(sample.key_expr)):
            return
        item = to_received(sample)
        try:
            loop.call_soon_threadsafe(run, item)
        except RuntimeError:  # loop closed during shutdown
            backlog.release()

    return bounded


def declare_loop_subscriber(
    session: zenoh.Session,
    key_expr: str,
    loop: asyncio.AbstractEventLoop,
    deliver: Callable[[Received], None],
    backlog: Backlog | None = None,
) -> zenoh.Subscriber:
    """Declare a subscriber whose samples are delivered on ``loop``; undeclare it when done.

    With ``backlog``, at most ``backlog.limit`` samples wait for the loop (excess counted)."""
    return session.declare_subscriber(key_expr, loop_callback(loop, deliver, backlog))


def declare_loop_liveliness_subscriber(
    session: zenoh.Session,
    key_expr: str,
    loop: asyncio.AbstractEventLoop,
    deliver: Callable[[Received], None],
    history: bool = True,
) -> zenoh.Subscriber:
    """Liveliness changes (token appeared: put, vanished: delete) delivered on ``loop``."""
    return session.liveliness().declare_subscriber(
        key_expr, loop_callback(loop, deliver), history=history
    )


def query_to_loop(
    session: zenoh.Session,
    selector: str,
    loop: asyncio.AbstractEventLoop,
    deliver: Callable[[Received], None],
    timeout: float = 2.0,
) -> None:
    """Send a ``get`` whose successful replies are delivered on ``loop`` (never blocks)."""

    def on_reply(reply: zenoh.Reply) -> None:
        ok = reply.ok
        if ok is None:
            return
        item = to_received(ok)
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(deliver, item)

    session.get(selector, on_reply, timeout=timeout)
