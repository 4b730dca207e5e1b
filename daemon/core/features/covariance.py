"""Sliding-window sample covariance, updated incrementally (rank-one add/remove per sample).

The covariance of the last ``W`` samples is ``(S2 - s1 s1^T / W) / W`` (centred, divided by W:
pyriemann's ``scm``), with ``s1`` the sum and ``S2`` the sum of outer products over the window.
Per chunk of B samples the sums after each sample are a cumulative sum of rank-two updates
(B x n x n, vectorised), so the cost per sample is O(n^2). When only some rows are wanted
(training keeps every ``stride``-th window), ``update(x, keep)`` adds each segment between
kept rows as one matrix product instead and never forms the other rows. Drift control: every
``refresh_every`` samples the sums are recomputed exactly from the ring buffer.
Accumulators are float64 (float32 loses positive-definiteness at 64 channels).

With ``record_factors`` set, ``update(x)`` also keeps each row's rank-two step
(:class:`RankTwoSteps`): replacing the oldest sample ``o`` by ``x`` in a full window changes
the covariance by ``[u v] K [u v]^T`` with ``u = x - m``, ``v = o - m`` (``m`` the mean before
the step) and the constant 2 x 2 matrix ``K`` of :func:`replacement_kernel`. The incremental
tangent projection (``daemon.core.features.incremental``) updates its eigen-decomposition with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def replacement_kernel(window: int) -> np.ndarray:
    """K with ``C' - C = [u v] K [u v]^T`` when one sample of a full window is replaced.

    ``W (C' - C) = u u^T - v v^T - (u - v)(u - v)^T / W`` (u, v centred at the old mean).
    """
    w = float(window)
    return np.array([[1.0 - 1.0 / w, 1.0 / w], [1.0 / w, -1.0 - 1.0 / w]]) / w


@dataclass
class RankTwoSteps:
    """The rank-two step of each row of the last ``update(x)`` (see the module docstring).

    ``centred`` (B, n, 2): [u, v] per row; ``full`` (B,): the window was full before the row
    (only then is the step a replacement); ``serial`` (B,): each row's sample number (counted
    since the object was made, across resets); ``last``: the last row's covariance.
    """

    centred: np.ndarray
    full: np.ndarray
    serial: np.ndarray
    last: np.ndarray


def covariance_from_sums(s1: np.ndarray, s2: np.ndarray, count: int) -> np.ndarray:
    """Centred sample covariance from window sums; s1 (..., n), s2 (..., n, n)."""
    return (s2 - s1[..., :, None] * s1[..., None, :] / count) / count


def window_covariance(x: np.ndarray) -> np.ndarray:
    """Exact covariance of one window (W, n), computed directly (the reference)."""
    xc = x - x.mean(axis=0)
    return xc.T @ xc / x.shape[0]


def ridge(cov: np.ndarray, method: str, eps: float, shrinkage: float) -> tuple[float, np.ndarray]:
    """(scale, shift (...,)) with ``regularize(C) = scale * C + shift * I``."""
    if method == "none":
        return 1.0, np.zeros(cov.shape[:-2])
    mu = np.trace(cov, axis1=-2, axis2=-1) / cov.shape[-1]
    if method == "eps":
        return 1.0, eps * mu
    if method == "shrinkage":
        return 1.0 - shrinkage, shrinkage * mu
    raise ValueError(f"unknown regularization {method!r}")


def regularize(cov: np.ndarray, method: str, eps: float, shrinkage: float) -> np.ndarray:
    """``eps``: C + eps * tr(C)/n * I; ``shrinkage``: (1-a) C + a tr(C)/n I; ``none``: C."""
    if method == "none":
        return cov
    scale, shift = ridge(cov, method, eps, shrinkage)
    out = cov * scale if scale != 1.0 else cov.copy()
    diag = np.einsum("...ii->...i", out)
    diag += shift[..., None]
    return out


class SlidingCovariance:
    """Covariance of the last ``window`` samples after every new sample.

    ``update(x)`` returns (B, n, n) covariances, one per input row, and a boolean mask of which
    are complete (the window has been filled since start/reset). ``update(x, keep)`` returns
    only the rows where the boolean mask ``keep`` (B,) is set: the same sums, the same refresh
    points, so the same covariances to rounding.
    """

    def __init__(self, n_channels: int, window: int, refresh_every: int = 4096) -> None:
        self.n = n_channels
        self.window = window
        self.refresh_every = refresh_every
        self.record_factors = False
        self.steps: RankTwoSteps | None = None
        self.resets = 0  # a window after a reset does not continue the one before it
        self.serial = 0  # samples pushed since construction (never reset)
        self.reset()

    def reset(self) -> None:
        self.resets += 1
        self.steps = None
        self._ring = np.zeros((self.window, self.n))
        self._pos = 0  # ring index of the oldest sample (= where the next one goes)
        self._filled = 0
        self._s1 = np.zeros(self.n)
        self._s2 = np.zeros((self.n, self.n))
        self._since_refresh = 0

    @property
    def filled(self) -> int:
        return self._filled

    def window_samples(self) -> np.ndarray:
        """The samples of the current window, oldest first (copy)."""
        return np.roll(self._ring, -self._pos, axis=0)[self.window - self._filled :]

    def _refresh(self) -> None:
        x = self._ring
        self._s1 = x.sum(axis=0)
        self._s2 = x.T @ x
        self._since_refresh = 0

    def update(self, x: np.ndarray, keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=np.float64)
        b = x.shape[0]
        rows = np.arange(b) if keep is None else np.flatnonzero(keep)
        covs = np.empty((len(rows), self.n, self.n))
        complete = np.empty(len(rows), dtype=bool)
        record = self.record_factors and keep is None and b > 0
        centred = np.empty((b, self.n, 2)) if record else None
        full = np.empty(b, dtype=bool) if record else None
        self.steps = None
        first = self.serial + 1
        start = 0
        while start < b:
            # Split so that a refresh happens exactly every refresh_every samples.
            stop = min(b, start + self.refresh_every - self._since_refresh, start + self.window)
            lo, hi = np.searchsorted(rows, [start, stop])
            if record:
                self._steps(x[start:stop], centred[start:stop], full[start:stop])
            if keep is None:
                self._update_block(x[start:stop], covs[lo:hi], complete[lo:hi])
            else:
                self._update_block_at(x[start:stop], rows[lo:hi] - start, covs[lo:hi], complete[lo:hi])
            if self._since_refresh >= self.refresh_every:
                self._refresh()
            start = stop
        if record:
            self.steps = RankTwoSteps(centred, full, first + np.arange(b), covs[-1])
        return covs, complete

    def _steps(self, x: np.ndarray, centred: np.ndarray, full: np.ndarray) -> None:
        """Each row's [u, v] (centred at the mean before it), before the block is pushed."""
        b, w = x.shape[0], self.window
        slots = (self._pos + np.arange(b)) % w
        old = self._ring[slots]
        s1 = self._s1 + np.concatenate([np.zeros((1, self.n)), np.cumsum(x - old, axis=0)[:-1]])
        mean = s1 / w
        centred[:, :, 0] = x - mean
        centred[:, :, 1] = old - mean
        full[:] = self._filled + np.arange(b) >= w

    def _push(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Write a block (<= window rows) into the ring; returns (removed rows, fill after each row)."""
        b = x.shape[0]  # b <= window, so each ring slot is written at most once
        slots = (self._pos + np.arange(b)) % self.window
        old = self._ring[slots].copy()  # zeros while filling, so removal is a no-op then
        self._ring[slots] = x
        self._pos = (self._pos + b) % self.window
        filled = self._filled + np.arange(1, b + 1)
        self._filled = min(self.window, self._filled + b)
        self._since_refresh += b
        self.serial += b
        return old, filled

    def _update_block(self, x: np.ndarray, out: np.ndarray, complete: np.ndarray) -> None:
        old, filled = self._push(x)
        s1 = self._s1 + np.cumsum(x - old, axis=0)
        d2 = np.einsum("bi,bj->bij", x, x) - np.einsum("bi,bj->bij", old, old)
        s2 = self._s2 + np.cumsum(d2, axis=0)
        self._s1, self._s2 = s1[-1].copy(), s2[-1].copy()
        complete[:] = filled >= self.window
        counts = np.minimum(filled, self.window)[:, None, None]
        out[:] = (s2 - s1[:, :, None] * s1[:, None, :] / counts) / counts

    def _update_block_at(self, x: np.ndarray, rows: np.ndarray, out: np.ndarray, complete: np.ndarray) -> None:
        old, filled = self._push(x)
        s1 = self._s1 + np.cumsum(x - old, axis=0)
        s2, prev = self._s2.copy(), 0
        for j, r in enumerate(np.append(rows, len(x) - 1)):
            seg_x, seg_old = x[prev : r + 1], old[prev : r + 1]
            s2 += seg_x.T @ seg_x - seg_old.T @ seg_old
            prev = r + 1
            if j < len(rows):
                count = min(filled[r], self.window)
                out[j] = covariance_from_sums(s1[r], s2, count)
                complete[j] = filled[r] >= self.window
        self._s1, self._s2 = s1[-1].copy(), s2
