"""Hand-off from Zenoh's callback threads into an asyncio loop.

Zenoh runs callbacks on its own threads; a callback that blocks can hang the process at exit.
The callbacks here copy what they need out of the sample and schedule a function on the loop
with ``loop.call_soon_threadsafe``; they never wait for the loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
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


def loop_callback(
    loop: asyncio.AbstractEventLoop, deliver: Callable[[Received], None]
) -> Callable[[zenoh.Sample], None]:
    """A Zenoh callback that converts the sample and calls ``deliver`` on ``loop``."""

    def callback(sample: zenoh.Sample) -> None:
        item = to_received(sample)
        # The loop may already be closed during shutdown: drop silently, never block.
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(deliver, item)

    return callback


def declare_loop_subscriber(
    session: zenoh.Session,
    key_expr: str,
    loop: asyncio.AbstractEventLoop,
    deliver: Callable[[Received], None],
) -> zenoh.Subscriber:
    """Declare a subscriber whose samples are delivered on ``loop``; undeclare it when done."""
    return session.declare_subscriber(key_expr, loop_callback(loop, deliver))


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
