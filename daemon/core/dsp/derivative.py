"""First difference ``x_t - x_{t-1}`` across chunks."""

from __future__ import annotations

import numpy as np


class StreamingDerivative:
    """The first sample after start/reset has derivative 0 (it is its own predecessor)."""

    def __init__(self) -> None:
        self._last: np.ndarray | None = None

    def reset(self) -> None:
        self._last = None

    def process(self, x: np.ndarray) -> np.ndarray:
        if x.shape[0] == 0:
            return x.copy()
        prev = x[:1] if self._last is None else self._last[None, :]
        self._last = x[-1].copy()
        return np.diff(np.concatenate([prev, x]), axis=0)
