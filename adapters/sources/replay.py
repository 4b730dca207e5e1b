"""Replay a :class:`Recording` as a live stream with its original timing.

Chunks are paced by absolute deadlines computed from the sample index (:class:`Pacer`; chunk
``k`` is due when its last sample would have been acquired), so a late wake-up delays one chunk
and never shifts the following ones: timing errors do not accumulate.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from adapters.sources.pacing import Pacer
from adapters.sources.publisher import SourceError, StreamPublisher, make_stream_info
from daemon.offline.datasets import Recording
from daemon.wire import StreamInfo
from daemon.wire.eeg import MAX_SAMPLES


@dataclass
class ReplayStats:
    """What a replay did: counts and how late the chunks went out versus their deadlines."""

    chunks: int = 0
    samples: int = 0
    markers: int = 0
    passes: int = 0
    max_late_s: float = 0.0
    late_s: list[float] = field(default_factory=list)  # per chunk: publication time - deadline


def recording_stream_info(recording: Recording, stream: str, dtype: str = "float32") -> StreamInfo:
    """The stream description of a replayed recording (microvolts, the recording's rate)."""
    return make_stream_info(
        stream, recording.channels, recording.sfreq, dtype=dtype, units="uV",
        source=f"replay:{recording.source}" if recording.source else "replay",
        subject=recording.subject,
    )


def replay(
    recording: Recording,
    publisher: StreamPublisher,
    *,
    chunk: int = 16,
    speed: float = 1.0,
    loop: bool = False,
    stop: threading.Event | None = None,
    max_samples: int | None = None,
    t_start: float | None = None,
) -> ReplayStats:
    """Publish ``recording`` through ``publisher`` in real time (blocking; run it in a thread).

    Parameters
    ----------
    recording : Recording
        Samples in microvolts; its events become markers (label, ``seq`` of the onset sample,
        duration in s), each published right after the chunk that holds its onset.
    publisher : StreamPublisher
        Its description must have the recording's channels and rate.
    chunk : int
        Samples per chunk.
    speed : float
        Pace factor: 2.0 plays twice as fast. Source timestamps always advance by ``1/sfreq``
        per sample (recording time), so at ``speed != 1`` they run ahead of the wall clock.
    loop : bool
        Start again from the beginning at the end (``seq`` keeps counting).
    stop : threading.Event, optional
        Set it to end the replay after the current chunk.
    max_samples : int, optional
        End after this many samples.
    t_start : float, optional
        Source timestamp (Unix s) of the first sample; now by default.

    Returns
    -------
    ReplayStats
    """
    info = publisher.info
    if list(info.channels) != recording.channels or info.sfreq != recording.sfreq:
        raise SourceError("publisher description does not match the recording's channels/rate")
    if not 1 <= chunk <= MAX_SAMPLES:
        raise SourceError(f"chunk must be 1..{MAX_SAMPLES}, got {chunk}")
    if not 0 < speed < float("inf"):
        raise SourceError(f"speed must be a positive finite number, got {speed}")
    stop = stop or threading.Event()
    pacer = Pacer(recording.sfreq, speed, stop)
    fs, n = recording.sfreq, recording.n_samples
    limit = float("inf") if max_samples is None else max_samples
    if limit < 1:
        raise SourceError("max_samples must be >= 1")
    stats = ReplayStats()
    base_seq = publisher.seq
    t_unix0 = time.time() if t_start is None else t_start
    done = 0  # samples published so far in this replay
    while not stop.is_set() and done < limit:
        stats.passes += 1
        events = list(recording.events)
        for a in range(0, n, chunk):
            b = min(a + chunk, n)
            if max_samples is not None:
                b = min(b, a + max_samples - done)
            # Due when its last sample exists (a device cannot send it earlier).
            if not pacer.wait_for(done + b - a):
                return stats
            seq = publisher.publish(recording.data[a:b], t_unix0 + done / fs)
            late = pacer.lateness(done + b - a)
            stats.max_late_s = max(stats.max_late_s, late)
            if len(stats.late_s) < 100_000:  # bounded: a looping replay runs for days
                stats.late_s.append(late)
            stats.chunks += 1
            stats.samples += b - a
            done += b - a
            while events and events[0].onset < b:
                ev = events.pop(0)
                if ev.onset >= a:
                    onset = seq + ev.onset - a
                    publisher.marker(ev.label, t_unix0 + (onset - base_seq) / fs, onset, ev.duration / fs)
                    stats.markers += 1
            if done >= limit or stop.is_set():
                return stats
        if not loop:
            break
    return stats
