"""The one place where a source touches the bus: description, EEG chunks and markers (wire v1).

Every source (replay, synthetic, LSL, BrainFlow) builds a :class:`StreamPublisher` and calls
:meth:`StreamPublisher.publish` with its samples; sequence numbers, encodings and the
late-joiner queryable are handled here so that no source can get them wrong.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import zenoh

from daemon.wire import ENCODING_SCHEMA, Marker, StreamInfo, encode_chunk
from daemon.wire.describe import describe_stream
from daemon.wire.eeg import MAX_SAMPLES
from daemon.wire.keys import eeg_key, info_key, markers_key

EEG_ENCODING = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(ENCODING_SCHEMA)
JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON


class SourceError(Exception):
    """A source that cannot start or continue (bad stream name, no device, bad samples...)."""


def make_stream_info(
    stream: str,
    channels: list[str],
    sfreq: float,
    *,
    dtype: str = "float32",
    units: str = "uV",
    scale: float = 1.0,
    source: str = "",
    subject: str = "",
) -> StreamInfo:
    """A validated :class:`StreamInfo` whose ``desc_id`` changes whenever a field changes
    (:func:`daemon.wire.describe.describe_stream`).

    Raises
    ------
    SourceError
        Invalid stream name or fields (the message says which).
    """
    try:
        return describe_stream(stream, channels, sfreq, dtype=dtype, units=units, scale=scale,
                               source=source, subject=subject)
    except ValueError as exc:
        raise SourceError(str(exc)) from None


def chunk_bounds(n_samples: int, chunk: int) -> Iterator[tuple[int, int]]:
    """``(start, stop)`` of consecutive chunks of ``chunk`` samples (the last may be shorter)."""
    if chunk < 1:
        raise ValueError("chunk must be >= 1")
    for start in range(0, n_samples, chunk):
        yield start, min(start + chunk, n_samples)


@dataclass
class BridgeStats:
    """Counts of a device bridge run (LSL, BrainFlow)."""

    samples: int = 0
    chunks: int = 0
    markers: int = 0


class Rechunker:
    """Turns samples arriving in arbitrary blocks into chunks of exactly ``chunk`` samples.

    Devices deliver what they have (LSL pulls, BrainFlow buffers); the bus gets regular chunks.
    Each chunk keeps the timestamp of its first sample.
    """

    def __init__(self, n_channels: int, chunk: int) -> None:
        if chunk < 1 or chunk > MAX_SAMPLES:
            raise ValueError(f"chunk must be 1..{MAX_SAMPLES}, got {chunk}")
        self.chunk = chunk
        self._data = np.empty((0, n_channels))
        self._times = np.empty(0)

    def push(self, samples: np.ndarray, timestamps: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Add samples (n, n_channels) with their timestamps (n,); return the full chunks."""
        samples = np.asarray(samples, dtype=np.float64)
        timestamps = np.asarray(timestamps, dtype=np.float64)
        if samples.ndim != 2 or samples.shape[1] != self._data.shape[1]:
            raise SourceError(f"samples of shape {samples.shape}, expected (n, {self._data.shape[1]})")
        if timestamps.shape != (samples.shape[0],):
            raise SourceError("one timestamp per sample is required")
        self._data = np.concatenate([self._data, samples])
        self._times = np.concatenate([self._times, timestamps])
        n_full = self._data.shape[0] // self.chunk * self.chunk
        out = [
            (self._data[i : i + self.chunk], float(self._times[i]))
            for i in range(0, n_full, self.chunk)
        ]
        self._data, self._times = self._data[n_full:], self._times[n_full:]
        return out

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """Take the samples still pending (fewer than ``chunk``) and their timestamps."""
        data, times = self._data, self._times
        self._data, self._times = self._data[:0], self._times[:0]
        return data, times

    @property
    def pending(self) -> int:
        return int(self._data.shape[0])


