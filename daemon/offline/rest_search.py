"""How the rest stage learns, chosen by cross-validation: its structure (three classes or two
stages, :func:`compare_rest_structures`), its own band (:func:`choose_rest_band`) and the windows
and features it learns from, chosen with the decision levels (:func:`choose_rest_stage`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pyriemann.geometry.mean import mean_riemann
from sklearn.metrics import balanced_accuracy_score, roc_auc_score
from sklearn.svm import SVC

from daemon.config.engine import EngineConfig
from daemon.core.classifier.staged import rest_classifier
from daemon.core.engine import features
from daemon.core.features import TangentSpace
from daemon.offline.decision_search import (
    DecisionSearch,
    PolicyGrid,
    out_of_folds,
    policy_rank,
    search_decision,
)
from daemon.offline.labelling import RestWindows
from daemon.offline.prior import Prior
from daemon.offline.windows import (
    RestStageCandidate,
    fold_gain,
    labelled_windows,
    sq_dists,
    trial_blocks,
    with_dsp,
)


def rest_stage_candidates(engine: EngineConfig) -> tuple[RestStageCandidate, ...]:
    """The default candidates, simplest first: every labelled window, then whole windows, of the
    left/right features; then whole windows of a branch one second shorter than the left/right
    window (when that leaves at least 1 s), whose rest stage sees a movement's onset a second earlier."""
    out = [RestStageCandidate(RestWindows.LABELLED), RestStageCandidate(RestWindows.WHOLE)]
    second = int(round(engine.dsp.sfreq))
    if len(engine.branches) == 1 and engine.dsp.rest_band is None and engine.features.window - second >= second:
        out.append(RestStageCandidate(RestWindows.WHOLE, engine.features.window - second))
    return tuple(out)


def choose_rest_stage(recordings: Sequence, engine: EngineConfig, shift: float, grid: PolicyGrid | None = None,
                      cue_offset_s: float = 0.0, prior: Prior | None = None,
                      candidates: Sequence[RestStageCandidate] | None = None,
                      ) -> tuple[DecisionSearch, RestStageCandidate, list[dict]]:
    """:func:`search_decision` for each way the rest stage may learn (:class:`RestStageCandidate`,
    default :func:`rest_stage_candidates`); the one whose best policy ranks highest
    (:func:`policy_rank`) wins, ties to the earlier (simpler) candidate.

    Candidates of one rest branch share each fold's reference and left/right fit
    (:func:`out_of_folds`). The left/right stage is the same for all of them, so the cued choice
    is the same; what is compared is the self-paced operating point. Returns the winning search,
    the winning candidate, and per candidate its best CV point.
    """
    grid = grid or PolicyGrid()
    candidates = tuple(candidates or rest_stage_candidates(engine))
    found: dict[RestStageCandidate, DecisionSearch] = {}
    for rw in dict.fromkeys(c.rest_window for c in candidates if c.rest_window is not None) or [None]:
        group = [c for c in candidates if c.rest_window in (None, rw)]
        oofs = out_of_folds(recordings, engine, shift, grid.folds, grid.stride, grid.settle_s, prior=prior,
                            candidates=[c for c in group if c not in found])
        for c, oof in oofs.items():
            found[c] = search_decision(recordings, c.engine(engine), shift, grid, oof, cue_offset_s, prior)
    if not found:
        raise ValueError("no way of fitting the rest stage leaves rest and intention windows in every fold")
    best = max(found, key=lambda c: policy_rank(found[c].best, grid.max_false_per_min))
    table = [{**c.describe(engine.dsp.sfreq), "chosen": c == best,
              **({"cv_directive_accuracy": found[c].best.directive_accuracy,
                  "cv_false_directives_per_min": found[c].best.false_per_min} if c in found
                 else {"skipped": "a fold has no rest or no intention windows of this kind"})} for c in candidates]
    return found[best], best, table


