"""What every live classifier evaluator is: arrays in, (B, 2) probabilities [p_left, p_right] out.

Labels are 0 = left, 1 = right. Evaluators are built from plain arrays (``params``), the same
arrays the model artifact stores, and reproduce the trained scikit-learn/pyriemann estimator's
``predict_proba`` without per-call estimator overhead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

CLASSES = ("left", "right")
InputKind = Literal["vector", "matrix"]


class Evaluator(Protocol):
    input_kind: InputKind

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """(B, d) feature vectors or (B, n, n) covariances -> (B, 2) probabilities."""
        ...


@dataclass
class Trained:
    """A fitted estimator (for reports and equality tests) and its artifact parameters."""

    estimator: Any
    params: dict[str, np.ndarray]


def expit(z: np.ndarray) -> np.ndarray:
    """Numerically stable logistic function (same values as scipy.special.expit)."""
    out = np.empty_like(z, dtype=np.float64)
    pos = z >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-z[pos]))
    ez = np.exp(z[~pos])
    out[~pos] = ez / (1.0 + ez)
    return out


def two_columns(p_right: np.ndarray) -> np.ndarray:
    return np.stack([1.0 - p_right, p_right], axis=1)
