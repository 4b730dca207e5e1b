"""Matching stream channels to model channels by name."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def normalise(name: str) -> str:
    """EEGMMIDB pads names with dots ("Fc5."); 10-10 names compare case-insensitively."""
    return name.strip().strip(".").upper()


class ChannelMismatch(ValueError):
    """The stream lacks channels the model needs."""

    def __init__(self, missing: list[str]) -> None:
        super().__init__(f"stream lacks {len(missing)} channel(s) the model needs: {', '.join(missing[:10])}"
                         + (" ..." if len(missing) > 10 else ""))
        self.missing = missing


def channel_map(stream_channels: Sequence[str], model_channels: Sequence[str]) -> np.ndarray:
    """Column index in the stream of each model channel (reordering and selecting)."""
    index = {}
    for i, name in enumerate(stream_channels):
        index.setdefault(normalise(name), i)
    missing = [m for m in model_channels if normalise(m) not in index]
    if missing:
        raise ChannelMismatch(missing)
    return np.array([index[normalise(m)] for m in model_channels], dtype=np.intp)
