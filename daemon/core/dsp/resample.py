"""Streaming rational resampling (polyphase FIR), chunking-invariant.

Output sample ``k`` is the dot product of one fixed polyphase tap vector with a fixed window
of input samples, whatever the chunking, so chunked and whole-signal output are identical.
The filter is causal (output lags by half the FIR length, about ``10 / min(fs_in, fs_out)``
seconds for the default length).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from scipy.signal import firwin


def rational_ratio(fs_in: float, fs_out: float, max_denominator: int = 1000) -> tuple[int, int]:
    """(up, down) with fs_out / fs_in == up / down, refusing ratios that are not close to rational."""
    if fs_in <= 0 or fs_out <= 0:
        raise ValueError("sampling rates must be positive")
    frac = Fraction(fs_out / fs_in).limit_denominator(max_denominator)
    if abs(float(frac) * fs_in - fs_out) > 1e-9 * fs_out:
        raise ValueError(f"cannot resample {fs_in} Hz to {fs_out} Hz with a rational ratio")
    return frac.numerator, frac.denominator


def design_antialias(up: int, down: int, half_len_per_phase: int = 10, beta: float = 5.0) -> np.ndarray:
    """Kaiser-windowed low-pass at the upsampled rate, gain ``up`` (as scipy.signal.resample_poly)."""
    max_rate = max(up, down)
    half_len = half_len_per_phase * max_rate
    taps = firwin(2 * half_len + 1, 1.0 / max_rate, window=("kaiser", beta))
    return taps * up


class StreamingResampler:
    """Resample chunks of (n_samples, n_channels) from ``fs_in`` to ``fs_out``.

    State: the last input samples needed by the next outputs and the output counter.
    ``fs_in == fs_out`` is an exact pass-through.
    """

    def __init__(self, fs_in: float, fs_out: float, n_channels: int) -> None:
        self.up, self.down = rational_ratio(fs_in, fs_out)
        self.n_channels = n_channels
        self.passthrough = self.up == self.down
        if self.passthrough:
            return
        h = design_antialias(self.up, self.down)
        taps_per_phase = -(-len(h) // self.up)
        h = np.concatenate([h, np.zeros(taps_per_phase * self.up - len(h))])
        # phases[p, i] multiplies input x[n0 - i] for outputs whose upsampled index m has m % up == p.
        self._phases = h.reshape(taps_per_phase, self.up).T.copy()
        self._taps = taps_per_phase
        self.reset()

    def reset(self) -> None:
        """Forget the signal (e.g. after a gap): zeros before the next sample."""
        if self.passthrough:
            return
        self._history = np.zeros((self._taps - 1, self.n_channels))
        self._n_in = 0  # input samples consumed so far
        self._k = 0  # next output index

    def process(self, x: np.ndarray) -> np.ndarray:
        """Feed (n, n_channels) input; return the (m, n_channels) outputs now computable."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise ValueError(f"expected (n, {self.n_channels}) samples, got {x.shape}")
        if self.passthrough:
            return x.copy()
        buf = np.concatenate([self._history, x])  # buf[j] is input index j - (taps - 1) + n_in_before
        base = self._n_in - (self._taps - 1)
        self._n_in += len(x)
        # Outputs k with newest input index n0 = (k*down) // up available (n0 < n_in).
        k_end = -(-(self._n_in * self.up) // self.down)  # first k with k*down >= n_in*up
        ks = np.arange(self._k, k_end)
        self._k = k_end
        keep = self._taps - 1
        self._history = buf[len(buf) - keep :] if keep else buf[:0]
        if ks.size == 0:
            return np.zeros((0, self.n_channels))
        m = ks * self.down
        phase = m % self.up
        n0 = m // self.up - base  # position of the newest input sample in buf
        idx = n0[:, None] - np.arange(self._taps)[None, :]  # (k, taps), newest first
        windows = buf[idx]  # (k, taps, channels)
        return np.einsum("kt,ktc->kc", self._phases[phase], windows)