def compare_rest_structures(recordings: Sequence, engine: EngineConfig, shift: float, folds: int = 4,
                            stride: int = 16, settle_s: float = 2.0) -> dict[str, float]:
    """Grouped-CV balanced accuracy (left / right / rest) of a 3-class SVM and of two stages
    (rest-vs-intention, then left/right) on the same tangent vectors, C and gamma.

    Folds hold out blocks of consecutive trials and rest periods (:func:`trial_blocks`);
    predictions are the SVMs' own (no calibration), so both structures are compared as classifiers.
    """
    w, y, g = labelled_windows(recordings, engine, stride, shift, settle_s)
    keep = y >= 0
    covs, y, g = w.covs[keep], y[keep], g[keep]
    x, _ = features(covs, "tangent", TangentSpace(mean_riemann(covs)))
    gamma = engine.classifier.gamma
    gamma = 1.0 / (x.shape[1] * x.var()) if gamma == "scale" else float(gamma)
    c = engine.classifier.C
    blocks = trial_blocks(g, folds)
    pred3, pred2, truth = [], [], []
    for b in range(folds):
        tr, te = np.flatnonzero(blocks != b), np.flatnonzero(blocks == b)
        if len(te) == 0 or len(np.unique(y[tr])) < 3:
            continue
        k_tr, k_te = np.exp(-gamma * sq_dists(x[tr], x[tr])), np.exp(-gamma * sq_dists(x[te], x[tr]))
        pred3.append(SVC(kernel="precomputed", C=c).fit(k_tr, y[tr]).predict(k_te))
        rest = SVC(kernel="precomputed", C=c).fit(k_tr, (y[tr] == 2).astype(int)).predict(k_te)
        it = np.flatnonzero(y[tr] < 2)
        lr = SVC(kernel="precomputed", C=c).fit(k_tr[np.ix_(it, it)], y[tr][it]).predict(k_te[:, it])
        pred2.append(np.where(rest == 1, 2, lr))
        truth.append(y[te])
    t = np.concatenate(truth)
    return {"three_class": float(balanced_accuracy_score(t, np.concatenate(pred3))),
            "two_stage": float(balanced_accuracy_score(t, np.concatenate(pred2)))}


REST_BANDS: tuple[tuple[float, float] | None, ...] = (None, (8.0, 30.0), (4.0, 40.0))  # intentd train --rest-bands 8-30,4-40


@dataclass
class RestBandChoice:
    """The rest stage's band chosen by :func:`choose_rest_band` and each candidate's fold AUCs."""

    band: tuple[float, float] | None  # None: the left/right classifier's features
    fold_auc: dict[tuple[float, float] | None, tuple[float, ...]]

    def table(self) -> list[dict]:
        return [{"rest_band": None if b is None else list(b), "cv_auc": float(np.mean(a)) if a else None,
                 "fold_auc": list(a)} for b, a in self.fold_auc.items()]


def choose_rest_band(recordings: Sequence, engine: EngineConfig, shift: float,
                     bands: Sequence[tuple[float, float] | None] = REST_BANDS, folds: int = 4, stride: int = 16,
                     settle_s: float = 2.0) -> RestBandChoice:
    """The rest stage's own band, by grouped CV of rest-vs-intention detection.

    Each candidate (``None``: the left/right classifier's band, as a model without
    ``dsp.rest_band``) is scored by the area under the ROC curve of the held-out decision values of
    the rest stage's classifier (:func:`daemon.core.classifier.staged.rest_classifier`) on
    clean rest against intention windows, over folds of blocks of consecutive trials and rest
    periods, the tangent reference fitted on the training side. A band replaces the simpler
    choice (candidates in order, ``None`` first) only when its mean fold-wise gain exceeds one
    standard error of those gains.
    """
    fold_auc: dict = {}
    for band in bands:
        own = engine if band is None else with_dsp(engine, engine.features.window, band)
        cfg = rest_classifier(engine.model_copy(update={"dsp": engine.dsp.model_copy(update={"rest_band": band})}))
        w, y, g = labelled_windows(recordings, own, stride, shift, settle_s)
        keep = y >= 0
        covs, y, g = w.covs[keep], y[keep], g[keep]
        blocks = trial_blocks(g, folds)
        scores = []
        for b in range(folds):
            tr, te = blocks != b, blocks == b
            if not (te.any() and len(np.unique(y[te] == 2)) == 2 and len(np.unique(y[tr] == 2)) == 2):
                continue
            x, _ = features(covs, "tangent", TangentSpace(mean_riemann(covs[tr])))
            svc = SVC(kernel="rbf", C=cfg.C, gamma=cfg.gamma).fit(x[tr], (y[tr] == 2).astype(int))
            scores.append(float(roc_auc_score(y[te] == 2, svc.decision_function(x[te]))))
        fold_auc[band] = tuple(scores)
    chosen = bands[0]
    for band in bands[1:]:
        a, c = fold_auc[band], fold_auc[chosen]
        if len(a) != len(c) or len(a) < 2:
            continue
        gain, se = fold_gain(a, c)
        if gain - se > 0:
            chosen = band
    return RestBandChoice(chosen, fold_auc)
