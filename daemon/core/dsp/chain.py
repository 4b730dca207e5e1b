"""The per-stream signal chain: resample -> band-pass -> derivative (batch = one big chunk)."""

from __future__ import annotations

import numpy as np

from daemon.core.dsp.bandpass import StreamingBandpass
from daemon.core.dsp.derivative import StreamingDerivative
from daemon.core.dsp.resample import StreamingResampler


class SignalChain:
    """Stateful DSP of one stream. ``process`` takes samples at ``fs_in``, returns them at ``fs_out``.

    Feeding a whole recording as one chunk is the batch form; any chunking gives the same output.
    """

    def __init__(
        self,
        n_channels: int,
        fs_in: float,
        fs_out: float,
        band: tuple[float, float],
        order: int,
        derivative: bool,
    ) -> None:
        self.n_channels = n_channels
        self.resampler = StreamingResampler(fs_in, fs_out, n_channels)
        self.bandpass = StreamingBandpass(band, fs_out, order, n_channels)
        self.derivative = StreamingDerivative() if derivative else None

    def reset(self) -> None:
        """Forget the past (after a gap or corrupt samples)."""
        self.resampler.reset()
        self.bandpass.reset()
        if self.derivative is not None:
            self.derivative.reset()

    def process(self, x: np.ndarray) -> np.ndarray:
        y = self.bandpass.process(self.resampler.process(x))
        return self.derivative.process(y) if self.derivative is not None else y
