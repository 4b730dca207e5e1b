"""Key expressions of the bus (docs/wire.md, "Key expressions")."""

from __future__ import annotations

import re

_STREAM_RE = re.compile(r"^[^/*$?#\s]+$")


def valid_stream_name(name: str) -> bool:
    """A stream name is one key chunk: no ``/``, wildcards, ``$``, ``?``, ``#`` or spaces."""
    return bool(_STREAM_RE.match(name))


def eeg_key(prefix: str, stream: str) -> str:
    return f"{prefix}/{stream}/eeg"


def info_key(prefix: str, stream: str) -> str:
    return f"{prefix}/{stream}/info"


def markers_key(prefix: str, stream: str) -> str:
    return f"{prefix}/{stream}/markers"


def mocap_key(prefix: str, stream: str) -> str:
    return f"{prefix}/{stream}/mocap"


def decision_key(prefix: str, stream: str) -> str:
    return f"{prefix}/{stream}/decision"


def directive_key(prefix: str, stream: str) -> str:
    return f"{prefix}/{stream}/directive"


def status_key(prefix: str, stream: str) -> str:
    return f"{prefix}/{stream}/status"


def calibration_key(prefix: str, stream: str) -> str:
    """``intentd calibrate``'s progress and result for the stream."""
    return f"{prefix}/{stream}/calibration"


def daemon_token_key(prefix: str, daemon_id: str) -> str:
    return f"{prefix}/daemon/{daemon_id}"


def daemon_streams_key(prefix: str, daemon_id: str) -> str:
    """A daemon's status: the streams it serves (a put, not a liveliness token)."""
    return f"{prefix}/daemon/{daemon_id}/streams"


def daemon_of(key: str, prefix: str) -> str | None:
    """The ``<id>`` of a liveliness token key ``<prefix>/daemon/<id>``, or None."""
    head = f"{prefix}/daemon/"
    rest = key[len(head):] if key.startswith(head) else ""
    return rest if rest and valid_stream_name(rest) else None


def robot_state_key(prefix: str) -> str:
    return f"{prefix}/robot/state"


def robot_estop_key(prefix: str) -> str:
    return f"{prefix}/robot/estop"


def stream_of(key: str, prefix: str) -> str | None:
    """The ``<stream>`` part of ``<prefix>/<stream>/<leaf>``, or None if it does not match."""
    parts = key.split("/")
    pre = prefix.split("/")
    if len(parts) != len(pre) + 2 or parts[: len(pre)] != pre:
        return None
    stream = parts[len(pre)]
    return stream if valid_stream_name(stream) and stream not in ("daemon", "robot") else None
