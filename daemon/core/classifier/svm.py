"""RBF-SVM with sigmoid (Platt) calibration, and its live evaluator.

Calibration: ``CalibratedClassifierCV(SVC, method="sigmoid", ensemble=False)`` with trial-grouped
folds: one SVC fitted on all data plus one sigmoid fitted on out-of-fold decision values. This
avoids ``SVC(probability=True)`` (deprecated in scikit-learn 1.9) and keeps one SVM to evaluate.
"""

from __future__ import annotations

import numpy as np

from daemon.core.classifier.base import Trained, expit, two_columns


def fit_svm(
    x: np.ndarray, y: np.ndarray, groups: np.ndarray, c: float, gamma: float | str, folds: int, seed: int,
    sample_weight: np.ndarray | None = None,
) -> Trained:
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.model_selection import StratifiedGroupKFold
    from sklearn.svm import SVC

    splits = list(StratifiedGroupKFold(n_splits=folds, shuffle=True, random_state=seed).split(x, y, groups))
    est = CalibratedClassifierCV(
        SVC(kernel="rbf", C=c, gamma=gamma), method="sigmoid", cv=splits, ensemble=False
    )
    est.fit(x, y, sample_weight=sample_weight)  # weights reach the SVC (C_i = C w_i) and the sigmoid
    cal = est.calibrated_classifiers_[0]
    svc: SVC = cal.estimator
    sig = cal.calibrators[0]
    params = {
        "support_vectors": np.ascontiguousarray(svc.support_vectors_, dtype=np.float64),
        "dual_coef": np.ascontiguousarray(svc.dual_coef_[0], dtype=np.float64),
        "intercept": np.array([svc.intercept_[0]], dtype=np.float64),
        "gamma": np.array([svc._gamma], dtype=np.float64),
        "platt": np.array([sig.a_, sig.b_], dtype=np.float64),
    }
    return Trained(est, params)


class SvmEvaluator:
    """f(x) = sum_i a_i exp(-gamma |x - s_i|^2) + b;  p_right = expit(-(A f + B)).

    The kernel uses |x|^2 + |s|^2 - 2 x.s so a chunk of B samples costs one (B x d) @ (d x n_sv)
    product. ``fast=True`` does that product in float32 (error bound in docs/performance.md).
    """

    input_kind = "vector"

    def __init__(self, params: dict[str, np.ndarray], fast: bool = False) -> None:
        self.sv = np.asarray(params["support_vectors"], dtype=np.float64)
        self.coef = np.asarray(params["dual_coef"], dtype=np.float64)
        self.intercept = float(params["intercept"][0])
        self.gamma = float(params["gamma"][0])
        self.a, self.b = (float(v) for v in params["platt"])
        self.sv_sq = np.einsum("ij,ij->i", self.sv, self.sv)
        self.fast = fast
        self.sv_t = np.ascontiguousarray(self.sv.T, dtype=np.float32 if fast else np.float64)

    @property
    def n_support(self) -> int:
        return int(self.sv.shape[0])

    def decision_function(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if self.fast:
            cross = (x.astype(np.float32) @ self.sv_t).astype(np.float64)
        else:
            cross = x @ self.sv_t
        d2 = np.einsum("ij,ij->i", x, x)[:, None] + self.sv_sq[None, :] - 2.0 * cross
        np.maximum(d2, 0.0, out=d2)
        return np.exp(-self.gamma * d2) @ self.coef + self.intercept

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        f = self.decision_function(x)
        return two_columns(expit(-(self.a * f + self.b)))
