"""Real-time pacing by absolute deadlines, shared by the sources that make their own clock."""

from __future__ import annotations

import threading
import time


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
