"""Logistic regression (L2) and its live evaluator."""

from __future__ import annotations

import numpy as np

from daemon.core.classifier.base import Trained, expit, two_columns


def fit_logreg(x: np.ndarray, y: np.ndarray, c: float, seed: int, sample_weight: np.ndarray | None = None) -> Trained:
    from sklearn.linear_model import LogisticRegression

    est = LogisticRegression(C=c, max_iter=2000, random_state=seed).fit(x, y, sample_weight=sample_weight)
    params = {"coef": est.coef_[0].astype(np.float64), "intercept": est.intercept_.astype(np.float64)}
    return Trained(est, params)


class LogRegEvaluator:
    input_kind = "vector"

    def __init__(self, params: dict[str, np.ndarray], fast: bool = False) -> None:
        self.coef = np.asarray(params["coef"], dtype=np.float64)
        self.intercept = float(params["intercept"][0])

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        return two_columns(expit(np.asarray(x, dtype=np.float64) @ self.coef + self.intercept))
