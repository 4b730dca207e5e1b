"""Potato and re-centring state of one stream, one of each per branch of the model.

A model has one branch (a (band, window) pair) or several: a filter bank, a window ensemble, or
the rest stage's own branch (``EngineConfig.branches``). Each branch has its own covariance and
its own training reference, so each gets its own potato field and its own session reference:

- **artifact**: a window is an artifact when any field of any branch is above the threshold
  (the combined score is the largest z-score over branches and fields); every branch's potato
  then learns from the windows clean on all branches;
- **re-centring**: one acceptance rule for all branches (valid, not an artifact, and confident
  on the left/right question); each branch's reference learns from those windows, each window
  voting for its predicted side (``Recentering``).

Blocks of ``every`` output samples are aligned to the stream's own sample count, and the state
learns only at a block's end, so results do not depend on how the stream is chunked; the batch
path (:meth:`LiveAdaptation.run`) walks the same blocks over a recording's covariances.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from daemon.config.adaptation import AdaptationConfig, ArtifactConfig
from daemon.core.adaptation.potato import OnlinePotato
from daemon.core.adaptation.recentering import Recentering, project
from daemon.core.features import TangentSpace


class ProbabilityModel(Protocol):
    """A live evaluator: tangent vectors (B, d) -> probabilities (B, n_outputs), where
    ``n_outputs`` (an attribute, 2 when absent) is 3 with a rest stage."""

    def predict_proba(self, x: np.ndarray) -> np.ndarray: ...


class LiveAdaptation:
    """Potato and re-centring of one stream for one model.

    Parameters
    ----------
    reference : ndarray
        The model's training reference, (n, n), or (n_branches, n, n) for several branches.
    channels : sequence of str
        The model's channels (the potato groups them into fields).
    model_id : str
        Hot reload keeps this state only for the same model (:meth:`matches`).
    artifact, adaptation : ArtifactConfig, AdaptationConfig
        Either may be disabled; ``adaptation.every`` sets the block length in both cases.
    sfreq : float
        The model's rate (``artifact.calibration_s`` in windows).
    """

    def __init__(self, reference: np.ndarray, channels: Sequence[str], model_id: str, artifact: ArtifactConfig,
                 adaptation: AdaptationConfig, sfreq: float) -> None:
        ref = np.asarray(reference, dtype=np.float64)
        self.stacked = ref.ndim == 3
        refs = ref if self.stacked else ref[None]
        self.model_id = model_id
        self.artifact, self.adaptation = artifact, adaptation
        self.every = adaptation.every
        calibration = max(1, round(artifact.calibration_s * sfreq))
        self.potatoes = [OnlinePotato(r, channels, artifact.threshold, calibration, artifact.rate)
                         for r in refs] if artifact.enabled else []
        self.recenterings = [Recentering(r, adaptation.rate, adaptation.confidence)
                             for r in refs] if adaptation.enabled else []
        self.isqrt = np.stack([rec.isqrt for rec in self.recenterings] if self.recenterings
                              else [TangentSpace(r).isqrt for r in refs])  # (n_branches, n, n)
        self.position = 0  # output samples seen (block alignment)
        self.pending: list[tuple[np.ndarray, ...]] = []  # pieces of the current block

    @property
    def potato(self) -> OnlinePotato | None:
        """The first branch's potato (the only one of a one-branch model)."""
        return self.potatoes[0] if self.potatoes else None

    @property
    def recentering(self) -> Recentering | None:
        """The first branch's re-centring (the only one of a one-branch model)."""
        return self.recenterings[0] if self.recenterings else None

    def matches(self, model_id: str, artifact: ArtifactConfig, adaptation: AdaptationConfig) -> bool:
        return bool(model_id) and model_id == self.model_id \
            and artifact == self.artifact and adaptation == self.adaptation

    def predict(self, covs: np.ndarray, evaluator: ProbabilityModel
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Windows of one block (regularised, not flat), with the state at the block's start.

        ``covs`` (B, n, n), or (B, n_branches, n, n). Returns the classifier's probabilities
        (B, n_outputs; NaN where invalid or an artifact), the valid mask (all branches positive
        definite) and the artifact mask (valid windows only). The state learns from them at
        :meth:`commit`.
        """
        stack = covs if self.stacked else covs[:, None]
        parts = [project(self.isqrt[k], stack[:, k]) for k in range(stack.shape[1])]
        valid = np.logical_and.reduce([v for _, v, _ in parts])
        artifact = np.zeros(len(covs), dtype=bool)
        proba = np.full((len(covs), getattr(evaluator, "n_outputs", 2)), np.nan)
        if not valid.any():
            return proba, valid, artifact
        x = np.concatenate([t[valid] for t, _, _ in parts], axis=1)
        p = evaluator.predict_proba(x)
        cv = stack[valid]
        flags = [pot.flag(cv[:, k]) for k, pot in enumerate(self.potatoes)]
        art = np.logical_or.reduce([f for f, _ in flags]) if flags else np.zeros(len(cv), dtype=bool)
        logm = np.stack([lm[valid] for _, _, lm in parts], axis=1) if self.recenterings else None
        self.pending.append((cv, [ld for _, ld in flags], art, logm, p))
        proba[valid] = np.where(art[:, None], np.nan, p)  # abstentions carry no probabilities
        artifact[valid] = art
        return proba, valid, artifact

    def commit(self) -> None:
        """End of a block: each branch's potato and re-centring learn from its windows."""
        if not self.pending:
            return
        pieces, self.pending = self.pending, []
        cv = np.concatenate([c for c, *_ in pieces])
        artifact = np.concatenate([a for _, _, a, _, _ in pieces])
        proba = np.concatenate([p for *_, p in pieces])[:, :2]  # left/right (a rest stage's p_rest aside)
        for k, pot in enumerate(self.potatoes):
            pot.commit(cv[:, k], np.concatenate([ld[k] for _, ld, *_ in pieces]), artifact)
        if self.recenterings:
            logm = np.concatenate([lm for *_, lm, _ in pieces])
            accepted = self.recenterings[0].accept(proba, ~artifact)
            for k, rec in enumerate(self.recenterings):
                if rec.update(logm[:, k], proba, accepted) is not None:
                    self.isqrt[k] = rec.isqrt

    def advance(self, n: int) -> None:
        """``n`` more output samples, at most to the end of the current block; the state learns
        from the block's windows when it ends."""
        if not 0 <= n <= self.every - self.position % self.every:
            raise ValueError(f"{n} samples do not fit in the current block")
        self.position += n
        if self.position % self.every == 0:
            self.commit()

    def run(self, covs: np.ndarray, index: np.ndarray, evaluator: ProbabilityModel
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The batch path: a recording's complete windows at once (``covs`` regularised, not
        flat; ``index`` the output sample ending each, as ``batch_covariances`` gives), through
        the blocks the stream would have had. Returns what :meth:`predict` does, for all."""
        index = np.asarray(index, dtype=np.int64)
        if len(index) and (np.any(np.diff(index) <= 0) or index[0] < self.position):
            raise ValueError("index must increase and start at or after the samples already seen")
        out: list[tuple[np.ndarray, ...]] = []
        block = index // self.every
        bounds = np.flatnonzero(np.diff(block)) + 1
        for a, b in zip(np.r_[0, bounds], np.r_[bounds, len(index)], strict=True):
            if a == b:
                continue
            self.position = int(block[a] * self.every)  # the block's start
            p, v, art = self.predict(covs[a:b], evaluator)
            out.append((p, v, art))
            self.advance(self.every)
        width = getattr(evaluator, "n_outputs", 2)
        return (np.concatenate([p for p, _, _ in out]) if out else np.zeros((0, width)),
                np.concatenate([v for _, v, _ in out]) if out else np.zeros(0, dtype=bool),
                np.concatenate([a for _, _, a in out]) if out else np.zeros(0, dtype=bool))
