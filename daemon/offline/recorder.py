"""Crash-safe recording of a stream's EEG, markers and motion capture from Zenoh.

Format (a directory, everything appended as it arrives, flushed at least every
``flush_s`` seconds, so a kill loses at most that much):

- ``meta.json``: written once (atomically) when the first stream description arrives:
  ``{"format": "intentd.rec.v1", "stream", "channels", "sfreq", "units": "uV", "subject",
  "source", "t_start"}``. Later descriptions are appended to ``info.jsonl``.
- ``eeg.f32``: little-endian float32 microvolts, row-major, ``len(channels)`` values per sample,
  sample ``k`` at byte ``4 * k * n_channels``; stream ``seq`` gaps are filled with NaN.
  ``np.fromfile(p, "<f4")`` reads it (drop a partial last row).
- ``eeg_t0.f64``: little-endian float64 pairs (seq, t0) of every chunk (source clock).
- ``markers.jsonl``: one wire marker JSON per line.
- ``mocap.f32`` + ``mocap.jsonl``: motion-capture chunks (wire EEG layout on ``.../mocap``):
  rows of float32 values, and one ``{"seq", "t0", "n", "n_channels"}`` line per chunk.

:func:`load_recording` returns a :class:`~daemon.datasets.Recording` whose events are
the markers (``seq`` -> onset, or their time ``t`` matched to the chunk timestamps;
``duration`` s -> samples); :func:`to_mne` an ``mne.io.RawArray``.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import zenoh

from daemon.datasets import Event, FormatError, Recording
from daemon.wire import Marker, StreamInfo, WireError, decode_chunk, decode_json
from daemon.wire.keys import eeg_key, info_key, markers_key, mocap_key

FORMAT = "intentd.rec.v1"
#: EEG chunks and markers held while the stream's description is unknown (a source's first
#: chunks can arrive before the reply to the recorder's query); beyond it the oldest are dropped
#: and counted in ``rejected``.
HOLD_MAX = 4096


class Recorder:
    """Subscribes to one stream and appends what arrives to ``out`` (a directory).

    Zenoh callbacks only copy bytes into a queue; a writer thread decodes and writes.
    """

    def __init__(self, session: zenoh.Session, prefix: str, stream: str, out: str | Path,
                 flush_s: float = 0.25) -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.flush_s = flush_s
        self.stream = stream
        self.info: StreamInfo | None = None
        self.samples = 0  # rows written to eeg.f32
        self.markers = 0
        self.rejected = 0
        self.error: str | None = None  # why writing stopped (e.g. disk full); None while healthy
        self._base: int | None = None  # stream seq of row 0 (the first chunk recorded)
        self._held: deque[tuple[str, bytes]] = deque()  # eeg / markers awaiting the description
        # Markers on a sample of a chunk not yet recorded: their row is known once the first
        # chunk fixes row 0 (a marker can overtake the chunks, e.g. from another publisher).
        self._unplaced: deque[Marker] = deque()
        self._handlers = {"info": self._on_info, "eeg": self._on_eeg, "markers": self._on_marker,
                          "mocap": self._on_mocap}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._files: dict[str, object] = {}
        self._subs = [
            session.declare_subscriber(key, self._callback(kind))
            for kind, key in (("info", info_key(prefix, stream)), ("eeg", eeg_key(prefix, stream)),
                              ("markers", markers_key(prefix, stream)), ("mocap", mocap_key(prefix, stream)))
        ]
        self._session, self._prefix = session, prefix
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        # A source that started before us answers its description queryable.
        session.get(info_key(prefix, stream), self._reply)

    def _callback(self, kind: str):
        def cb(sample: zenoh.Sample) -> None:
            self._q.put((kind, sample.payload.to_bytes()))

        return cb

    def _reply(self, reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            self._q.put(("info", reply.ok.payload.to_bytes()))

    def _file(self, name: str):
        f = self._files.get(name)
        if f is None:
            f = open(self.out / name, "ab")  # noqa: SIM115 - kept open for appending
            self._files[name] = f
        return f

    def _on_info(self, payload: bytes) -> None:
        info = decode_json(payload, StreamInfo)
        if self.info is None:
            meta = {"format": FORMAT, "stream": info.stream, "channels": info.channels,
                    "sfreq": info.sfreq, "units": "uV", "subject": info.subject,
                    "source": info.source, "t_start": time.time()}
            tmp = self.out / "meta.json.tmp"
            tmp.write_text(json.dumps(meta))
            tmp.replace(self.out / "meta.json")
            self.info = info
            held, self._held = self._held, deque()
            for kind, payload in held:  # in arrival order, as if the description had come first
                self._handle(kind, payload)
        elif info.desc_id != self.info.desc_id:
            self._file("info.jsonl").write(payload + b"\n")
            if info.channels != self.info.channels:
                self.rejected += 1  # a new channel layout cannot continue eeg.f32
            else:
                self.info = info

    @property
    def held(self) -> int:
        """Messages held until the stream's description arrives."""
        return len(self._held)

    def _hold(self, kind: str, payload: bytes) -> None:
        """Keep a message until the description arrives, asking the source for it again now and
        then (its reply may be what is late)."""
        if len(self._held) % 64 == 0:
            self._session.get(info_key(self._prefix, self.stream), self._reply)
        self._keep(self._held, (kind, payload))

    def _keep(self, waiting: deque, item) -> None:
        """Append to a queue of messages waiting for their place, dropping (and counting in
        ``rejected``) the oldest beyond :data:`HOLD_MAX`."""
        if len(waiting) == HOLD_MAX:
            waiting.popleft()
            self.rejected += 1
        waiting.append(item)

    def _on_eeg(self, payload: bytes) -> None:
        if self.info is None:
            self._hold("eeg", payload)
            return
        chunk = decode_chunk(payload)
        if chunk.n_channels != len(self.info.channels) or chunk.desc_id != self.info.desc_id:
            self.rejected += 1
            return
        data = chunk.data.astype(np.float64) * self.info.to_microvolts
        seq = chunk.seq
        if self._base is None:
            self._base = seq  # recording starts mid-stream: row 0 = this chunk's first sample
            unplaced, self._unplaced = self._unplaced, deque()
            for m in unplaced:
                self._write_marker(m)
        pos = seq - self._base
        if pos < self.samples:  # duplicate / late: keep what we have
            data = data[self.samples - pos:]
            pos = self.samples
            if len(data) == 0:
                return
        f = self._file("eeg.f32")
        if pos > self.samples:
            f.write(np.full((pos - self.samples, data.shape[1]), np.nan, "<f4").tobytes())
        f.write(np.ascontiguousarray(data, "<f4").tobytes())
        self.samples = pos + len(data)
        self._file("eeg_t0.f64").write(np.array([pos, chunk.t0], "<f8").tobytes())

    def _on_marker(self, payload: bytes) -> None:
        if self.info is None:  # its seq is relative to the first recorded chunk, still to come
            self._hold("markers", payload)
            return
        m = decode_json(payload, Marker)
        if m.seq is not None and self._base is None:
            self._keep(self._unplaced, m)
        else:
            self._write_marker(m)

    def _write_marker(self, m: Marker) -> None:
        line = m.model_dump()
        if m.seq is not None:
            line["seq"] = m.seq - self._base  # a row of eeg.f32 (before row 0: outside it)
        self._file("markers.jsonl").write(json.dumps(line).encode() + b"\n")
        self.markers += 1

    def _on_mocap(self, payload: bytes) -> None:
        c = decode_chunk(payload)
        self._file("mocap.f32").write(np.ascontiguousarray(c.data, "<f4").tobytes())
        self._file("mocap.jsonl").write(json.dumps(
            {"seq": c.seq, "t0": c.t0, "n": c.n_samples, "n_channels": c.n_channels}).encode() + b"\n")

    def _handle(self, kind: str, payload: bytes) -> None:
        """Decode and write one message; a malformed one is counted in ``rejected``."""
        try:
            self._handlers[kind](payload)
        except (WireError, ValueError):
            self.rejected += 1

    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                kind, payload = self._q.get(timeout=self.flush_s)
            except queue.Empty:
                kind = None
            try:
                if kind is not None:
                    self._handle(kind, payload)
                if time.monotonic() - last_flush >= self.flush_s or kind is None:
                    self.flush()
                    last_flush = time.monotonic()
            except OSError as exc:
                # Disk full, device gone...: stop writing; what was flushed stays readable.
                self.error = f"writing {self.out} failed: {exc.strerror or exc}"
                self._stop.set()
                return
            if self._stop.is_set() and self._q.empty():
                return

    @property
    def failed(self) -> bool:
        return self.error is not None

    def flush(self) -> None:
        for f in self._files.values():
            f.flush()
            os.fsync(f.fileno())

    def close(self) -> None:
        """Undeclare, write what is queued, close the files (idempotent)."""
        for s in self._subs:
            s.undeclare()
        self._subs = []
        self._stop.set()
        self._thread.join()
        self.rejected += len(self._held) + len(self._unplaced)  # no row to write them at
        self._held.clear()
        self._unplaced.clear()
        for f in self._files.values():
            try:
                f.flush()
                os.fsync(f.fileno())
            except OSError as exc:
                self.error = self.error or f"writing {self.out} failed: {exc.strerror or exc}"
            with contextlib.suppress(OSError):  # unwritable buffer: already reported in self.error
                f.close()
        self._files = {}


