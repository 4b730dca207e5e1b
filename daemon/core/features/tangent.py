"""Tangent-space projection at a reference SPD matrix, vectorised like pyriemann's TangentSpace.

``t = upper(logm(P^-1/2 C P^-1/2))`` with unit weight on the diagonal and sqrt(2) off the
diagonal, row-major upper-triangle order (``np.triu_indices``). ``P^-1/2`` is computed once.
"""

from __future__ import annotations

import numpy as np

# Smallest eigenvalue over largest below which a matrix counts as singular. A rank-deficient
# covariance (a common average reference without regularisation) has a smallest eigenvalue of
# rounding size, of either sign depending on the CPU's kernels; its log would be a huge,
# meaningless feature. Regularised EEG covariances sit many decades above this.
SPD_RCOND = 1e-12


def positive_definite(w: np.ndarray) -> np.ndarray:
    """Whether eigenvalues ``w`` (..., n), ascending as ``eigh`` returns them, are those of a
    usable SPD matrix: all finite, the smallest above ``SPD_RCOND`` times the largest."""
    return np.all(np.isfinite(w), axis=-1) & (w[..., 0] > SPD_RCOND * w[..., -1])


def spd_function(m: np.ndarray, fn) -> np.ndarray:
    """Apply ``fn`` to the eigenvalues of symmetric matrices (..., n, n) (float64 ``eigh``)."""
    w, v = np.linalg.eigh(m)
    return (v * fn(w)[..., None, :]) @ np.swapaxes(v, -1, -2)


def upper_weights(n: int) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    idx = np.triu_indices(n)
    coeffs = np.where(idx[0] == idx[1], 1.0, np.sqrt(2.0))
    return idx, coeffs


def upper(m: np.ndarray) -> np.ndarray:
    """Weighted upper triangle of symmetric matrices (..., n, n) -> (..., n(n+1)/2)."""
    idx, coeffs = upper_weights(m.shape[-1])
    return coeffs * m[..., idx[0], idx[1]]


def unupper(t: np.ndarray, n: int) -> np.ndarray:
    """Inverse of :func:`upper`."""
    idx, coeffs = upper_weights(n)
    m = np.zeros(t.shape[:-1] + (n, n))
    m[..., idx[0], idx[1]] = t / coeffs
    m[..., idx[1], idx[0]] = t / coeffs
    return m


class TangentSpace:
    """Projection at a fixed reference ``P`` (n x n SPD). Pure: no fitting, no hidden state."""

    def __init__(self, reference: np.ndarray) -> None:
        ref = np.asarray(reference, dtype=np.float64)
        if ref.ndim != 2 or ref.shape[0] != ref.shape[1]:
            raise ValueError("reference must be a square matrix")
        w = np.linalg.eigvalsh(ref)
        if not np.all(np.isfinite(w)) or w[0] <= 0:
            raise ValueError("reference must be symmetric positive definite")
        self.reference = ref
        self.n = ref.shape[0]
        self.isqrt = spd_function(ref, lambda x: 1.0 / np.sqrt(x))
        self._idx, self._coeffs = upper_weights(self.n)

    @property
    def n_features(self) -> int:
        return self.n * (self.n + 1) // 2

    def vectorize(self, logm: np.ndarray) -> np.ndarray:
        """Weighted upper triangle of log-matrices (..., n, n) -> (..., n(n+1)/2)."""
        return self._coeffs * logm[..., self._idx[0], self._idx[1]]

    def whiten(self, covs: np.ndarray) -> np.ndarray:
        return self.isqrt @ covs @ self.isqrt

    def transform(self, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, n, n) covariances -> (B, n(n+1)/2) vectors and a (B,) validity mask.

        A matrix whose whitened eigenvalues are not :func:`positive_definite` is invalid; its row
        is NaN (never an exception: the live path abstains on it).
        """
        m = self.whiten(covs)
        w, v = np.linalg.eigh(m)
        valid = positive_definite(w)
        logw = np.log(np.where(valid[:, None], w, 1.0))
        logm = (v * logw[:, None, :]) @ np.swapaxes(v, -1, -2)
        t = self.vectorize(logm)
        t[~valid] = np.nan
        return t, valid
