"""EEG (and motion-capture) chunks: a 32-byte little-endian header and row-major samples."""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from daemon.wire.errors import WireError

MAGIC = b"IEEG"
VERSION = 1
ENCODING_SCHEMA = "intentd.eeg.v1"
HEADER = struct.Struct("<4sBBHIIQd")  # magic, version, dtype, n_ch, n_samp, desc_id, seq, t0
assert HEADER.size == 32

DTYPE_CODES: dict[int, np.dtype] = {
    1: np.dtype("<f4"),
    2: np.dtype("<f8"),
    3: np.dtype("<i2"),
    4: np.dtype("<i4"),
}
DTYPE_NAMES = {"float32": 1, "float64": 2, "int16": 3, "int32": 4}
MAX_CHANNELS = 512
MAX_SAMPLES = 65536


@dataclass(frozen=True)
class EegChunk:
    """Consecutive samples of one stream; ``data`` is (n_samples, n_channels) as sent."""

    seq: int
    t0: float
    desc_id: int
    data: np.ndarray

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.data.shape[1])


def encode_chunk(
    data: np.ndarray, seq: int, t0: float, desc_id: int, dtype: str = "float32"
) -> bytes:
    """Encode samples (n_samples, n_channels) as one chunk payload."""
    code = DTYPE_NAMES[dtype]
    arr = np.ascontiguousarray(data, dtype=DTYPE_CODES[code])
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError("data must be (n_samples >= 1, n_channels >= 1)")
    header = HEADER.pack(MAGIC, VERSION, code, arr.shape[1], arr.shape[0], desc_id, seq, t0)
    return header + arr.tobytes()


def decode_chunk(payload: bytes | bytearray | memoryview) -> EegChunk:
    """Decode one chunk; raises :class:`WireError` naming the fault."""
    buf = memoryview(payload).cast("B")
    if len(buf) < HEADER.size:
        raise WireError("malformed", f"chunk of {len(buf)} bytes is shorter than the 32-byte header")
    magic, version, code, n_ch, n_samp, desc_id, seq, t0 = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise WireError("malformed", f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise WireError("version", f"unknown EEG chunk version {version} (this daemon speaks {VERSION})")
    if code not in DTYPE_CODES:
        raise WireError("malformed", f"unknown dtype code {code}")
    if not 1 <= n_ch <= MAX_CHANNELS or not 1 <= n_samp <= MAX_SAMPLES:
        raise WireError("malformed", f"bad shape: {n_samp} samples x {n_ch} channels")
    if not np.isfinite(t0):
        raise WireError("malformed", "t0 is not finite")
    dtype = DTYPE_CODES[code]
    expected = HEADER.size + n_ch * n_samp * dtype.itemsize
    if len(buf) != expected:
        raise WireError("size", f"chunk is {len(buf)} bytes, header announces {expected}")
    data = np.frombuffer(buf, dtype=dtype, offset=HEADER.size).reshape(n_samp, n_ch)
    return EegChunk(seq=int(seq), t0=float(t0), desc_id=int(desc_id), data=data)