class StreamPublisher:
    """Publishes one stream: description (put + queryable), EEG chunks, markers.

    Parameters
    ----------
    session : zenoh.Session
        An open session; the caller keeps ownership and closes it after :meth:`close`.
    prefix : str
        Key prefix (config ``bus.prefix``).
    info : StreamInfo
        The stream description; chunks are encoded in its ``dtype`` with its ``desc_id``.

    Notes
    -----
    The publisher is thread-safe: the queryable answers from Zenoh's threads while the source
    publishes from its own. Samples are put with congestion control BLOCK (a source may wait
    for the network, it never silently loses samples) and ``express`` (no batching delay).
    """

    def __init__(self, session: zenoh.Session, prefix: str, info: StreamInfo) -> None:
        self._session = session
        self._lock = threading.Lock()
        self._info = info
        self._info_bytes = info.encode()
        self._seq = 0
        self._closed = False
        self.info_key = info_key(prefix, info.stream)
        self.eeg_key = eeg_key(prefix, info.stream)
        self.markers_key = markers_key(prefix, info.stream)
        opts = {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "priority": zenoh.Priority.DATA_HIGH,
            "express": True,
        }
        self._eeg = session.declare_publisher(self.eeg_key, encoding=EEG_ENCODING, **opts)
        self._markers = session.declare_publisher(self.markers_key, encoding=JSON_ENCODING, **opts)
        self._info_pub = session.declare_publisher(self.info_key, encoding=JSON_ENCODING, **opts)
        self._queryable = session.declare_queryable(self.info_key, self._answer, complete=True)
        self._info_pub.put(self._info_bytes)

    @property
    def info(self) -> StreamInfo:
        return self._info

    @property
    def seq(self) -> int:
        """Index of the next sample to be published."""
        return self._seq

    @property
    def eeg_publisher(self) -> zenoh.Publisher:
        """The underlying EEG publisher (e.g. to wait for ``matching_status``)."""
        return self._eeg

    def _answer(self, query: zenoh.Query) -> None:
        # Runs on a Zenoh thread: reply with the current bytes, never wait on the source.
        with self._lock:
            payload = self._info_bytes
        query.reply(self.info_key, payload, encoding=JSON_ENCODING)

    def update_info(self, info: StreamInfo) -> None:
        """Announce a new description (new ``desc_id``); later chunks follow it."""
        if info.stream != self._info.stream:
            raise SourceError("update_info cannot rename a stream")
        if info.desc_id == self._info.desc_id and info != self._info:
            raise SourceError("a changed description needs a new desc_id")
        with self._lock:
            self._info, self._info_bytes = info, info.encode()
        self._info_pub.put(self._info_bytes)

    def publish(self, samples: np.ndarray, t0: float) -> int:
        """Publish samples (n, n_channels) whose first sample has source time ``t0``.

        Returns
        -------
        int
            ``seq`` of the first sample of this chunk.

        Raises
        ------
        SourceError
            Wrong shape, non-finite ``t0``, or a publisher already closed.
        """
        if self._closed:
            raise SourceError("publisher is closed")
        samples = np.asarray(samples)
        n_ch = len(self._info.channels)
        if samples.ndim != 2 or samples.shape[1] != n_ch or not 1 <= samples.shape[0] <= MAX_SAMPLES:
            raise SourceError(f"chunk of shape {samples.shape}, expected (1..{MAX_SAMPLES}, {n_ch})")
        if not np.isfinite(t0):
            raise SourceError("t0 must be finite")
        seq = self._seq
        self._eeg.put(encode_chunk(samples, seq, float(t0), self._info.desc_id, self._info.dtype))
        self._seq = seq + samples.shape[0]
        return seq

    def marker(self, label: str, t: float, seq: int | None = None, duration: float | None = None) -> Marker:
        """Publish a marker (e.g. a ``"left"`` cue) at source time ``t`` / sample ``seq``."""
        if self._closed:
            raise SourceError("publisher is closed")
        try:
            msg = Marker(label=label, t=t, seq=seq, duration=duration)
        except ValueError as exc:
            raise SourceError(f"invalid marker: {exc}") from None
        self._markers.put(msg.encode())
        return msg

    def close(self) -> None:
        """Undeclare the publishers and the queryable (idempotent). The session stays open."""
        if self._closed:
            return
        self._closed = True
        for entity in (self._queryable, self._eeg, self._markers, self._info_pub):
            entity.undeclare()

    def __enter__(self) -> StreamPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
