"""The recording and its events, and the errors of the dataset readers: what every reader returns
(the package's loaders and :mod:`daemon.datasets.xdf`), in a module of its own so that both
import it and neither imports the other."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LABELS = ("left", "right", "rest")


class DatasetError(Exception):
    """Base class of every error raised by this module."""


class DataNotFoundError(DatasetError, FileNotFoundError):
    """A data directory, subject, run or file that is not on disk."""


class InvalidRequestError(DatasetError, ValueError):
    """A request that cannot be satisfied whatever is on disk (e.g. a run without left/right)."""


class FormatError(DatasetError, ValueError):
    """A file that exists but is not a valid recording."""


@dataclass(frozen=True)
class Event:
    """A labelled period of a recording.

    Parameters
    ----------
    onset : int
        Index of the first sample of the event.
    duration : int
        Length in samples (0 for an instantaneous event).
    label : str
        ``"left"``, ``"right"``, ``"rest"`` or any other label of the file's mapping.
    """

    onset: int
    duration: int
    label: str

    def __post_init__(self) -> None:
        if self.onset < 0 or self.duration < 0:
            raise ValueError(f"event onset/duration must be >= 0, got {self.onset}/{self.duration}")
        if not self.label:
            raise ValueError("event label must be non-empty")


@dataclass(frozen=True, eq=False)
class Recording:
    """A continuous multichannel EEG recording with labelled events.

    Parameters
    ----------
    data : ndarray, shape (n_samples, n_channels)
        Samples in microvolts, float64.
    sfreq : float
        Sampling rate in Hz.
    channels : list of str
        Channel names in column order (10-10 names where the source allows it).
    events : list of Event
        Labelled periods, sorted by onset.
    subject : str
        Subject identifier, e.g. ``"S001"`` (may be empty).
    source : str
        Where the data came from, e.g. ``"eegmmidb:S001R03"``.
    """

    data: np.ndarray
    sfreq: float
    channels: list[str]
    events: list[Event] = field(default_factory=list)
    subject: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        data = np.asarray(self.data, dtype=np.float64)
        if data.ndim != 2 or data.shape[0] < 1 or data.shape[1] < 1:
            raise FormatError(f"data must be (n_samples >= 1, n_channels >= 1), got {data.shape}")
        if len(self.channels) != data.shape[1]:
            raise FormatError(f"{len(self.channels)} channel names for {data.shape[1]} columns")
        if len(set(self.channels)) != len(self.channels):
            raise FormatError("channel names must be unique")
        if not (np.isfinite(self.sfreq) and self.sfreq > 0):
            raise FormatError(f"sfreq must be a positive number, got {self.sfreq}")
        for ev in self.events:
            if ev.onset >= data.shape[0]:
                raise FormatError(f"event {ev} starts after the last sample ({data.shape[0]})")
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "sfreq", float(self.sfreq))
        object.__setattr__(self, "channels", list(self.channels))
        object.__setattr__(self, "events", sorted(self.events, key=lambda e: e.onset))

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.data.shape[1])

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.n_samples / self.sfreq

    def crop(self, start: int = 0, stop: int | None = None) -> Recording:
        """Samples ``start:stop`` with the events that start inside, onsets shifted.

        Parameters
        ----------
        start, stop : int
            Sample indices (``stop`` exclusive, None for the end).

        Returns
        -------
        Recording
            A new recording; durations of events running past ``stop`` are clipped.
        """
        stop = self.n_samples if stop is None else min(stop, self.n_samples)
        if not 0 <= start < stop:
            raise InvalidRequestError(f"empty crop [{start}, {stop}) of {self.n_samples} samples")
        events = [
            Event(e.onset - start, min(e.duration, stop - e.onset), e.label)
            for e in self.events
            if start <= e.onset < stop
        ]
        return Recording(
            self.data[start:stop], self.sfreq, self.channels, events, self.subject, self.source
        )
