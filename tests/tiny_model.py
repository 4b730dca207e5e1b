"""Synthetic test data with a known answer (no real EEG needed) and a small model trained on it."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from daemon.config import parse_config
from daemon.core.model import Model
from daemon.datasets import Event, Recording
from daemon.offline.fitting import LabelledData, fit_model

CHANNELS = ("C3", "C4", "CZ", "FC3", "FC4", "CP3", "CP4", "PZ")


def synthetic(n_trials: int = 24, seed: int = 0, sfreq: float = 160.0,
              channels: tuple[str, ...] = CHANNELS) -> LabelledData:
    """Trials of 3 s separated by 2 s rest; left trials boost channel 1, right channel 0."""
    rng = np.random.default_rng(seed)
    trial, rest = int(3 * sfreq), int(2 * sfreq)
    total = n_trials * (trial + rest) + rest
    t = np.arange(total) / sfreq
    x = rng.standard_normal((total, len(channels))) * 5.0
    labels = np.full(total, -1, np.int8)
    trials = np.full(total, -1, np.int64)
    for k in range(n_trials):
        a = rest + k * (trial + rest)
        side = k % 2
        mu = np.sin(2 * np.pi * 10 * t[a : a + trial]) * 12.0
        x[a : a + trial, 1 - side] += mu
        labels[a : a + trial] = side
        trials[a : a + trial] = k
    return LabelledData(x, sfreq, channels, labels, trials)


def lateralised_recording(seed: int, channels, n_trials: int = 12, sfreq: float = 160.0) -> Recording:
    """Cued trials (4 s, 4 s rest): a 10 Hz rhythm on C4 for left, C3 for right, over white noise."""
    channels = list(channels)
    rng = np.random.default_rng(seed)
    trial, rest = int(4 * sfreq), int(4 * sfreq)
    total = n_trials * (trial + rest) + rest
    x = rng.standard_normal((total, len(channels))) * 5.0
    t = np.arange(total) / sfreq
    events = []
    for k, side in enumerate(rng.permutation([0, 1] * (n_trials // 2))):
        a = rest + k * (trial + rest)
        col = channels.index("C4" if side == 0 else "C3")
        x[a : a + trial, col] += 15 * np.sin(2 * np.pi * 10 * t[a : a + trial])
        events.append(Event(a, trial, "left" if side == 0 else "right"))
    return Recording(x, sfreq, channels, events, "S000", f"synthetic:{seed}")


SEARCH_CHANNELS = ["FC3", "FCz", "FC4", "C3", "Cz", "C4", "CP3", "CPz", "CP4"]


def cued_run(n_trials: int = 16, seed: int = 0) -> Recording:
    """4 s trials after 4 s rest; a 10 Hz rhythm on C4 (left) or C3 (right), random order."""
    rng = np.random.default_rng(seed)
    trial, rest = int(4 * 160.0), int(4 * 160.0)
    total = n_trials * (trial + rest) + rest
    x = rng.standard_normal((total, len(SEARCH_CHANNELS))) * 5.0
    t = np.arange(total) / 160.0
    sides = rng.permutation([0, 1] * (n_trials // 2))
    events = []
    for k, side in enumerate(sides):
        a = rest + k * (trial + rest)
        x[a : a + trial, SEARCH_CHANNELS.index("C4" if side == 0 else "C3")] += 15 * np.sin(2 * np.pi * 10 * t[a : a + trial])
        events.append(Event(a, trial, "left" if side == 0 else "right"))
    return Recording(x, 160.0, SEARCH_CHANNELS, events, "S000", f"synthetic:{seed}")


@lru_cache(maxsize=4)
def tiny_model(kind: str = "svm", channels: tuple[str, ...] = CHANNELS) -> Model:
    engine = parse_config({"engine": {"features": {"train_stride": 8}, "classifier": {"kind": kind}}}, {}).engine
    return fit_model([synthetic(channels=channels)], engine, {"dataset": "synthetic-test"}).model


def spy_on_windows(monkeypatch, *modules) -> set[str]:
    """Make each module's ``all_windows`` (the offline tools' one way to compute windows) record
    the sources of the recordings it reads, into the returned set."""
    import daemon.offline.windows as windows

    seen: set[str] = set()
    real = windows.all_windows

    def spy(recordings, engine, stride):
        seen.update(r.source for r in recordings)
        return real(recordings, engine, stride)

    for module in modules:
        monkeypatch.setattr(module, "all_windows", spy)
    return seen
