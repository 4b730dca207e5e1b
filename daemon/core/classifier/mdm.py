"""Minimum distance to Riemannian mean (pyriemann MDM) and its live evaluator."""

from __future__ import annotations

import numpy as np

from daemon.core.classifier.base import Trained
from daemon.core.features.tangent import spd_function


def fit_mdm(covs: np.ndarray, y: np.ndarray) -> Trained:
    from pyriemann.classification import MDM

    est = MDM(metric="riemann").fit(covs, y)
    return Trained(est, {"means": np.asarray(est.covmeans_, dtype=np.float64)})


class MdmEvaluator:
    """p = softmax(-d_R(C, M_k)^2), d_R from the eigenvalues of M_k^-1/2 C M_k^-1/2."""

    input_kind = "matrix"

    def __init__(self, params: dict[str, np.ndarray], fast: bool = False) -> None:
        self.isqrt = spd_function(params["means"], lambda w: 1.0 / np.sqrt(w))

    def predict_proba(self, covs: np.ndarray) -> np.ndarray:
        m = self.isqrt[None, :, :, :] @ covs[:, None, :, :] @ self.isqrt[None, :, :, :]
        w = np.linalg.eigvalsh(m)
        d2 = np.sum(np.log(w) ** 2, axis=-1)
        z = -d2 - (-d2).max(axis=1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=1, keepdims=True)
