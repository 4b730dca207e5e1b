"""Causal Butterworth band-pass in second-order sections that keeps its state across chunks."""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, sosfilt, sosfilt_zi


def design_bandpass(band: tuple[float, float], sfreq: float, order: int) -> np.ndarray:
    """SOS coefficients of a Butterworth band-pass (order per edge, as scipy.signal.butter)."""
    lo, hi = band
    if not 0 < lo < hi < sfreq / 2:
        raise ValueError(f"band {band} must satisfy 0 < low < high < {sfreq / 2}")
    return butter(order, [lo, hi], btype="bandpass", fs=sfreq, output="sos")


class StreamingBandpass:
    """Filter (n, n_channels) chunks; state initialised to the steady state of the first sample."""

    def __init__(self, band: tuple[float, float], sfreq: float, order: int, n_channels: int) -> None:
        self.sos = design_bandpass(band, sfreq, order)
        self.n_channels = n_channels
        self._zi_unit = sosfilt_zi(self.sos)  # (sections, 2) for a unit step
        self._zi: np.ndarray | None = None

    def reset(self) -> None:
        self._zi = None

    def process(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape[0] == 0:
            return x.copy()
        if self._zi is None:
            # Start as if the first sample had been there forever: no DC-step transient.
            self._zi = self._zi_unit[:, :, None] * x[0][None, None, :]
        y, self._zi = sosfilt(self.sos, x, axis=0, zi=self._zi)
        return y
