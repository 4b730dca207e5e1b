"""Real-time pacing by absolute deadlines, shared by the sources that make their own clock.

:func:`paced_publish` is the publish loop of those sources (replay, synthetic); they only say
what the next chunk's samples and events are.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from adapters.sources.publisher import SourceError
from daemon.wire.eeg import MAX_SAMPLES

if TYPE_CHECKING:
    from adapters.sources.publisher import StreamPublisher
    from daemon.datasets import Event


class Pacer:
    """Sleeps until sample ``n`` is due: ``start + n / (sfreq * speed)`` on the monotonic clock.

    Deadlines derive from the sample count, never from the previous wake-up, so one late
    wake-up delays one chunk and the next is on time again (no accumulated drift).

    Parameters
    ----------
    sfreq : float
        Nominal sampling rate.
    speed : float
        Pace factor (2.0 = twice real time).
    stop : threading.Event, optional
        Wakes a sleeping :meth:`wait_for` at once when set.
    """

    def __init__(self, sfreq: float, speed: float = 1.0, stop: threading.Event | None = None) -> None:
        if not (sfreq > 0 and 0 < speed < float("inf")):
            raise ValueError(f"sfreq and speed must be positive and finite, got {sfreq}, {speed}")
        self.rate = sfreq * speed
        self.stop = stop or threading.Event()
        self.start = time.perf_counter()

    def due(self, n_samples: int) -> float:
        """perf_counter time at which ``n_samples`` samples exist."""
        return self.start + n_samples / self.rate

    def wait_for(self, n_samples: int) -> bool:
        """Sleep until ``n_samples`` are due; False when stopped meanwhile."""
        delay = self.due(n_samples) - time.perf_counter()
        if delay > 0:
            return not self.stop.wait(delay)
        return not self.stop.is_set()

    def lateness(self, n_samples: int) -> float:
        """Seconds by which now is past the due time of ``n_samples``."""
        return time.perf_counter() - self.due(n_samples)


@dataclass
class PacedStats:
    """What a paced run did: counts and how late the chunks went out versus their deadlines."""

    chunks: int = 0
    samples: int = 0
    markers: int = 0
    max_late_s: float = 0.0
    late_s: list[float] = field(default_factory=list)  # per chunk: publication time - deadline


def paced_publish(
    publisher: StreamPublisher,
    sfreq: float,
    read: Callable[[int], tuple[np.ndarray, Sequence[Event]]],
    *,
    chunk: int,
    speed: float = 1.0,
    stop: threading.Event | None = None,
    max_samples: int | None = None,
    t_start: float | None = None,
    size: Callable[[int], int] | None = None,
    keep_late: int = 0,
    stats: PacedStats | None = None,
) -> PacedStats:
    """Publish chunks from ``read`` in real time, each chunk's events as markers (blocking).

    Chunk ``k`` is due when its last sample would have been acquired (:class:`Pacer`). Source
    timestamps advance by ``1/sfreq`` per sample from ``t_start`` (now by default) whatever the
    speed; markers get the ``seq`` of their sample and its timestamp.

    Parameters
    ----------
    publisher : StreamPublisher
        Where the chunks go; ``seq`` continues from its current value.
    sfreq : float
        Sampling rate of the samples.
    read : callable
        ``read(n)`` -> the next ``n`` samples (n, n_channels) and the events among them, onsets
        relative to the first of them. Called once the chunk is due, so nothing is consumed
        from the source when ``stop`` ends the wait.
    chunk, speed, stop, max_samples
        Samples per chunk, pace factor, the event that ends the run after the current chunk,
        and the optional total.
    size : callable, optional
        ``size(n_max)`` -> samples in the next chunk (at most ``n_max``; 0 ends the run), for
        sources with boundaries; every chunk takes ``n_max`` by default.
    keep_late : int
        How many per-chunk lateness values to keep in ``stats.late_s`` (bounded, as a looping
        source may run for days).
    stats : PacedStats, optional
        Filled in and returned (a subclass may carry more counts); a new one by default.

    Raises
    ------
    SourceError
        ``chunk`` out of range, or ``sfreq``/``speed`` not positive and finite.
    """
    if not 1 <= chunk <= MAX_SAMPLES:
        raise SourceError(f"chunk must be 1..{MAX_SAMPLES}, got {chunk}")
    try:
        pacer = Pacer(sfreq, speed, stop)
    except ValueError as exc:
        raise SourceError(str(exc)) from None
    stats = PacedStats() if stats is None else stats
    t0 = time.time() if t_start is None else t_start
    seq0 = publisher.seq
    done = 0  # samples published so far in this run
    while not pacer.stop.is_set() and (max_samples is None or done < max_samples):
        n = chunk if max_samples is None else min(chunk, max_samples - done)
        if size is not None:
            n = size(n)
            if n < 1:
                break
        # Due when its last sample exists (a device cannot send it earlier).
        if not pacer.wait_for(done + n):
            break
        samples, events = read(n)
        seq = publisher.publish(samples, t0 + done / sfreq)
        late = pacer.lateness(done + n)
        stats.max_late_s = max(stats.max_late_s, late)
        if len(stats.late_s) < keep_late:
            stats.late_s.append(late)
        stats.chunks += 1
        stats.samples += n
        done += n
        for ev in events:
            s = seq + ev.onset
            publisher.marker(ev.label, t0 + (s - seq0) / sfreq, s, ev.duration / sfreq)
            stats.markers += 1
    return stats
