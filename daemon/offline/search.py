"""Hyper-parameter search: window x band x label shift x C x gamma, cross-validated by trial.

Covariances are computed once per (window, band) with the live path's own code
(:func:`daemon.core.engine.batch_covariances`), projected once to the tangent space at their
Riemannian mean (label-free), and the SVM grid (C x gamma) runs on precomputed RBF kernels of
the resulting vectors. Folds hold out whole trials, so overlapping windows of one trial are never on both sides of a split
(:func:`grouped_folds`): contiguous blocks of trials.

Every candidate is scored on the same target: the windows of the held-out trials whose newest
sample lies in the *score* span (by default the cue span, onset to end), whatever span the
candidate was trained on. So label shifts compete fairly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pyriemann.geometry.mean import mean_riemann
from sklearn.svm import SVC
from threadpoolctl import threadpool_limits

from daemon.config.engine import EngineConfig
from daemon.core.engine import features
from daemon.core.features import TangentSpace
from daemon.datasets import Recording
from daemon.offline.regions import CHANNEL_SETS, select
from daemon.offline.windows import (
    Progress,
    all_windows,
    grouped_folds,
    split_windows,
    sq_dists,
    window_labels,
    with_dsp,
)


@dataclass(frozen=True)
class SearchSpace:
    """The grid. ``gammas`` are multiples of 1 / (n_features * var(X)) (scikit-learn's 'scale');
    ``study_point`` adds the study's absolute (C=0.1, gamma=0.5) as a candidate."""

    channel_sets: tuple[str, ...] = ("sensorimotor", "regions")
    windows: tuple[int, ...] = (320, 480)
    bands: tuple[tuple[float, float], ...] = ((5.0, 15.0), (8.0, 30.0))
    shifts: tuple[float, ...] = (0.0, 0.5, 1.0)
    Cs: tuple[float, ...] = (0.1, 1.0, 10.0)
    gammas: tuple[float, ...] = (0.1, 0.3, 1.0)
    study_point: bool = True
    folds: int = 4
    stride: int = 16
    seed: int = 0


@dataclass(frozen=True)
class Candidate:
    channels: str  # name in daemon.offline.regions.CHANNEL_SETS
    window: int
    band: tuple[float, float]
    shift: float
    C: float
    gamma: float  # absolute RBF gamma
    gamma_label: str  # "0.3 x scale" or "study 0.5"
    score: float  # mean grouped-CV accuracy on the score span
    fold_scores: tuple[float, ...]


@dataclass
class SearchResult:
    best: Candidate
    candidates: list[Candidate] = field(default_factory=list)

    def engine(self, base: EngineConfig) -> EngineConfig:
        """``base`` with the best window, band, C and gamma."""
        b = self.best
        return base.model_copy(
            update={
                "dsp": base.dsp.model_copy(update={"band": b.band}),
                "features": base.features.model_copy(update={"window": b.window}),
                "classifier": base.classifier.model_copy(update={"C": b.C, "gamma": b.gamma}),
            }
        )

    def table(self) -> list[dict]:
        return [
            {"channels": c.channels, "window": c.window, "band": list(c.band), "shift_s": c.shift, "C": c.C,
             "gamma": c.gamma, "gamma_label": c.gamma_label, "cv_accuracy": c.score}
            for c in sorted(self.candidates, key=lambda c: -c.score)
        ]


def search(
    recordings: Sequence[Recording],
    base: EngineConfig,
    space: SearchSpace | None = None,
    score_span: tuple[float, float] = (0.0, 0.0),
    progress: Progress | None = None,
) -> SearchResult:
    """Grouped-CV grid search on cue-labelled recordings.

    Parameters
    ----------
    recordings : sequence of Recording
        Training recordings (same channels), with left/right events.
    base : EngineConfig
        Everything not searched (order, derivative, regularisation, decision stage).
    space : SearchSpace
        The grid (defaults: :class:`SearchSpace`).
    score_span : (pre_s, post_s)
        Span (relative to each cue) of the windows every candidate is scored on.
    progress : callable, optional
        ``progress(what, done, total)`` after each (window, band).

    Returns
    -------
    SearchResult
    """
    space = space or SearchSpace()
    blocks = [(c, w, b) for c in space.channel_sets for w in space.windows for b in space.bands]
    out: list[Candidate] = []
    with threadpool_limits(1):
        for i, (chans, win, band) in enumerate(blocks):
            eng = with_dsp(base, win, band)
            recs = [select(r, CHANNEL_SETS[chans]) for r in recordings]
            w = all_windows(recs, eng, space.stride)
            ys, gs = window_labels(recs, w, score_span[0], score_span[1])
            trained = {s: window_labels(recs, w, -s, s) for s in space.shifts}
            use = (ys >= 0) | np.any([t[0] >= 0 for t in trained.values()], axis=0)
            reference = mean_riemann(w.covs[use])
            x, valid = features(w.covs, "tangent", TangentSpace(reference))
            if not valid.all():
                raise ValueError(f"{int((~valid).sum())} windows are not positive definite")
            # Folds over trials of the score span; every shift trains on the same training trials.
            scored = np.flatnonzero(ys >= 0)
            folds = grouped_folds(ys[scored], gs[scored], space.folds, space.seed)
            for shift in space.shifts:
                yt, gt = trained[shift]
                out += _svm_grid(x, yt, gt, ys, gs, scored, folds, chans, win, band, shift, space)
            if progress:
                progress(f"{chans} window {win} band {band[0]:g}-{band[1]:g}", i + 1, len(blocks))
    best = max(out, key=lambda c: c.score)
    return SearchResult(best, out)


def _svm_grid(
    x: np.ndarray, yt: np.ndarray, gt: np.ndarray, ys: np.ndarray, gs: np.ndarray,
    scored: np.ndarray, folds: list, chans: str, win: int, band: tuple[float, float], shift: float,
    space: SearchSpace,
) -> list[Candidate]:
    labelled = yt >= 0
    scale = 1.0 / (x.shape[1] * x[labelled].var())
    gammas = [(g * scale, f"{g:g} x scale") for g in space.gammas]
    points = [(c, g, lab) for c in space.Cs for g, lab in gammas]
    if space.study_point:
        points.append((0.1, 0.5, "study 0.5"))
    scores: dict[tuple[float, float, str], list[float]] = {p: [] for p in points}
    for tr, ev in split_windows(yt, gt, gs, scored, folds):
        d_tr, d_ev = sq_dists(x[tr], x[tr]), sq_dists(x[ev], x[tr])
        for gamma in {p[1] for p in points}:
            k_tr, k_ev = np.exp(-gamma * d_tr), np.exp(-gamma * d_ev)
            for p in points:
                if p[1] != gamma:
                    continue
                clf = SVC(kernel="precomputed", C=p[0]).fit(k_tr, yt[tr])
                scores[p].append(float(np.mean(clf.predict(k_ev) == ys[ev])))
    return [
        Candidate(chans, win, tuple(band), shift, float(c), float(g), lab, float(np.mean(s)) if s else 0.0, tuple(s))
        for (c, g, lab), s in scores.items()
    ]
