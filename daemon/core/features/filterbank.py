"""Filter-bank features: one sliding covariance and one tangent projection per branch.

A branch is a (band, window) pair (``EngineConfig.branches``). The covariances of all branches
at one instant form a (n_branches, n, n) stack; the feature vector is the concatenation of
the branches' tangent vectors, in branch order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from daemon.core.features.covariance import SlidingCovariance
from daemon.core.features.tangent import TangentSpace


class CovarianceBank:
    """Sliding covariances of several branches of one stream.

    Parameters
    ----------
    n_channels : int
    windows : sequence of int
        Window of each branch.
    sources : sequence of int
        Index (in the filter bank's output) of the band each branch reads.
    refresh_every : int
    """

    def __init__(self, n_channels: int, windows: Sequence[int], sources: Sequence[int], refresh_every: int) -> None:
        if len(windows) != len(sources) or not windows:
            raise ValueError("one window and one source band per branch")
        self.n = n_channels
        self.sources = tuple(int(s) for s in sources)
        self.covs = [SlidingCovariance(n_channels, int(w), refresh_every) for w in windows]

    @property
    def window(self) -> int:
        """The longest window: a stack is complete once it has filled."""
        return max(c.window for c in self.covs)

    @property
    def filled(self) -> int:
        return min(c.filled for c in self.covs)

    def reset(self) -> None:
        for c in self.covs:
            c.reset()

    def update(self, y: np.ndarray, keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(B, n_bands, n) filtered samples -> (K, n_branches, n, n) covariances, (K,) complete.

        A stack is complete when every branch's window is (the longest one decides).
        """
        out = [c.update(y[:, s], keep) for c, s in zip(self.covs, self.sources, strict=True)]
        covs = np.stack([c for c, _ in out], axis=1)
        complete = np.logical_and.reduce([k for _, k in out])
        return covs, complete


class TangentBank:
    """Tangent projection of each branch at its own reference; vectors concatenated.

    ``references`` (n_branches, n, n). Same interface as :class:`TangentSpace`.
    """

    def __init__(self, references: np.ndarray) -> None:
        refs = np.asarray(references, dtype=np.float64)
        if refs.ndim != 3:
            raise ValueError("references must be a (n_branches, n, n) stack")
        self.spaces = [TangentSpace(r) for r in refs]
        self.reference = refs
        self.n = refs.shape[-1]

    @property
    def n_features(self) -> int:
        return sum(s.n_features for s in self.spaces)

    def transform(self, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, n_branches, n, n) -> (B, n_branches * n(n+1)/2) vectors and a (B,) validity mask
        (invalid when any branch is; rows of invalid stacks are NaN)."""
        parts = [s.transform(covs[:, k]) for k, s in enumerate(self.spaces)]
        x = np.concatenate([t for t, _ in parts], axis=1)
        valid = np.logical_and.reduce([v for _, v in parts])
        x[~valid] = np.nan
        return x, valid


def branch_columns(n: int, branches: Sequence[int], n_branches: int) -> np.ndarray | None:
    """Columns of the concatenated tangent vector (:class:`TangentBank`) that hold ``branches``
    (each branch n(n+1)/2 wide); None when that is every branch (no selection needed)."""
    if tuple(branches) == tuple(range(n_branches)):
        return None
    d = n * (n + 1) // 2
    return np.concatenate([np.arange(k * d, (k + 1) * d) for k in branches]).astype(np.intp)


def branch_sources(bands: Sequence[tuple[float, float]], branches: Sequence[tuple[tuple[float, float], int]]) -> list[int]:
    """Index in ``bands`` of each branch's band."""
    index = {tuple(b): i for i, b in enumerate(bands)}
    return [index[tuple(b)] for b, _ in branches]
