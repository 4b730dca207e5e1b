"""The daemon-level status message (``<prefix>/daemon/<id>/streams``): what one daemon serves."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from daemon.wire.messages import Finite, _Message


class DaemonStreams(_Message):
    """Published by every daemon at ``service.status_hz``: the members it sees, the streams it serves.

    An operator reads the assignment from these (``<prefix>/daemon/*/streams``); two daemons
    listing the same stream is a split view (docs/scaling.md).
    """

    type: Literal["daemon_streams"] = "daemon_streams"
    daemon: str = Field(min_length=1)
    members: list[str]  # live daemon ids this daemon sees (itself included), sorted
    streams: list[str]  # streams it serves now, sorted
    t: Finite
