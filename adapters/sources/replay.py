"""Replay a :class:`Recording` as a live stream with its original timing.

Chunks are paced by absolute deadlines computed from the sample index (:class:`Pacer`; chunk
``k`` is due when its last sample would have been acquired), so a late wake-up delays one chunk
and never shifts the following ones: timing errors do not accumulate.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from adapters.sources.pacing import PacedStats, paced_publish
from adapters.sources.publisher import SourceError, StreamPublisher
from daemon.datasets import Event, Recording, recording_description
from daemon.wire import StreamInfo


@dataclass
class ReplayStats(PacedStats):
    """What a replay did: counts, lateness versus the deadlines, and passes through the file."""

    passes: int = 0


class _Passes:
    """Walks through a recording pass after pass; a chunk never spans the end of a pass."""

    def __init__(self, recording: Recording, loop: bool, stats: ReplayStats) -> None:
        self.recording, self.loop, self.stats = recording, loop, stats
        self.pos = 0  # index in the recording of the next sample
        self.events: list[Event] = []  # this pass's events not yet published

    def size(self, n_max: int) -> int:
        if self.pos == self.recording.n_samples:
            if not self.loop:
                return 0
            self.pos = 0
        if self.pos == 0:
            self.stats.passes += 1
            self.events = list(self.recording.events)
        return min(n_max, self.recording.n_samples - self.pos)

    def read(self, n: int) -> tuple[np.ndarray, list[Event]]:
        a, b = self.pos, self.pos + n
        self.pos = b
        out = []
        while self.events and self.events[0].onset < b:
            ev = self.events.pop(0)
            if ev.onset >= a:
                out.append(Event(ev.onset - a, ev.duration, ev.label))
        return self.recording.data[a:b], out


def recording_stream_info(recording: Recording, stream: str, dtype: str = "float32") -> StreamInfo:
    """The stream description of a replayed recording (microvolts, the recording's rate)."""
    try:
        return recording_description(recording, stream, dtype)
    except ValueError as exc:
        raise SourceError(str(exc)) from None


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
    progress: Callable[[int], object] | None = None,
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
    progress : callable, optional
        Called with the number of samples of each chunk once it is due (e.g. a tqdm bar's
        ``update``).

    Returns
    -------
    ReplayStats
    """
    info = publisher.info
    if list(info.channels) != recording.channels or info.sfreq != recording.sfreq:
        raise SourceError("publisher description does not match the recording's channels/rate")
    if not 0 < speed < float("inf"):
        raise SourceError(f"speed must be a positive finite number, got {speed}")
    if max_samples is not None and max_samples < 1:
        raise SourceError("max_samples must be >= 1")
    stats = ReplayStats()
    passes = _Passes(recording, loop, stats)

    def read(n: int) -> tuple[np.ndarray, list[Event]]:
        if progress is not None:
            progress(n)
        return passes.read(n)

    paced_publish(
        publisher, recording.sfreq, read, chunk=chunk, speed=speed, stop=stop,
        max_samples=max_samples, t_start=t_start, size=passes.size,
        keep_late=100_000, stats=stats,  # bounded: a looping replay runs for days
    )
    return stats
