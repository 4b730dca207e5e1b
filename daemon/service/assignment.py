"""Which daemon serves which stream: rendezvous (highest-random-weight) hashing. Pure functions.

Every daemon computes the same answer from the same inputs (the stream name and the set of
live daemon ids), so no leader and no shared state are needed. A stream goes to the member
with the highest weight ``h(stream, member)``; when a member joins it takes exactly the streams
for which it now has the highest weight, and when one leaves only its streams move, each to
its second choice (docs/scaling.md).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping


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


def assign(streams: Iterable[str], members: Iterable[str]) -> dict[str, str]:
    """``{stream: owner}`` for every stream (empty when there are no members)."""
    ms = sorted(set(members))
    if not ms:
        return {}
    return {s: owner(s, ms) for s in streams}  # type: ignore[misc]


def shares(assignment: Mapping[str, str], members: Iterable[str] = ()) -> dict[str, int]:
    """Streams per member (members without a stream count 0)."""
    out = {m: 0 for m in members}
    for m in assignment.values():
        out[m] = out.get(m, 0) + 1
    return out


def moved(before: Mapping[str, str], after: Mapping[str, str]) -> set[str]:
    """Streams present in both assignments whose owner changed."""
    return {s for s in before.keys() & after.keys() if before[s] != after[s]}
