"""Unsupervised Riemannian re-centring (Zanini et al. 2018) on the live stream.

The classifier was trained on tangent vectors at the training reference ``P``. Re-centring
both the training data (at ``P``) and the session data (at its own mean ``M``) to the identity
is equivalent to keeping ``P`` and mapping every incoming covariance by the congruence
``C -> P^1/2 M^-1/2 C M^-1/2 P^1/2``; its tangent vector at ``P`` is
``upper(logm(M^-1/2 C M^-1/2))``. So re-centring costs nothing per sample: the whitening
matrix of the projection is ``M^-1/2`` instead of ``P^-1/2``.

Update rule (every ``every`` samples, one block; guarded against class imbalance, pyriemann
issue #490, where the mean of an unbalanced session drags the reference towards one class):

- a window is *accepted* when it is valid, not an artifact, and the classifier is confident
  (``max p > confidence``); it votes for the mean of its predicted class only;
- each class keeps its centre as a symmetric matrix ``D_k`` in whitened log coordinates at
  ``M`` (``D_k = 0``: the class centre is ``M``); per block with ``m_k`` accepted windows of
  class k, ``D_k <- D_k + r_k (mean_j logm(M^-1/2 C_j M^-1/2) - D_k)`` with
  ``r_k = 1 - (1 - rate)^m_k`` (``rate`` per accepted window);
- ``M`` moves to the (first-order) midpoint of the two class centres:
  ``Delta = (D_0 + D_1) / 2``, ``M <- M^1/2 expm(Delta) M^1/2``, and the class centres are
  re-expressed at the new ``M``: ``D_k <- Q (D_k - Delta) Q^T`` with the orthogonal
  ``Q = M_new^-1/2 M^1/2 expm(Delta/2)`` (exact congruence, first order in the log).

So ``M`` follows the balanced midpoint of the session's class centres, not the raw mean of
whatever the session contains; a session that only ever shows one class moves ``M`` at most
half-way towards it.
"""

from __future__ import annotations

import numpy as np

from daemon.core.features.tangent import positive_definite, upper_weights


def _eig_fn(w: np.ndarray, v: np.ndarray, fn) -> np.ndarray:
    return (v * fn(w)[..., None, :]) @ np.swapaxes(v, -1, -2)


def project(isqrt: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangent vectors with whitening ``isqrt``: same operations and validity rule as
    ``TangentSpace.transform``, and the whitened logs the re-centring learns from.

    Returns (vectors (B, d), valid (B,), logm (B, n, n)); invalid rows are NaN.
    """
    n = covs.shape[-1]
    idx, coeffs = upper_weights(n)
    m = isqrt @ covs @ isqrt
    w, v = np.linalg.eigh(m)
    valid = positive_definite(w)
    logw = np.log(np.where(valid[:, None], w, 1.0))
    logm = (v * logw[:, None, :]) @ np.swapaxes(v, -1, -2)
    t = coeffs * logm[:, idx[0], idx[1]]
    t[~valid] = np.nan
    return t, valid, logm


class Recentering:
    """Session reference ``M`` (starts at the training reference) and its whitening ``M^-1/2``."""

    def __init__(self, reference: np.ndarray, rate: float, confidence: float) -> None:
        self.reference = np.asarray(reference, dtype=np.float64)
        self.rate = rate
        self.confidence = confidence
        self.n = self.reference.shape[0]
        self._set_mean(self.reference)
        self.centres = np.zeros((2, self.n, self.n))  # D_k, whitened log coordinates at M
        self.accepted = np.zeros(2, dtype=np.int64)  # accepted windows per predicted class
        self.updates = 0

    def _set_mean(self, mean: np.ndarray) -> None:
        mean = (mean + mean.T) / 2
        w, v = np.linalg.eigh(mean)
        self.mean = mean
        self.sqrt = _eig_fn(w, v, np.sqrt)
        self.isqrt = _eig_fn(w, v, lambda x: 1.0 / np.sqrt(x))

    def accept(self, proba: np.ndarray, usable: np.ndarray) -> np.ndarray:
        """Windows allowed to update: usable (valid, clean) and confident."""
        conf = np.zeros(len(proba), dtype=bool)
        if usable.any():
            conf[usable] = np.max(proba[usable], axis=1) > self.confidence
        return conf

    def update(self, logm: np.ndarray, proba: np.ndarray, accepted: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """One block. ``logm`` (B, n, n) whitened logs at the current ``M``. Returns (Delta, Q)
        of the step (to re-express other states kept at ``M``), or None when ``M`` did not move."""
        if self.rate == 0 or not accepted.any():
            return None
        cls = np.argmax(proba[accepted], axis=1)
        logs = logm[accepted]
        for k in (0, 1):
            sel = cls == k
            m_k = int(sel.sum())
            if m_k:
                r = 1.0 - (1.0 - self.rate) ** m_k
                self.centres[k] += r * (logs[sel].mean(axis=0) - self.centres[k])
                self.accepted[k] += m_k
        delta = (self.centres[0] + self.centres[1]) / 2
        delta = (delta + delta.T) / 2
        w, v = np.linalg.eigh(delta)
        e = _eig_fn(w, v, np.exp)
        e_half = _eig_fn(w, v, lambda x: np.exp(x / 2))
        old_sqrt = self.sqrt
        self._set_mean(old_sqrt @ e @ old_sqrt)
        q = self.isqrt @ old_sqrt @ e_half
        self.centres = q @ (self.centres - delta) @ q.T
        self.centres = (self.centres + np.swapaxes(self.centres, -1, -2)) / 2
        self.updates += 1
        return delta, q

    def distance_to(self, c: np.ndarray) -> float:
        """Riemannian distance of the session reference to ``c`` (for tests and monitoring)."""
        w = np.linalg.eigvalsh(self.isqrt @ c @ self.isqrt)
        return float(np.sqrt(np.sum(np.log(w) ** 2)))
