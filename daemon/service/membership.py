"""Daemon membership from Zenoh liveliness, and the streams this daemon owns under it.

Every daemon declares the token ``<prefix>/daemon/<id>``; the set of those tokens is the
membership. Each daemon watches it with a liveliness subscriber (with history) and one initial
liveliness ``get``, and computes stream ownership with rendezvous hashing with bounded loads
(:mod:`daemon.service.assignment`) over what it sees: the members, and the streams whose chunks
it receives (every daemon receives every stream's chunks). There is no leader and no shared
state: daemons that see the same tokens and the same streams agree on every stream's owner.

:class:`Membership` is the state (no Zenoh, no asyncio); :func:`watch` connects it to a
session, handing every change to the loop (Zenoh callbacks never block).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

import zenoh

from daemon.bus import Received, declare_loop_liveliness_subscriber
from daemon.service.assignment import assign
from daemon.wire.keys import daemon_of

log = logging.getLogger("intentd.membership")


class Membership:
    """The live daemon ids this daemon sees (always including itself), the streams it knows of,
    and the assignment of those streams to those members.

    Parameters
    ----------
    self_id : str
        This daemon's id (its own token is ``<prefix>/daemon/<self_id>``).
    prefix : str
        Key prefix (``bus.prefix``).
    """

    def __init__(self, self_id: str, prefix: str) -> None:
        self.self_id = self_id
        self.prefix = prefix
        self.members: set[str] = {self_id}
        self.changes = 0  # membership changes seen (joins + leaves of others)
        self.streams: dict[str, float] = {}  # known stream -> when its last chunk came (monotonic s)
        self._owners: dict[str, str] | None = None  # the assignment; None: recompute

    def apply(self, key: str, alive: bool) -> bool:
        """A token ``key`` appeared (``alive``) or vanished; True if the membership changed.

        Our own token is never removed: a daemon that lost its router still serves what it
        serves until it sees the others again (docs/scaling.md, "Partition").
        """
        member = daemon_of(key, self.prefix)
        if member is None or member == self.self_id:
            return False
        if alive == (member in self.members):
            return False
        (self.members.add if alive else self.members.discard)(member)
        self.changes += 1
        self._owners = None
        log.info("daemon %s %s; members: %s", member, "joined" if alive else "left", ", ".join(sorted(self.members)))
        return True

    def see(self, stream: str, now: float) -> bool:
        """A chunk of ``stream`` arrived at ``now``; True if the stream is new (the assignment
        may have changed: rebalance)."""
        new = stream not in self.streams
        self.streams[stream] = now
        if new:
            self._owners = None
        return new

    def forget(self, now: float, after_s: float) -> list[str]:
        """Forget the streams without a chunk for more than ``after_s``; returns them (if any,
        the assignment may have changed: rebalance)."""
        gone = [s for s, t in self.streams.items() if now - t > after_s]
        for s in gone:
            del self.streams[s]
        if gone:
            self._owners = None
        return gone

    def owners(self) -> dict[str, str]:
        """The assignment of the known streams (computed once per change of either set)."""
        if self._owners is None:
            self._owners = assign(self.streams, self.members)
        return self._owners

    def owner(self, stream: str) -> str:
        """The member that serves ``stream`` in this daemon's view. A stream not known yet (a
        description before its first chunk) is placed as if it were."""
        owners = self.owners()
        if stream in owners:
            return owners[stream]
        return assign([*self.streams, stream], self.members).get(stream, self.self_id)

    def serves(self, stream: str) -> bool:
        return self.owner(stream) == self.self_id


async def watch(
    session: zenoh.Session,
    membership: Membership,
    loop: asyncio.AbstractEventLoop,
    on_change: Callable[[], None],
    timeout: float = 1.0,
) -> zenoh.Subscriber:
    """Follow the tokens under ``<prefix>/daemon/*``; return the subscriber (undeclare it when done).

    Returns once the initial ``get`` has been answered (or ``timeout`` s passed), so the caller
    knows the daemons already running before it serves anything. ``on_change`` runs on the loop
    after every change.
    """
    key = f"{membership.prefix}/daemon/*"

    heard: set[str] = set()  # tokens the subscriber already reported (put or delete)

    def deliver(item: Received) -> None:
        heard.add(item.key)
        if membership.apply(item.key, item.kind == "put"):
            on_change()

    sub = declare_loop_liveliness_subscriber(session, key, loop, deliver, history=True)

    def initial() -> list[str]:
        # A blocking get in a worker thread: the replies come on Zenoh's threads into the FIFO.
        return [str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=timeout) if r.ok is not None]

    try:
        keys = await asyncio.to_thread(initial)
    except Exception:  # noqa: BLE001 - the subscriber's history still tells us the members
        log.warning("initial liveliness query failed; relying on the subscriber", exc_info=True)
        keys = []
    # The subscriber is newer than a reply: a token it reported gone stays gone.
    if any([membership.apply(k, True) for k in keys if k not in heard]):
        on_change()
    return sub
