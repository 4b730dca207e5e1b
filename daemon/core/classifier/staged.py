"""Rest as a state: a rest-vs-intention stage in front of the left/right classifier.

Two stages on the tangent vectors: ``rest`` is a binary classifier of
intention (label 0) against rest (label 1), ``intent`` the left/right classifier trained on the
intention windows only. Both are fitted by :func:`daemon.core.classifier.fit_classifier` and
evaluated by the existing binary evaluators, composed here. Each stage reads the whole vector,
or its own columns of it (the branches of ``EngineConfig.stage_branches``: a rest stage with a
band of its own, ``dsp.rest_band``):

    [p(left | intention), p(right | intention), p(rest)]

The first two columns are the left/right classifier's own probabilities (they sum to 1, as the
wire's decision requires); the unconditional p(left) is (1 - p_rest) * p_left.
"""

from __future__ import annotations

import numpy as np

from daemon.config.engine import ClassifierConfig, EngineConfig
from daemon.core.classifier.base import Evaluator

REST_LABEL, INTENT_LABEL = 1, 0  # the rest stage's classes


class TwoStageEvaluator:
    """A left/right evaluator and a rest-vs-intention evaluator -> (B, 3) probabilities.

    ``intent_columns`` / ``rest_columns``: the columns of the feature vectors each stage reads
    (None: all of them).
    """

    n_outputs = 3

    def __init__(self, intent: Evaluator, rest: Evaluator, intent_columns: np.ndarray | None = None,
                 rest_columns: np.ndarray | None = None) -> None:
        if intent.input_kind != rest.input_kind:
            raise ValueError("both stages must take the same input (vectors or matrices)")
        self.intent, self.rest = intent, rest
        self.intent_columns, self.rest_columns = intent_columns, rest_columns
        self.input_kind = intent.input_kind

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        out = np.empty((len(x), 3))
        out[:, :2] = self.intent.predict_proba(stage_columns(x, self.intent_columns))
        out[:, 2] = self.rest.predict_proba(stage_columns(x, self.rest_columns))[:, REST_LABEL]
        return out


def stage_columns(x: np.ndarray, cols: np.ndarray | None) -> np.ndarray:
    """The columns of feature vectors ``x`` one stage reads (None: all), for fitting and scoring."""
    return x if cols is None else np.ascontiguousarray(x[:, cols])


def rest_targets(y: np.ndarray) -> np.ndarray:
    """Labels (0 left, 1 right, 2 rest) -> the rest stage's classes (1 rest, 0 intention)."""
    return np.where(y == 2, REST_LABEL, INTENT_LABEL).astype(np.int64)


def rest_classifier(engine: EngineConfig) -> ClassifierConfig:
    """The rest stage's classifier settings: the left/right classifier's, with the RBF width
    rescaled to its own features (``gamma: scale``) when it reads a branch of its own."""
    if not engine.rest_has_own_branch:
        return engine.classifier
    return engine.classifier.model_copy(update={"gamma": "scale"})
