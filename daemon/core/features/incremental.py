"""Tangent vectors of consecutive sliding windows without a full ``eigh`` per window.

The live path projects ``M = P^-1/2 (s C + a I) P^-1/2`` for every sample, where ``s C + a I``
is the regularised covariance (``a`` is the ridge, ``eps tr(C)/n`` by default). From one sample
to the next ``C`` changes by a rank-two term (:func:`~daemon.core.features.covariance.replacement_kernel`),
so the eigen-decomposition of ``M`` is updated by two rank-one steps
(:mod:`daemon.core.features.eigupdate`) instead of recomputed.

The ridge is the part that is not low rank: whitened, ``a I`` becomes ``a P^-1``, and ``a``
follows the trace. The decomposition is therefore kept for the ridge ``a0`` of its last exact
refresh, and the log of the actual ``M = M0 + (a - a0) P^-1`` is taken to first order with the
Daleckii-Krein formula: in the eigenbasis of ``M0``,
``log M = V (log W + (a - a0) (V^T P^-1 V) o D) V^T`` with ``D`` the divided differences of
``log``. A window is recomputed with ``eigh`` (exactly as
:meth:`~daemon.core.features.tangent.TangentSpace.transform` does) when the relative ridge term
``|W^-1/2 (a - a0) V^T P^-1 V W^-1/2|_F`` exceeds ``max_shift``, when it is badly
conditioned, when it does not continue the previous window, or ``refresh_every`` samples after
the last refresh.

Exactness: without a ridge (``regularization: none``) the updates are exact (1e-8 relative
over one simulated hour, tested). With the default ridge the small eigenvalues of real EEG
windows are ridge-dominated and the trace moves by ~1e-3 per sample, so the first-order term
leaves ~1e-6 relative error (measured on EEGMMIDB, tested < 1e-5): this projection is used in
``service.fast_mode`` only, and exact mode keeps one ``eigh`` per window.
"""

from __future__ import annotations

import numpy as np

from daemon.core.features.covariance import replacement_kernel
from daemon.core.features.tangent import TangentSpace, positive_definite

COND_FLOOR = 1e-10  # w_min / w_max below this: recompute (the update's relative accuracy is |M|-based)


