"""Online Riemannian potato field on the engine's per-sample covariance.

Reference: pyriemann's ``Potato`` (z-score of the log distance of a window to a centre,
iterative outlier removal at fit, ``partial_fit`` with a rate; Barachant et al. 2013) and
``PotatoField`` (one small potato per group of channels).

Two departures, both measured on EEGMMIDB (docs/adaptation.md):

- a field of channel groups, not one 64-channel potato: at 64 channels and 320-sample windows
  the distance of any window to any centre is dominated by the estimation noise of its many
  small eigenvalues (the affine-invariant distance to the training mean is ~exp(2.7) ~ 15 and
  an electrode pop moves it by ~1%); over the affected group of 4-9 channels it moves by far
  more. The groups' covariances are sub-blocks of the window covariance the engine already has,
  and their eigenvalues are cheap (k x k, k <= 9);
- the distance is the Thompson metric ``max_i |log lambda_i(G^-1/2 C G^-1/2)|`` (the sup-norm
  of the log-eigenvalues; affine-invariant like the Riemannian distance, which is their 2-norm):
  an artifact adds power in few directions, and the 2-norm dilutes it with the noise of all.

Per field f with centre ``G_f`` and window sub-block ``C_f``:
``z_f = (log d(G_f, C_f) - mu_f) / sigma_f``; a window is an artifact when
``max_f z_f > threshold``.

Start: centres are the training reference's sub-blocks; the first ``calibration`` complete
windows give ``mu_f, sigma_f`` by pyriemann's iterative outlier removal (mean/std of the log
distances, drop z >= threshold, repeat); nothing is flagged before. Then, once per block, the
clean windows (no field above the threshold) update each field with the per-window rate
``rate``: the centre by a geodesic step ``G_f <- G_f #_r mean(C_f)`` with
``r = 1 - (1 - rate)^m`` for m clean windows, and per clean window
``mu_f <- mu_f + rate (l - mu_f)``, ``sigma_f^2 <- sigma_f^2 + rate ((l - mu_f)^2 - sigma_f^2)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# 10-10 regions (EEG cap rows); channels of a model that are not named so are grouped in order.
FIELDS: dict[str, tuple[str, ...]] = {
    "frontopolar": ("Fp1", "Fpz", "Fp2", "AF7", "AF3", "AFz", "AF4", "AF8"),
    "frontal": ("F7", "F5", "F3", "F1", "Fz", "F2", "F4", "F6", "F8"),
    "temporal_left": ("FT7", "T7", "T9", "TP7"),
    "temporal_right": ("FT8", "T8", "T10", "TP8"),
    "frontocentral": ("FC5", "FC3", "FC1", "FCz", "FC2", "FC4", "FC6"),
    "central": ("C5", "C3", "C1", "Cz", "C2", "C4", "C6"),
    "centroparietal": ("CP5", "CP3", "CP1", "CPz", "CP2", "CP4", "CP6"),
    "parietal": ("P7", "P5", "P3", "P1", "Pz", "P2", "P4", "P6", "P8"),
    "occipital": ("PO7", "PO3", "POz", "PO4", "PO8", "O1", "Oz", "O2", "Iz"),
}
FALLBACK_SIZE = 8


def field_indices(channels: Sequence[str]) -> list[np.ndarray]:
    """Column indices of each field present in ``channels`` (>= 2 channels); channels in no
    named field form further fields of up to ``FALLBACK_SIZE`` channels, in order."""
    pos = {c.strip().strip(".").upper(): i for i, c in enumerate(channels)}
    used: set[int] = set()
    out = []
    for names in FIELDS.values():
        idx = [pos[n.upper()] for n in names if n.upper() in pos]
        if len(idx) >= 2:
            out.append(np.array(idx))
            used.update(idx)
    rest = [i for i in range(len(channels)) if i not in used]
    for s in range(0, len(rest), FALLBACK_SIZE):
        chunk = rest[s : s + FALLBACK_SIZE]
        if len(chunk) >= 2 or not out:
            out.append(np.array(chunk))
    return out


def robust_stats(logd: np.ndarray, threshold: float, n_iter: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Per field mean and std of log distances after iterative outlier removal (pyriemann
    ``Potato.fit``: drop z >= threshold, recompute, until stable)."""
    keep = np.ones(logd.shape, dtype=bool)
    for _ in range(n_iter):
        n = np.maximum(keep.sum(axis=0), 1)
        mu = np.where(keep, logd, 0).sum(axis=0) / n
        sigma = np.sqrt(np.where(keep, (logd - mu) ** 2, 0).sum(axis=0) / n)
        sigma = np.maximum(sigma, 1e-6)
        new = (logd - mu) / sigma < threshold
        if np.array_equal(new, keep):
            break
        keep = new
    return mu, sigma


