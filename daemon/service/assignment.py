"""Which daemon serves which stream: rendezvous hashing with bounded loads. Pure functions.

Every daemon computes the same answer from the same inputs (the set of streams and the set of
live daemon ids), so no leader and no shared state are needed. Each stream ranks the members by
the weight ``h(stream, member)`` (plain rendezvous hashing gives it to the first). With bounded
loads (Mirrokni, Thorup and Zadimoghaddam, "Consistent Hashing with Bounded Loads", 2018) each
member takes at most ``ceil((1 + eps) * streams / members)`` streams: the streams are placed
one by one, in an order fixed by another hash of their names, each with the highest-weight
member that still has room. Joins and leaves still move few streams, but not only the joiner's
or the leaver's (docs/scaling.md).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping
from fractions import Fraction
from math import ceil

# The load bound's eps: no member takes more than ceil(1.2 x) the mean share. Smaller eps is
# tighter but moves more streams per change (the paper's bound grows as 1/eps^2). Every daemon of
# a deployment must use the same value, so it is a constant, not a setting.
LOAD_EPS = Fraction(1, 5)


def weight(stream: str, member: str) -> int:
    """The rendezvous weight of ``member`` for ``stream``: 64 bits of BLAKE2b of both names.

    A keyed cryptographic hash, not ``hash()``: it is the same in every process and on every
    machine (Python salts ``hash`` of strings per process).
    """
    h = hashlib.blake2b(member.encode(), digest_size=8, key=stream.encode()[:64],
                        person=b"intentd-hrw")
    # The stream is the key only up to 64 bytes; the rest goes into the message so that long
    # names sharing a prefix still get independent weights.
    h.update(b"\x00" + stream.encode()[64:])
    return int.from_bytes(h.digest(), "big")


def owner(stream: str, members: Iterable[str]) -> str | None:
    """The member that serves ``stream`` (None when there are no members).

    Ties (equal 64-bit weights) go to the smaller id, so the answer never depends on the
    order of ``members``.
    """
    best: tuple[int, str] | None = None
    for m in members:
        key = (weight(stream, m), m)
        if best is None or key[0] > best[0] or (key[0] == best[0] and key[1] < best[1]):
            best = key
    return None if best is None else best[1]


def ranking(stream: str, members: Iterable[str]) -> list[str]:
    """The members by decreasing weight for ``stream`` (ties: the smaller id first)."""
    return sorted(set(members), key=lambda m: (-weight(stream, m), m))


def rendezvous(streams: Iterable[str], members: Iterable[str]) -> dict[str, str]:
    """Plain rendezvous hashing: ``{stream: owner}``, each stream with its first choice."""
    ms = sorted(set(members))
    if not ms:
        return {}
    return {s: owner(s, ms) for s in streams}  # type: ignore[misc]


def capacity(n_streams: int, n_members: int, eps: Fraction | float = LOAD_EPS) -> int:
    """Most streams one member takes: ``ceil((1 + eps) * n_streams / n_members)`` (exact
    arithmetic, so that every machine rounds alike; a float eps is read as its decimal: 0.05
    is 1/20, not the binary fraction just above it, which would round 21 up to 22)."""
    e = Fraction(eps).limit_denominator(10**6)
    return ceil((1 + e) * n_streams / n_members) if n_members else 0


def placement_order(stream: str) -> bytes:
    """The key that orders the streams for placement: a hash, so no name pattern (``p00``,
    ``p01`` ...) favours a member, and independent of the weights."""
    return hashlib.blake2b(stream.encode(), digest_size=8, person=b"intentd-order").digest()


def assign(streams: Iterable[str], members: Iterable[str], eps: Fraction | float = LOAD_EPS) -> dict[str, str]:
    """``{stream: owner}`` by rendezvous hashing with bounded loads (empty when there are no members).

    A pure function of the *sets* of streams and members: the streams are placed in
    :func:`placement_order`, each with its highest-weight member below :func:`capacity`.
    """
    ms = sorted(set(members))
    if not ms:
        return {}
    ss = sorted(set(streams), key=lambda s: (placement_order(s), s))
    cap = capacity(len(ss), len(ms), eps)
    load = dict.fromkeys(ms, 0)
    out: dict[str, str] = {}
    for s in ss:
        m = next(m for m in ranking(s, ms) if load[m] < cap)  # cap * members >= streams: one has room
        out[s] = m
        load[m] += 1
    return out


def shares(assignment: Mapping[str, str], members: Iterable[str] = ()) -> dict[str, int]:
    """Streams per member (members without a stream count 0)."""
    out = {m: 0 for m in members}
    for m in assignment.values():
        out[m] = out.get(m, 0) + 1
    return out


def moved(before: Mapping[str, str], after: Mapping[str, str]) -> set[str]:
    """Streams present in both assignments whose owner changed."""
    return {s for s in before.keys() & after.keys() if before[s] != after[s]}
