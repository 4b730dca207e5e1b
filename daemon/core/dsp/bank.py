"""A filter bank of signal chains: one resample -> band-pass -> derivative chain per branch."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from daemon.core.dsp.chain import SignalChain


class ChainBank:
    """Branches of one stream, each a :class:`SignalChain` with its own band.

    ``process(x)`` returns (m, n_branches, n_channels): every branch yields the same number of
    samples (they share the resampling ratio), so row ``i`` of every branch is the same instant.
    """

    def __init__(
        self, n_channels: int, fs_in: float, fs_out: float, bands: Sequence[tuple[float, float]],
        order: int, derivative: bool,
    ) -> None:
        if not bands:
            raise ValueError("a filter bank needs at least one band")
        self.n_channels = n_channels
        self.chains = [SignalChain(n_channels, fs_in, fs_out, tuple(b), order, derivative) for b in bands]

    @property
    def resampler(self):
        """The first branch's resampler (all branches resample alike)."""
        return self.chains[0].resampler

    def reset(self) -> None:
        for c in self.chains:
            c.reset()

    def process(self, x: np.ndarray) -> np.ndarray:
        return np.stack([c.process(x) for c in self.chains], axis=1)
