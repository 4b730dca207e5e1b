"""Classifiers: training (scikit-learn / pyriemann) and array-only live evaluators.

The fitters import scikit-learn and pyriemann when called, so the live path (daemon, workers)
never loads them: it starts seconds sooner and needs only numpy/scipy to score.
"""

from __future__ import annotations

import numpy as np

from daemon.config.engine import ClassifierConfig
from daemon.core.classifier.base import CLASSES, Evaluator, Trained
from daemon.core.classifier.forest import ForestEvaluator, fit_forest
from daemon.core.classifier.logreg import LogRegEvaluator, fit_logreg
from daemon.core.classifier.mdm import MdmEvaluator, fit_mdm
from daemon.core.classifier.mlp import MlpEvaluator, fit_mlp
from daemon.core.classifier.svm import SvmEvaluator, fit_svm

EVALUATORS = {
    "svm": SvmEvaluator,
    "logreg": LogRegEvaluator,
    "mlp": MlpEvaluator,
    "forest": ForestEvaluator,
    "mdm": MdmEvaluator,
}

# Parameter arrays each kind needs, with their number of dimensions (validated on load).
PARAM_SCHEMA: dict[str, dict[str, int]] = {
    "svm": {"support_vectors": 2, "dual_coef": 1, "intercept": 1, "gamma": 1, "platt": 1},
    "logreg": {"coef": 1, "intercept": 1},
    "mlp": {"w0": 2, "b0": 1, "w1": 1, "b1": 1},
    "forest": {"left": 1, "right": 1, "feature": 1, "threshold": 1, "p_right": 1, "roots": 1},
    "mdm": {"means": 3},
}


def fit_classifier(
    cfg: ClassifierConfig, x: np.ndarray, y: np.ndarray, groups: np.ndarray, covs: np.ndarray | None = None,
    sample_weight: np.ndarray | None = None,
) -> Trained:
    """Fit the configured classifier on vectors ``x`` (or covariances ``covs`` for MDM).

    ``sample_weight`` (per row of ``x``; the SVM and logistic regression only) weighs pooled
    data, such as a cross-subject prior (:mod:`daemon.offline.prior`).
    """
    if sample_weight is not None and cfg.kind not in ("svm", "logreg"):
        raise ValueError(f"sample weights need an svm or logreg classifier, not {cfg.kind!r}")
    if cfg.kind == "svm":
        return fit_svm(x, y, groups, cfg.C, cfg.gamma, cfg.calibration_folds, cfg.seed, sample_weight)
    if cfg.kind == "logreg":
        return fit_logreg(x, y, cfg.C, cfg.seed, sample_weight)
    if cfg.kind == "mlp":
        return fit_mlp(x, y, cfg.hidden, cfg.seed)
    if cfg.kind == "forest":
        return fit_forest(x, y, cfg.trees, cfg.seed)
    if cfg.kind == "mdm":
        if covs is None:
            raise ValueError("MDM needs covariance matrices")
        return fit_mdm(covs, y)
    raise ValueError(f"unknown classifier {cfg.kind!r}")


def make_evaluator(kind: str, params: dict[str, np.ndarray], fast: bool = False) -> Evaluator:
    return EVALUATORS[kind](params, fast=fast)


__all__ = ["CLASSES", "EVALUATORS", "PARAM_SCHEMA", "Evaluator", "Trained", "fit_classifier", "make_evaluator"]