class IncrementalTangent:
    """Tangent projection of consecutive windows by rank-two eigen-updates (state per stream).

    Parameters
    ----------
    tangent : TangentSpace
        The projection (reference and weights) whose ``transform`` this reproduces.
    window : int
        Window length in samples (fixes the rank-two step).
    scale : float
        ``s`` of the regularisation ``s C + a I`` (1 for ``eps`` and ``none``).
    refresh_every : int
        Recompute the decomposition exactly every N windows.
    max_shift : float
        Largest ridge term ``|W^-1/2 (a - a0) V^T P^-1 V W^-1/2|_F`` accepted without a refresh
        (the first-order formula's error is of the order of its square).
    """

    def __init__(
        self, tangent: TangentSpace, window: int, scale: float = 1.0, refresh_every: int = 64,
        max_shift: float = 1e-2,
    ) -> None:
        self.tangent = tangent
        self.window = window
        self.scale = scale
        self.refresh_every = refresh_every
        self.max_shift = max_shift
        self.pinv = tangent.isqrt @ tangent.isqrt
        self.pinv_norm = 1.0 / float(np.linalg.eigvalsh(tangent.reference)[0])
        k, r = np.linalg.eigh(replacement_kernel(window))  # k[0] < 0 < k[1]
        self._kneg, self._kpos = float(k[0]) * scale, float(k[1]) * scale
        self._rot = r
        self.refreshes = 0  # exact recomputations (counted for the benchmarks and tests)
        # numba is imported (and its cached kernels loaded) only when a stream uses fast mode,
        # so exact mode's start-up does not pay for it.
        from daemon.core.features.eigupdate import log_from_update, rank_two_run

        self._rank_two_run, self._log_from_update = rank_two_run, log_from_update
        self.reset()

    def reset(self) -> None:
        self._w: np.ndarray | None = None
        self._v: np.ndarray | None = None
        self._shift0 = 0.0
        self._age = 0
        self._token: object = None
        self._last = -2  # sample number of the last row seen

    def transform(
        self, covs: np.ndarray, shift: np.ndarray, centred: np.ndarray, full: np.ndarray, serial: np.ndarray,
        token: object,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Tangent vectors and validity of K consecutive windows, as ``TangentSpace.transform``.

        ``covs`` (K, n, n) regularised covariances, ``shift`` (K,) their ridge ``a``,
        ``centred`` (K, n, 2) each window's step [u, v] from the window before it, ``full`` (K,)
        whether that window was full (the step is a replacement), ``serial`` (K,) the windows'
        sample numbers: a row continues the decomposition only when its number follows the
        previous row's (or the last row of the previous call with the same ``token``, which
        identifies the stream's covariance state).
        """
        k_rows = len(covs)
        out = np.full((k_rows, self.tangent.n_features), np.nan)
        valid = np.zeros(k_rows, dtype=bool)
        if token != self._token:
            self.reset()
            self._token = token
        serial = np.asarray(serial, dtype=np.int64)
        chained = np.asarray(full, dtype=bool) & (np.diff(serial, prepend=self._last) == 1)
        if k_rows:
            self._last = int(serial[-1])
        # The rank-two factors, whitened: p_i, q_i with  M_i - M_{i-1} = kpos p p^T + kneg q q^T.
        pq = (centred @ self._rot).transpose(0, 2, 1) @ self.tangent.isqrt  # (K, 2, n)
        q_all, p_all = np.ascontiguousarray(pq[:, 0]), np.ascontiguousarray(pq[:, 1])
        i = 0
        while i < k_rows:
            if self._w is None or not chained[i] or self._age >= self.refresh_every:
                self._exact(covs[i], shift[i], out, valid, i)
                i += 1
                continue
            stop = i + 1
            limit = min(k_rows, i + self.refresh_every - self._age)
            while stop < limit and chained[stop]:
                stop += 1
            ws = np.empty((stop - i, self.tangent.n))
            vs = np.empty((stop - i, self.tangent.n, self.tangent.n))
            done = self._rank_two_run(self._w, self._v, p_all[i:stop], q_all[i:stop], self._kpos, self._kneg, ws, vs)
            ws, vs = ws[:done], vs[:done]
            delta = shift[i : i + done] - self._shift0
            g, size = self._ridge_term(ws, vs, delta)
            ok = (ws[:, 0] > COND_FLOOR * ws[:, -1]) & (size <= self.max_shift)
            if not ok.all():
                done = int(np.argmin(ok))
            if done:
                out[i : i + done] = self._features(ws[:done], vs[:done], delta[:done], g[:done])
                valid[i : i + done] = True
                self._w, self._v = ws[done - 1].copy(), vs[done - 1].copy()
                self._age += done
            if i + done < stop:  # an update failed or was not accurate enough: recompute this row
                self._w = None
            i += done

        return out, valid

    def _exact(self, cov: np.ndarray, shift: float, out: np.ndarray, valid: np.ndarray, i: int) -> None:
        self.refreshes += 1
        t = self.tangent
        w, v = np.linalg.eigh(t.isqrt @ cov @ t.isqrt)
        ok = bool(positive_definite(w))
        self._w = None
        if not ok:
            return
        out[i] = t.vectorize((v * np.log(w)) @ v.T)
        valid[i] = True
        if w[0] > COND_FLOOR * w[-1]:
            self._w, self._v, self._shift0, self._age = w, np.ascontiguousarray(v), float(shift), 0

    def _ridge_term(self, w: np.ndarray, v: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(a - a0) V^T P^-1 V`` per row and its size ``|W^-1/2 (.) W^-1/2|_F`` (the second-order
        term of the log is of the order of its square)."""
        if not np.any(delta != 0.0):
            return np.zeros(v.shape), np.zeros(len(w))
        b = self.tangent.isqrt @ v
        g = delta[:, None, None] * (np.swapaxes(b, -1, -2) @ b)
        r = 1.0 / np.sqrt(w)
        size = np.linalg.norm((g * r[:, :, None] * r[:, None, :]).reshape(len(w), -1), axis=1)
        return g, size

    def _features(self, w: np.ndarray, v: np.ndarray, delta: np.ndarray, g: np.ndarray) -> np.ndarray:
        logm = np.empty(v.shape)
        self._log_from_update(w, v, g, logm)
        return self.tangent.vectorize(logm)
