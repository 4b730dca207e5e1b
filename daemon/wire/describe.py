"""A stream description from its fields, with a ``desc_id`` that changes whenever one does.

Sources publish it (``adapters.sources.publisher.make_stream_info`` wraps it); the offline
evaluation builds the same description for a recording it feeds to the daemon's own code.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

from daemon.wire.keys import valid_stream_name
from daemon.wire.messages import StreamInfo


def make_desc_id(*parts: object) -> int:
    """A stable 32-bit id of a description: the CRC32 of its defining fields."""
    return zlib.crc32("\x1f".join(map(str, parts)).encode())


def describe_stream(
    stream: str,
    channels: Sequence[str],
    sfreq: float,
    *,
    dtype: str = "float32",
    units: str = "uV",
    scale: float = 1.0,
    source: str = "",
    subject: str = "",
) -> StreamInfo:
    """A validated :class:`StreamInfo`; ``desc_id`` from every defining field.

    Raises
    ------
    ValueError
        Invalid stream name or fields (the message says which).
    """
    if not valid_stream_name(stream):
        raise ValueError(f"stream name {stream!r} must be one key chunk (no / * $ ? # or spaces)")
    desc_id = make_desc_id(stream, channels, sfreq, dtype, units, scale, source, subject)  # as given: a
    # tuple and a list of the same names have different ids, as they had before this module
    try:
        return StreamInfo(
            stream=stream, channels=list(channels), sfreq=float(sfreq), dtype=dtype, units=units,
            scale=scale, desc_id=desc_id, source=source, subject=subject,
        )
    except ValueError as exc:
        raise ValueError(f"invalid stream description: {exc}") from None
