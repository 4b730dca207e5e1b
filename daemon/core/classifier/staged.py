"""Rest as a state: a rest-vs-intention stage in front of the left/right classifier.

Two stages on the same tangent vectors (issue 12): ``rest`` is a binary classifier of
intention (label 0) against rest (label 1), ``intent`` the left/right classifier trained on the
intention windows only. Both are fitted by :func:`daemon.core.classifier.fit_classifier` and
evaluated by the existing binary evaluators, composed here:

    [p(left | intention), p(right | intention), p(rest)]

The first two columns are the left/right classifier's own probabilities (they sum to 1, as the
wire's decision requires); the unconditional p(left) is (1 - p_rest) * p_left.
"""

from __future__ import annotations

import numpy as np

from daemon.core.classifier.base import Evaluator

REST_LABEL, INTENT_LABEL = 1, 0  # the rest stage's classes


class TwoStageEvaluator:
    """A left/right evaluator and a rest-vs-intention evaluator -> (B, 3) probabilities."""

    n_outputs = 3

    def __init__(self, intent: Evaluator, rest: Evaluator) -> None:
        if intent.input_kind != rest.input_kind:
            raise ValueError("both stages must take the same input (vectors or matrices)")
        self.intent, self.rest = intent, rest
        self.input_kind = intent.input_kind

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        out = np.empty((len(x), 3))
        out[:, :2] = self.intent.predict_proba(x)
        out[:, 2] = self.rest.predict_proba(x)[:, REST_LABEL]
        return out


def rest_targets(y: np.ndarray) -> np.ndarray:
    """Labels (0 left, 1 right, 2 rest) -> the rest stage's classes (1 rest, 0 intention)."""
    return np.where(y == 2, REST_LABEL, INTENT_LABEL).astype(np.int64)