def sample_at(directory: Path, t: float, sfreq: float) -> int | None:
    """Row of the sample acquired at source time ``t`` (markers without ``seq``, e.g. from
    ``intentd protocol``), from the chunk timestamps in ``eeg_t0.f64``; None before the first."""
    f = directory / "eeg_t0.f64"
    pairs = np.fromfile(f, "<f8") if f.exists() else np.zeros(0)
    pairs = pairs[: pairs.size // 2 * 2].reshape(-1, 2)
    if len(pairs) == 0 or t < pairs[0, 1]:
        return None
    k = int(np.searchsorted(pairs[:, 1], t, side="right") - 1)
    return int(pairs[k, 0] + round((t - pairs[k, 1]) * sfreq))


def load_recording(path: str | Path) -> Recording:
    """Read a recording directory (also one whose writer was killed mid-way).

    Raises
    ------
    FormatError
        No ``meta.json`` or an unknown format.
    """
    d = Path(path)
    try:
        meta = json.loads((d / "meta.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FormatError(f"{d} is not an intentd recording: {exc}") from exc
    if meta.get("format") != FORMAT:
        raise FormatError(f"{d}: unknown format {meta.get('format')!r}")
    n = len(meta["channels"])
    raw = np.fromfile(d / "eeg.f32", "<f4") if (d / "eeg.f32").exists() else np.zeros(0, "<f4")
    rows = raw.size // n
    data = raw[: rows * n].reshape(rows, n).astype(np.float64)
    if rows == 0:
        raise FormatError(f"{d}: no samples")
    events = []
    if (d / "markers.jsonl").exists():
        for line in (d / "markers.jsonl").read_text().splitlines():
            try:
                m = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill
            if m.get("seq") is None:
                m["seq"] = sample_at(d, float(m["t"]), float(meta["sfreq"]))
            if m["seq"] is None or not 0 <= m["seq"] < rows:
                continue
            dur = int(round((m.get("duration") or 0.0) * meta["sfreq"]))
            events.append(Event(int(m["seq"]), dur, str(m["label"])))
    return Recording(data, float(meta["sfreq"]), list(meta["channels"]), events,
                     meta.get("subject", ""), f"recording:{d.name}")


def load_mocap(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Motion capture of a recording directory: (timestamps (m,), values (m, n_channels)).

    Sample ``i`` of a chunk has time ``t0 + i * dt``, ``dt`` the median spacing of chunk starts
    per sample. Raises FormatError when the directory holds no motion capture.
    """
    d = Path(path)
    try:
        heads = [json.loads(line) for line in (d / "mocap.jsonl").read_text().splitlines() if line.strip()]
    except (OSError, json.JSONDecodeError) as exc:
        raise FormatError(f"{d}: no readable motion capture: {exc}") from exc
    if len(heads) < 2:
        raise FormatError(f"{d}: fewer than two motion-capture chunks")
    n_ch = heads[0]["n_channels"]
    raw = np.fromfile(d / "mocap.f32", "<f4")
    values = raw[: raw.size // n_ch * n_ch].reshape(-1, n_ch).astype(np.float64)
    dt = float(np.median([(b["t0"] - a["t0"]) / a["n"] for a, b in zip(heads[:-1], heads[1:], strict=True)]))
    t = np.concatenate([h["t0"] + np.arange(h["n"]) * dt for h in heads])[: len(values)]
    return t, values[: len(t)]


def mocap_events(path: str | Path, recording: Recording, pre_s: float = 1.0) -> list[Event]:
    """Left/right events from 1 s (``pre_s``) before each movement onset to its end.

    The mocap columns are the left hand's then the right hand's coordinates (half each); the
    EEG grid's time origin is the first chunk's ``t0`` in ``eeg_t0.f64``.
    """
    from daemon.offline.labelling import mocap_segments

    d = Path(path)
    t, values = load_mocap(d)
    pairs = np.fromfile(d / "eeg_t0.f64", "<f8").reshape(-1, 2)
    half = values.shape[1] // 2
    moves = mocap_segments(t, values[:, :half], values[:, half:], recording.sfreq, recording.n_samples,
                           t0=float(pairs[0, 1] - pairs[0, 0] / recording.sfreq))
    pre = int(round(pre_s * recording.sfreq))
    return [Event(max(0, m.onset - pre), m.end - max(0, m.onset - pre), m.label) for m in moves]


def to_mne(recording: Recording):
    """An ``mne.io.RawArray`` (volts) with the events as annotations."""
    import mne

    info = mne.create_info(recording.channels, recording.sfreq, "eeg")
    raw = mne.io.RawArray(recording.data.T * 1e-6, info, verbose="error")
    if recording.events:
        raw.set_annotations(mne.Annotations(
            [e.onset / recording.sfreq for e in recording.events],
            [e.duration / recording.sfreq for e in recording.events],
            [e.label for e in recording.events]))
    return raw
