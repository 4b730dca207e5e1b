"""Signal quality per channel, from a window of raw EEG: pure functions, no state, no bus.

A channel is flat (standard deviation below ``flat_uv``), railed or clipped (it reaches
``rail_uv``, or sits at its own extreme value for ``clip_fraction`` of the window), has line
noise (power within 1 Hz of 50 or 60 Hz over the power of 1-40 Hz above ``line_ratio``), is
deviant (variance ``variance_ratio`` times above or below the median of all channels, or of its
own recent windows) or holds NaN/inf. The first fault found, in that order after NaN, names
the channel's state; ``ok`` otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

LINE_FREQS = (50.0, 60.0)
LINE_HALF_WIDTH_HZ = 1.0
BAND_HZ = (1.0, 40.0)


class ChannelState(StrEnum):
    OK = "ok"
    NAN = "nan"
    FLAT = "flat"
    RAILED = "railed"
    LINE = "line_noise"
    DEVIANT = "deviant"


ORDER = (ChannelState.OK, ChannelState.NAN, ChannelState.FLAT, ChannelState.RAILED, ChannelState.LINE,
         ChannelState.DEVIANT)


@dataclass(frozen=True)
class Thresholds:
    flat_uv: float = 0.5
    rail_uv: float = 5000.0
    clip_fraction: float = 0.05
    line_ratio: float = 1.0
    variance_ratio: float = 20.0


@dataclass(frozen=True)
class Quality:
    """Per channel figures of one window (arrays of length n_channels) and the states they give."""

    std_uv: np.ndarray
    line_ratio: np.ndarray
    clipped: np.ndarray  # fraction of samples at the channel's extreme value
    variance_vs_median: np.ndarray  # variance / median variance of all (finite, non-flat) channels
    nonfinite: np.ndarray  # fraction of non-finite samples
    states: list[ChannelState]

    @property
    def bad(self) -> np.ndarray:
        return np.array([s is not ChannelState.OK for s in self.states])


def line_noise_ratio(x: np.ndarray, sfreq: float) -> np.ndarray:
    """Power within 1 Hz of 50 or 60 Hz (the larger) over the power of 1-40 Hz, per column of ``x``.

    Line frequencies at or above Nyquist are skipped; with none left the ratio is 0.
    """
    n = x.shape[0]
    spec = np.abs(np.fft.rfft((x - x.mean(0)) * np.hanning(n)[:, None], axis=0)) ** 2
    f = np.fft.rfftfreq(n, 1.0 / sfreq)
    band = spec[(f >= BAND_HZ[0]) & (f <= BAND_HZ[1])].sum(0)
    band = np.where(band > 0, band, np.inf)
    ratio = np.zeros(x.shape[1])
    for lf in LINE_FREQS:
        sel = np.abs(f - lf) <= LINE_HALF_WIDTH_HZ
        if lf + LINE_HALF_WIDTH_HZ < sfreq / 2 and sel.any():
            ratio = np.maximum(ratio, spec[sel].sum(0) / band)
    return ratio


def clipped_fraction(x: np.ndarray) -> np.ndarray:
    """Fraction of samples equal to the column's maximum or minimum (whichever is more frequent)."""
    at_max = (x == x.max(0)).mean(0)
    at_min = (x == x.min(0)).mean(0)
    return np.maximum(at_max, at_min)


def channel_quality(
    x: np.ndarray, sfreq: float, thresholds: Thresholds = Thresholds(), own_variance: np.ndarray | None = None
) -> Quality:
    """The quality of each channel of one window.

    Parameters
    ----------
    x : ndarray, shape (n_samples, n_channels)
        Microvolts; NaN marks samples lost (gaps) or sent as NaN.
    sfreq : float
        Sampling rate (Hz).
    thresholds : Thresholds
    own_variance : ndarray, shape (n_channels,), optional
        Each channel's median variance over its recent windows (NaN where unknown).

    Returns
    -------
    Quality
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"a quality window is (n_samples >= 2, n_channels), got {x.shape}")
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # absurd values give inf: railed
        return _quality(x, sfreq, thresholds, own_variance)


def _quality(x: np.ndarray, sfreq: float, thresholds: Thresholds, own_variance: np.ndarray | None) -> Quality:
    finite = np.isfinite(x)
    nonfinite = 1.0 - finite.mean(0)
    clean = np.where(finite, x, 0.0)
    # Non-finite samples are replaced by the channel's finite mean so the other figures stay defined.
    counts = np.maximum(finite.sum(0), 1)
    mean = clean.sum(0) / counts
    filled = np.where(finite, x, mean)
    std = filled.std(0)
    var = std**2
    line = line_noise_ratio(filled, sfreq)
    clip = clipped_fraction(filled)
    peak = np.abs(filled).max(0)
    usable = (nonfinite == 0) & (std >= thresholds.flat_uv)
    median = float(np.median(var[usable])) if usable.any() else np.nan
    vs_median = var / median if median > 0 else np.full_like(var, np.nan)
    r = thresholds.variance_ratio
    own = np.full_like(var, np.nan) if own_variance is None else np.asarray(own_variance, dtype=np.float64)
    vs_own = var / own
    # The first fault that holds names the state (np.select takes the first true condition).
    codes = np.select(
        [nonfinite > 0, std < thresholds.flat_uv, (peak >= thresholds.rail_uv) | (clip >= thresholds.clip_fraction),
         line > thresholds.line_ratio, _far(vs_median, r) | _far(vs_own, r)],
        [1, 2, 3, 4, 5], 0)
    states = [ORDER[c] for c in codes.tolist()]
    return Quality(std, line, clip, vs_median, nonfinite, states)


def _far(ratio: np.ndarray, r: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.isfinite(ratio) & ((ratio > r) | (ratio < 1.0 / r))
