"""Wire format v1 (docs/wire.md): the only place that knows the byte layout. Pure functions."""

from daemon.wire.eeg import ENCODING_SCHEMA, EegChunk, decode_chunk, encode_chunk
from daemon.wire.errors import WireError
from daemon.wire.messages import (
    Calibration,
    Decision,
    Directive,
    EStop,
    Marker,
    RobotState,
    Status,
    StreamInfo,
    decode_json,
)

__all__ = [
    "ENCODING_SCHEMA",
    "Calibration",
    "Decision",
    "Directive",
    "EStop",
    "EegChunk",
    "Marker",
    "RobotState",
    "Status",
    "StreamInfo",
    "WireError",
    "decode_chunk",
    "decode_json",
    "encode_chunk",
]
