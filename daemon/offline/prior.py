"""A cross-subject prior: other subjects' labelled windows, re-centred, pooled with the new subject's.

Each source subject's covariances are projected to the tangent space at *their own* Riemannian
mean (the mean of their labelled left/right windows), the new subject's at theirs, as the live
path does with the model's reference. Re-centring puts every subject's mean at the origin of
one tangent space, so the left/right directions that the subjects share line up and their
windows can be pooled with the new subject's to fit the left/right classifier. The live path is
unchanged: the model still holds one reference (the new subject's) and one classifier.

How much the prior weighs is chosen by cross-validation inside the training runs
(:func:`choose_prior`): the new subject's windows get a total mass ``weight`` against the
prior's 1, and "no prior" is always a candidate. The folds leave one training *run* out: the
model always runs live on a later run than it was calibrated on, and a prior earns its place by
helping across runs (sessions), which folds of trials inside a run do not measure.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from sklearn.svm import SVC

from daemon.config.engine import EngineConfig
from daemon.core.engine import features
from daemon.core.features import TangentSpace
from daemon.datasets import DatasetError, eegmmidb_subjects, load_eegmmidb
from daemon.offline.fitting import training_reference
from daemon.offline.inputs import eprint
from daemon.offline.regions import select
from daemon.offline.windows import all_windows, window_labels

#: Relative masses of the new subject's windows against the prior's (1) that :func:`choose_prior` tries.
PRIOR_WEIGHTS: tuple[float, ...] = (1.0, 3.0)
PRIOR_CS: tuple[float, ...] = (0.1, 1.0, 10.0)
PRIOR_STRIDE = 64  # every 64th window of a source run: ~300 left/right windows per subject
#: Left/right windows of the whole prior at most, shared evenly by its subjects: past ten subjects
#: each gives fewer, so the pooled SVM's size (and the prior's share of the training time) stays
#: the same however many subjects there are.
PRIOR_WINDOWS = 3000
MAX_PRIOR_SUBJECTS = 32  # bounds the time that reading a large data folder costs (~1 s a subject)


class PriorError(ValueError):
    """A prior that cannot serve this training (missing channels or classes, or the subject itself)."""


@dataclass(frozen=True)
class Prior:
    """Re-centred tangent vectors of source subjects with their left/right labels.

    Parameters
    ----------
    x : ndarray, shape (K, d)
        Tangent vectors, each at its own subject's reference.
    y : ndarray, shape (K,)
        0 left, 1 right.
    source : ndarray, shape (K,)
        Index into ``subjects`` of each row.
    subjects : tuple of str
        Names of the source subjects (provenance).
    weight : float
        Total mass of the new subject's windows relative to the prior's (1).
    """

    x: np.ndarray
    y: np.ndarray
    source: np.ndarray
    subjects: tuple[str, ...]
    weight: float = 1.0

    def __post_init__(self) -> None:
        if not (len(self.x) == len(self.y) == len(self.source)) or self.x.ndim != 2:
            raise ValueError("a prior needs (K, d) vectors with K labels and K source indices")
        if not self.weight > 0:
            raise ValueError(f"the prior's weight must be > 0, got {self.weight}")

    def with_weight(self, weight: float) -> Prior:
        return Prior(self.x, self.y, self.source, self.subjects, float(weight))

    def pooled(self, x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, ...]:
        """The new subject's ``x, y, groups`` with the prior's rows appended, and sample weights.

        The new subject's rows weigh ``weight`` in total, the prior's 1, normalised to a mean
        weight of 1 (so C keeps its meaning). Each source subject becomes one group after the
        new subject's (for the SVM's calibration folds).
        """
        if x.shape[1] != self.x.shape[1]:
            raise ValueError(f"the prior has {self.x.shape[1]} features, the new subject's windows {x.shape[1]}")
        w = np.r_[np.full(len(x), self.weight / len(x)), np.full(len(self.x), 1.0 / len(self.x))]
        w *= len(w) / w.sum()
        first = int(groups.max(initial=-1)) + 1
        return (np.concatenate([x, self.x]), np.concatenate([y, self.y]),
                np.concatenate([groups, first + self.source]), w)

    def describe(self) -> dict:
        return {"subjects": list(self.subjects), "weight": self.weight, "n_windows": int(len(self.y))}


def prior_vectors(sources: Sequence[Sequence], names: Sequence[str], engine: EngineConfig,
                  channels: Sequence[str], shift: float = 0.0, stride: int = PRIOR_STRIDE,
                  budget: int = PRIOR_WINDOWS) -> Prior:
    """The prior of ``sources`` (one sequence of recordings per subject) for one feature setting.

    ``channels`` are the new subject's channels in the model's order (each source must have them);
    ``engine`` gives band, window and derivative; ``shift`` the label span (as the model's).
    Each subject gives its left/right windows (every ``stride``-th sample), at most
    ``budget // len(sources)`` of them (evenly spaced in time), re-centred at their Riemannian mean.
    Only single-branch tangent features are supported.
    """
    if len(engine.branches) > 1:
        raise ValueError("a cross-subject prior needs single-branch features (no filter bank)")
    xs, ys, src = [], [], []
    for k, recs in enumerate(sources):
        missing = sorted(set(channels) - set(recs[0].channels))
        if missing:
            raise PriorError(f"prior subject {names[k]} lacks the channels {missing}")
        recs = [select(r, list(channels)) for r in recs]
        w = all_windows(recs, engine, stride)
        y, _ = window_labels(recs, w, -shift, shift)
        m = y >= 0
        if not {0, 1} <= set(np.unique(y[m]).tolist()):
            raise PriorError(f"prior subject {names[k]} has no left and right windows")
        keep = np.flatnonzero(m)
        keep = keep[np.unique(np.linspace(0, len(keep) - 1, min(len(keep), max(1, budget // len(sources))))
                              .round().astype(np.int64))]
        x, valid = features(w.covs[keep], "tangent", TangentSpace(training_reference(w.covs[keep])))
        xs.append(x[valid])
        ys.append(y[keep][valid])
        src.append(np.full(int(valid.sum()), k))
    return Prior(np.concatenate(xs), np.concatenate(ys), np.concatenate(src), tuple(names))


def eegmmidb_sources(data_path, runs: Sequence[int], exclude: int | None = None,
                     subjects: Sequence[int] | None = None, limit: int = MAX_PRIOR_SUBJECTS,
                     skipped: Callable[[str, Exception], None] | None = None) -> dict[str, list]:
    """EEGMMIDB prior subjects' ``runs`` under ``data_path``, by name (``"S002"``).

    ``subjects`` None: every subject with all ``runs`` there except ``exclude``, at most
    ``limit``, lowest numbers first; one whose files cannot be read is left out and given to
    ``skipped(name, error)`` (default: said on stderr; the next subject takes its place), since
    a prior is optional. A
    listed subject must load (its error is raised), and one equal to ``exclude`` is refused:
    the subject being trained is never its own prior.
    """
    if subjects is not None:
        if exclude in subjects:
            raise PriorError(f"the prior subjects must not contain the subject being trained ({exclude})")
        return {f"S{s:03d}": load_eegmmidb(s, runs, data_path) for s in subjects}
    out: dict[str, list] = {}
    for s in (s for s in eegmmidb_subjects(data_path, runs) if s != exclude):
        if len(out) == limit:
            break
        try:
            out[f"S{s:03d}"] = load_eegmmidb(s, runs, data_path)
        except DatasetError as exc:
            (skipped or _say_left_out)(f"S{s:03d}", exc)
    return out


def _say_left_out(name: str, exc: Exception) -> None:
    eprint(f"prior: {name} left out: {exc}")


@dataclass
class PriorChoice:
    """Leave-one-run-out CV of the prior's weight (None: no prior) and C at a fixed gamma."""

    weight: float | None
    C: float
    scores: dict[tuple[float | None, float], list[float]] = field(default_factory=dict)

    def table(self) -> list[dict]:
        return [{"weight": w, "C": c, "cv_accuracy": float(np.mean(s)), "fold_scores": s,
                 "chosen": (w, c) == (self.weight, self.C)} for (w, c), s in self.scores.items()]


def choose_prior(recordings: Sequence, engine: EngineConfig, shift: float, prior: Prior,
                 weights: Sequence[float] = PRIOR_WEIGHTS, Cs: Sequence[float] = PRIOR_CS,
                 stride: int = 16) -> PriorChoice:
    """Leave-one-run-out CV inside the training ``recordings`` (at least two runs).

    Each fold fits on the other runs' windows (labels shifted by ``shift``), re-centred at their
    Riemannian mean, with and without the prior, and scores the held-out run's cue-span windows
    projected at that same reference, as live. The RBF gamma is the model's
    (``engine.classifier.gamma``). The best mean accuracy wins; "no prior" wins ties.
    """
    if len(recordings) < 2:
        raise ValueError("leave-one-run-out CV needs at least two training runs")
    runs = range(len(recordings))
    folds = [([j for j in runs if j != k], k) for k in runs]
    scores = prior_scores(recordings, engine, shift, prior, folds, weights, Cs, stride)
    best = max(scores, key=lambda p: (np.mean(scores[p]) if scores[p] else -1.0, p[0] is None))
    return PriorChoice(best[0], float(best[1]), scores)


def prior_scores(recordings: Sequence, engine: EngineConfig, shift: float, prior: Prior,
                 folds: Sequence[tuple[Sequence[int], int]], weights: Sequence[float] = PRIOR_WEIGHTS,
                 Cs: Sequence[float] = PRIOR_CS, stride: int = 16) -> dict[tuple[float | None, float], list[float]]:
    """Window accuracy of each (prior weight or None, C) on each fold.

    A fold ``(fit, held_out)`` fits on the recordings indexed by ``fit`` and scores the cue-span
    windows of recording ``held_out`` (see :func:`choose_prior`). A fold without windows of
    both classes to fit, or none to score, adds no score.
    """
    gamma = engine.classifier.gamma
    w = all_windows(recordings, engine, stride)
    yt, _ = window_labels(recordings, w, -shift, shift)
    ys, _ = window_labels(recordings, w, 0.0, 0.0)
    points: list[tuple[float | None, float]] = [(None, c) for c in Cs] + [(wt, c) for wt in weights for c in Cs]
    scores: dict[tuple[float | None, float], list[float]] = {p: [] for p in points}
    for fit_runs, k in folds:
        tr = np.flatnonzero(np.isin(w.recording, list(fit_runs)) & (yt >= 0))
        ev = np.flatnonzero((w.recording == k) & (ys >= 0))
        if len(ev) == 0 or len(np.unique(yt[tr])) < 2:
            continue
        tangent = TangentSpace(training_reference(w.covs[tr]))
        x, _ = features(w.covs[tr], "tangent", tangent)
        xe, _ = features(w.covs[ev], "tangent", tangent)
        for wt, c in points:
            if wt is None:
                fit = SVC(kernel="rbf", C=c, gamma=gamma).fit(x, yt[tr])
            else:
                xp, yp, _, sw = prior.with_weight(wt).pooled(x, yt[tr], np.zeros(len(tr), np.int64))
                fit = SVC(kernel="rbf", C=c, gamma=gamma).fit(xp, yp, sample_weight=sw)
            scores[(wt, c)].append(float(np.mean(fit.predict(xe) == ys[ev])))
    return scores
