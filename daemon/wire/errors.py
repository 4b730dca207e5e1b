"""Typed rejections for bytes that come from the bus."""

from __future__ import annotations


class WireError(ValueError):
    """A payload that does not follow docs/wire.md.

    ``kind`` is a short machine-readable reason used as a counter key on the status topic
    (``malformed``, ``version``, ``type``, ``size``, ``value``).
    """

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind
