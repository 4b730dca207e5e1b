"""Model selection among a few whole pipelines, by nested contiguous-block CV in the training runs.

A :class:`Pipeline` is a complete, live-runnable configuration: channel set, the bands and
windows of its filter bank (one branch = one band x one window), the derivative, the
classifier. Its covariances come from the live path's own code
(:func:`daemon.offline.windows.all_windows` -> :func:`daemon.core.engine.batch_covariances`, a
filter bank's (K, branches, n, n) stacks included), its features from the engine's tangent
projection (:class:`daemon.core.features.filterbank.TangentBank`), its classifier from
:mod:`daemon.core.classifier`, scored through the live evaluator.

Scoring (:func:`cross_validate`): the outer folds hold out contiguous blocks of trials
(:func:`daemon.offline.windows.grouped_folds`); on each outer training side the tangent
reference is the Riemannian mean of the training windows only, and the classifier's C is
chosen by an inner grouped block CV on the same training side (nested: the held-out block
never chooses anything). Every pipeline is scored on the cue span of the held-out trials.

Selection (:func:`choose`): a paired one-standard-error rule. Pipelines are listed simplest
first; a richer one replaces the current choice only when its mean fold-wise gain over it is
more than one standard error of those gains, so it has to beat the simpler one by more than
the CV noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from daemon.config.engine import ClassifierConfig, EngineConfig
from daemon.core.classifier import fit_classifier, make_evaluator
from daemon.core.engine import features
from daemon.core.features import TangentSpace
from daemon.core.features.filterbank import TangentBank
from daemon.offline.fitting import training_reference
from daemon.offline.regions import CHANNEL_SETS, select
from daemon.offline.windows import (
    Progress,
    all_windows,
    fold_gain,
    grouped_folds,
    split_windows,
    trial_blocks,
    window_labels,
)

ClassifierKind = Literal["logreg", "svm"]

Band = tuple[float, float]
FILTER_BANK: tuple[Band, ...] = ((5.0, 8.0), (8.0, 12.0), (12.0, 16.0), (16.0, 24.0), (24.0, 32.0))


@dataclass(frozen=True)
class Pipeline:
    """One candidate: everything that is not a classifier hyper-parameter."""

    name: str
    channels: str  # key of daemon.offline.regions.CHANNEL_SETS
    bands: tuple[Band, ...]
    windows: tuple[int, ...] = (320,)
    classifier: ClassifierKind = "logreg"
    derivative: bool = True

    def __post_init__(self) -> None:
        if self.channels not in CHANNEL_SETS:
            raise ValueError(f"unknown channel set {self.channels!r}; one of {sorted(CHANNEL_SETS)}")
        if self.classifier not in ("logreg", "svm"):
            raise ValueError(f"classifier must be 'logreg' or 'svm', got {self.classifier!r}")
        if not self.bands or not self.windows:
            raise ValueError("a pipeline needs at least one band and one window")

    @property
    def n_branches(self) -> int:
        return len(self.bands) * len(self.windows)

    def engine(self, base: EngineConfig, C: float | None = None) -> EngineConfig:
        """``base`` running this pipeline (single branch: dsp.band / features.window)."""
        bank = len(self.bands) > 1
        ensemble = len(self.windows) > 1
        dsp = base.dsp.model_copy(update={
            "band": self.bands[0], "bank": self.bands if bank else (), "derivative": self.derivative,
        })
        feats = base.features.model_copy(update={
            "kind": "tangent", "window": self.windows[0], "ensemble": self.windows if ensemble else (),
        })
        clf = base.classifier.model_copy(update={"kind": self.classifier, **({"C": C} if C else {})})
        return EngineConfig.model_validate({
            **base.model_dump(), "dsp": dsp.model_dump(), "features": feats.model_dump(),
            "classifier": clf.model_dump(),
        })

    def describe(self) -> str:
        bands = ", ".join(f"{a:g}-{b:g}" for a, b in self.bands)
        wins = "/".join(f"{w / 160:g}" for w in self.windows)
        return f"{self.channels}, {bands} Hz, {wins} s, {self.classifier}{'' if self.derivative else ', no d/dt'}"


#: The shipped candidates, simplest first (the order is the tie-break of :func:`choose`).
DEFAULT_PIPELINES: tuple[Pipeline, ...] = (
    Pipeline("ts_8-30_logreg", "sensorimotor", ((8.0, 30.0),)),
    Pipeline("ts_8-30_svm", "sensorimotor", ((8.0, 30.0),), classifier="svm"),
    Pipeline("ts_8-30_logreg_1-2-3s", "sensorimotor", ((8.0, 30.0),), windows=(160, 320, 480)),
    Pipeline("fb5_logreg", "sensorimotor", FILTER_BANK),
)
DEFAULT_CS: tuple[float, ...] = (0.01, 0.1, 1.0, 10.0)


@dataclass(frozen=True)
class Scored:
    """Nested-CV result of one pipeline."""

    pipeline: Pipeline
    fold_scores: tuple[float, ...]
    fold_C: tuple[float, ...]

    @property
    def mean(self) -> float:
        return float(np.mean(self.fold_scores)) if self.fold_scores else 0.0

    @property
    def sem(self) -> float:
        k = len(self.fold_scores)
        return float(np.std(self.fold_scores, ddof=1) / np.sqrt(k)) if k > 1 else 0.0

    def row(self) -> dict:
        return {"name": self.pipeline.name, "pipeline": self.pipeline.describe(), "cv_accuracy": self.mean,
                "cv_sem": self.sem, "fold_scores": list(self.fold_scores), "fold_C": list(self.fold_C)}


@dataclass
class Selection:
    chosen: Scored
    scored: list[Scored] = field(default_factory=list)
    C: float = 1.0  # chosen by block CV on all training trials, for the final fit

    def table(self) -> list[dict]:
        return [{**s.row(), "chosen": s is self.chosen} for s in self.scored]


@dataclass
class Labelled:
    """Feature stacks of one pipeline on the training recordings, with both labellings."""

    covs: np.ndarray  # (K, n, n) or (K, branches, n, n)
    y: np.ndarray  # cue-span label (-1 outside a trial)
    groups: np.ndarray  # trial id (-1 outside)


def labelled_windows(recordings: Sequence, p: Pipeline, base: EngineConfig, stride: int) -> Labelled:
    recs = [select(r, CHANNEL_SETS[p.channels]) for r in recordings]
    w = all_windows(recs, p.engine(base), stride)
    y, g = window_labels(recs, w, 0.0, 0.0)
    return Labelled(w.covs, y, g)


def tangent_vectors(covs: np.ndarray, reference: np.ndarray) -> np.ndarray:
    tangent = TangentBank(reference) if covs.ndim == 4 else TangentSpace(reference)
    x, valid = features(covs, "tangent", tangent)
    if not valid.all():
        raise ValueError(f"{int((~valid).sum())} windows are not positive definite")
    return x


def calibration_groups(groups: np.ndarray, n_blocks: int = 4) -> np.ndarray:
    """Blocks of consecutive trials for the SVM's Platt calibration folds, as the final fit
    uses (:func:`daemon.offline.fitting.calibration_blocks`): single-trial folds can invert the sigmoid."""
    return trial_blocks(groups, n_blocks)


def _accuracy(p: Pipeline, base: EngineConfig, C: float, x: np.ndarray, y: np.ndarray, g: np.ndarray,
              xe: np.ndarray, ye: np.ndarray) -> float:
    cfg = ClassifierConfig.model_validate({**base.classifier.model_dump(), "kind": p.classifier, "C": C})
    trained = fit_classifier(cfg, x, y, calibration_groups(g))
    proba = make_evaluator(p.classifier, trained.params).predict_proba(xe)
    return float(np.mean(np.argmax(proba, axis=1) == ye))


def choose_C(p: Pipeline, base: EngineConfig, x: np.ndarray, y: np.ndarray, g: np.ndarray,
             Cs: Sequence[float], folds: int = 3) -> float:
    """C of the best mean accuracy over contiguous trial blocks (ties: the smaller C)."""
    splits = grouped_folds(y, g, folds)
    best, best_score = Cs[0], -1.0
    for C in Cs:
        s = np.mean([_accuracy(p, base, C, x[tr], y[tr], g[tr], x[te], y[te]) for tr, te in splits])
        if s > best_score + 1e-12:
            best, best_score = C, s
    return float(best)


def cross_validate(recordings: Sequence, p: Pipeline, base: EngineConfig, folds: int = 4, stride: int = 16,
                   Cs: Sequence[float] = DEFAULT_CS) -> Scored:
    """Nested contiguous-block CV of ``p`` on ``recordings`` (see the module docstring)."""
    lw = labelled_windows(recordings, p, base, stride)
    scored = np.flatnonzero(lw.y >= 0)
    outer = grouped_folds(lw.y[scored], lw.groups[scored], folds)
    scores, chosen = [], []
    for tr, ev in split_windows(lw.y, lw.groups, lw.groups, scored, outer):
        ref = training_reference(lw.covs[tr])
        x, xe = tangent_vectors(lw.covs[tr], ref), tangent_vectors(lw.covs[ev], ref)
        y, g = lw.y[tr], lw.groups[tr]
        C = choose_C(p, base, x, y, g, Cs) if len(Cs) > 1 else float(Cs[0])
        scores.append(_accuracy(p, base, C, x, y, g, xe, lw.y[ev]))
        chosen.append(C)
    return Scored(p, tuple(scores), tuple(chosen))


def paired_gain(richer: Scored, simpler: Scored) -> tuple[float, float]:
    """Mean and standard error of the fold-wise accuracy differences (same outer folds)."""
    return fold_gain(richer.fold_scores, simpler.fold_scores)


def choose(scored: Sequence[Scored]) -> Scored:
    """Paired one-standard-error rule over ``scored`` (simplest first).

    Starting from the simplest, a richer candidate replaces the current choice only when its
    mean fold-wise gain over it exceeds one standard error of those gains (both are scored on
    the same outer folds, so the block-to-block variation common to both cancels).
    """
    current = scored[0]
    for s in scored[1:]:
        if len(s.fold_scores) != len(current.fold_scores):
            raise ValueError("candidates must be scored on the same folds")
        gain, se = paired_gain(s, current)
        if gain - se > 0:
            current = s
    return current


def select_pipeline(recordings: Sequence, base: EngineConfig, pipelines: Sequence[Pipeline] = DEFAULT_PIPELINES,
                    folds: int = 4, stride: int = 16, Cs: Sequence[float] = DEFAULT_CS,
                    progress: Progress | None = None) -> Selection:
    """Score every pipeline by nested block CV on the training ``recordings`` and choose one.

    Only ``recordings`` are read: the test runs never take part in any choice.
    """
    out = []
    for i, p in enumerate(pipelines):
        out.append(cross_validate(recordings, p, base, folds, stride, Cs))
        if progress:
            progress(p.name, i + 1, len(pipelines) + 1)
    chosen = choose(out)
    # C for the final fit: block CV over all training trials.
    p = chosen.pipeline
    lw = labelled_windows(recordings, p, base, stride)
    m = lw.y >= 0
    x = tangent_vectors(lw.covs[m], training_reference(lw.covs[m]))
    C = choose_C(p, base, x, lw.y[m], lw.groups[m], Cs, folds) if len(Cs) > 1 else float(Cs[0])
    if progress:
        progress("final C", len(pipelines) + 1, len(pipelines) + 1)
    return Selection(chosen, out, C)


def held_out_accuracy(train: Sequence, test: Sequence, p: Pipeline, base: EngineConfig, stride: int = 16,
                      Cs: Sequence[float] = DEFAULT_CS) -> float:
    """Window-wise accuracy on ``test`` (cue span) of ``p`` fitted on ``train`` (C by block CV
    on ``train``), through the live evaluator. For reports only: it chooses nothing."""
    lw = labelled_windows(train, p, base, stride)
    m = lw.y >= 0
    ref = training_reference(lw.covs[m])
    x, y, g = tangent_vectors(lw.covs[m], ref), lw.y[m], lw.groups[m]
    C = choose_C(p, base, x, y, g, Cs, 4) if len(Cs) > 1 else float(Cs[0])
    trained = fit_classifier(p.engine(base, C=C).classifier, x, y, calibration_groups(g))
    te = labelled_windows(test, p, base, stride)
    k = te.y >= 0
    proba = make_evaluator(p.classifier, trained.params).predict_proba(tangent_vectors(te.covs[k], ref))
    return float(np.mean(np.argmax(proba, axis=1) == te.y[k]))
