"""One-hidden-layer perceptron (ReLU) and its live evaluator."""

from __future__ import annotations

import numpy as np

from daemon.core.classifier.base import Trained, expit, two_columns


def fit_mlp(x: np.ndarray, y: np.ndarray, hidden: int, seed: int) -> Trained:
    from sklearn.neural_network import MLPClassifier

    est = MLPClassifier(
        hidden_layer_sizes=(hidden,), activation="relu", alpha=1e-3, max_iter=500,
        early_stopping=True, random_state=seed,
    ).fit(x, y)
    params = {
        "w0": est.coefs_[0], "b0": est.intercepts_[0],
        "w1": est.coefs_[1][:, 0], "b1": est.intercepts_[1],
    }
    return Trained(est, {k: np.asarray(v, dtype=np.float64) for k, v in params.items()})


class MlpEvaluator:
    input_kind = "vector"

    def __init__(self, params: dict[str, np.ndarray], fast: bool = False) -> None:
        self.w0, self.b0 = params["w0"], params["b0"]
        self.w1, self.b1 = params["w1"], float(params["b1"][0])

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        h = np.maximum(np.asarray(x, dtype=np.float64) @ self.w0 + self.b0, 0.0)
        return two_columns(expit(h @ self.w1 + self.b1))
