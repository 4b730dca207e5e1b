"""Baselines of the comparison: TS+SVM with the MOABB grid, CSP+LDA, MDM (pyriemann/sklearn).

They are fitted on covariances from the engine's batch path (so the band-pass and windowing are
intentd's), labelled on the cue span, and scored window-wise on held-out recordings.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pyriemann.classification import MDM
from pyriemann.spatialfilters import CSP
from pyriemann.tangentspace import TangentSpace
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
from sklearn.model_selection import GridSearchCV, GroupKFold
from sklearn.pipeline import make_pipeline
from sklearn.svm import SVC

from daemon.config import parse_config
from daemon.offline.windows import all_windows, grouped_folds, window_labels, with_dsp

NAMES = ("ts_svm_moabb", "csp_lda", "mdm")


def baseline_windows(recordings: Sequence, stride: int = 8, band=(8.0, 30.0), window: int = 320):
    """Labelled covariances (cue span), 8-30 Hz, no derivative, every ``stride``-th window."""
    base = parse_config({"engine": {"dsp": {"derivative": False}}}, {}).engine
    w = all_windows(recordings, with_dsp(base, window, band), stride)
    y, g = window_labels(recordings, w, 0.0, 0.0)
    keep = y >= 0
    return w.covs[keep], y[keep], g[keep]


def make(name: str):
    if name == "ts_svm_moabb":
        # The tangent-space reference is label-free: fitted once on the training covariances
        # instead of once per CV fit (19 Riemannian means of 64 x 64 matrices otherwise).
        return make_pipeline(
            TangentSpace(metric="riemann"),
            GridSearchCV(SVC(), {"C": [0.5, 1.0, 1.5], "kernel": ["linear", "rbf"]},
                         cv=GroupKFold(n_splits=3)),
        )
    if name == "csp_lda":
        return make_pipeline(CSP(nfilter=6, log=True), LinearDiscriminantAnalysis())
    if name == "mdm":
        return MDM(metric="riemann")
    raise ValueError(f"unknown baseline {name!r}")


def evaluate_baselines(train: Sequence, test: Sequence, stride: int = 8) -> dict[str, float]:
    """Window-wise accuracy on ``test`` (cue span) of each baseline fitted on ``train``."""
    xc, y, g = baseline_windows(train, stride)
    tc, ty, _ = baseline_windows(test, stride)
    out = {}
    for name in NAMES:
        m = make(name)
        if name == "ts_svm_moabb":
            m.fit(xc, y, gridsearchcv__groups=g)
        else:
            m.fit(xc, y)
        out[name] = float(np.mean(m.predict(tc) == ty))
    return out


def cross_validate_baselines(recordings: Sequence, folds: int = 4, stride: int = 16) -> dict[str, list[float]]:
    """Per-fold accuracy of each baseline under the training search's contiguous-block folds
    (:func:`daemon.offline.windows.grouped_folds`) on ``recordings`` (cue span)."""
    xc, y, g = baseline_windows(recordings, stride)
    out: dict[str, list[float]] = {name: [] for name in NAMES}
    for tr, te in grouped_folds(y, g, folds):
        for name in NAMES:
            m = make(name)
            if name == "ts_svm_moabb":
                m.fit(xc[tr], y[tr], gridsearchcv__groups=g[tr])
            else:
                m.fit(xc[tr], y[tr])
            out[name].append(float(np.mean(m.predict(xc[te]) == y[te])))
    return out