def _fn(w: np.ndarray, v: np.ndarray, f) -> np.ndarray:
    return (v * f(w)[..., None, :]) @ np.swapaxes(v, -1, -2)


class _Field:
    def __init__(self, idx: np.ndarray, centre: np.ndarray) -> None:
        self.idx = idx
        self.set_centre(centre)

    def set_centre(self, g: np.ndarray) -> None:
        g = (g + g.T) / 2
        w, v = np.linalg.eigh(g)
        self.centre, self.sqrt, self.isqrt = g, _fn(w, v, np.sqrt), _fn(w, v, lambda x: 1 / np.sqrt(x))

    def sub(self, covs: np.ndarray) -> np.ndarray:
        return covs[:, self.idx[:, None], self.idx[None, :]]

    def log_distance(self, sub: np.ndarray) -> np.ndarray:
        w = np.linalg.eigvalsh(self.isqrt @ sub @ self.isqrt)
        d = np.max(np.abs(np.log(np.maximum(w, 1e-300))), axis=-1)
        return np.log(np.maximum(d, 1e-300))

    def step_towards(self, target: np.ndarray, r: float) -> None:
        """Geodesic step G <- G #_r target."""
        w, v = np.linalg.eigh(self.isqrt @ target @ self.isqrt)
        self.set_centre(self.sqrt @ _fn(w, v, lambda x: np.maximum(x, 1e-300) ** r) @ self.sqrt)


class OnlinePotato:
    """``step(covs)`` on each block of valid regularised windows returns their artifact mask."""

    def __init__(
        self, reference: np.ndarray, channels: Sequence[str], threshold: float, calibration: int, rate: float
    ) -> None:
        ref = np.asarray(reference, dtype=np.float64)
        self.fields = [_Field(i, ref[np.ix_(i, i)]) for i in field_indices(channels)]
        self.threshold = threshold
        self.calibration = calibration
        self.rate = rate
        self._cal: list[np.ndarray] = []
        self._n_cal = 0
        self.mu = np.full(len(self.fields), np.nan)
        self.sigma = np.full(len(self.fields), np.nan)
        self.flagged = 0
        self.seen = 0

    @property
    def calibrated(self) -> bool:
        return self._n_cal >= self.calibration

    def log_distances(self, covs: np.ndarray) -> np.ndarray:
        """(B, n_fields) log Riemannian distances of the windows' sub-blocks to the centres."""
        return np.stack([f.log_distance(f.sub(covs)) for f in self.fields], axis=1)

    def zscores(self, covs: np.ndarray) -> np.ndarray:
        return (self.log_distances(covs) - self.mu) / self.sigma

    def flag(self, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Artifact mask and log distances of valid windows, with the current state (pure)."""
        if len(covs) == 0:
            return np.zeros(0, dtype=bool), np.zeros((0, len(self.fields)))
        ld = self.log_distances(covs)
        if not self.calibrated:
            return np.zeros(len(covs), dtype=bool), ld
        return np.max((ld - self.mu) / self.sigma, axis=1) > self.threshold, ld

    def commit(self, covs: np.ndarray, ld: np.ndarray, artifact: np.ndarray) -> None:
        """End of a block: calibrate, or update the centres and statistics from its clean windows."""
        self.seen += len(covs)
        if not self.calibrated:
            take = ld[: self.calibration - self._n_cal]
            self._cal.append(take)
            self._n_cal += len(take)
            if self.calibrated:
                cal = np.concatenate(self._cal)
                self._cal = []
                self.mu, self.sigma = robust_stats(cal, self.threshold)
            return
        self.flagged += int(artifact.sum())
        clean = np.flatnonzero(~artifact)
        if self.rate > 0 and clean.size:
            r = self.rate
            mu, var = self.mu, self.sigma**2
            for row in ld[clean]:
                mu = mu + r * (row - mu)
                var = var + r * ((row - mu) ** 2 - var)
            self.mu, self.sigma = mu, np.sqrt(var)
            step = 1.0 - (1.0 - r) ** clean.size
            for f in self.fields:
                f.step_towards(f.sub(covs[clean]).mean(axis=0), step)

    def step(self, covs: np.ndarray) -> np.ndarray:
        """One whole block: flag, then commit."""
        artifact, ld = self.flag(covs)
        self.commit(covs, ld, artifact)
        return artifact
