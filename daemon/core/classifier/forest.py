"""Random forest and its live evaluator (all trees packed into flat arrays, traversed at once)."""

from __future__ import annotations

import numpy as np

from daemon.core.classifier.base import Trained


def fit_forest(x: np.ndarray, y: np.ndarray, trees: int, seed: int) -> Trained:
    from sklearn.ensemble import RandomForestClassifier

    est = RandomForestClassifier(n_estimators=trees, min_samples_leaf=5, random_state=seed, n_jobs=1)
    est.fit(x, y)
    left, right, feature, threshold, value, roots = [], [], [], [], [], []
    offset = 0
    for tree in est.estimators_:
        t = tree.tree_
        roots.append(offset)
        leaf = t.children_left == -1
        left.append(np.where(leaf, -1, t.children_left + offset))
        right.append(np.where(leaf, -1, t.children_right + offset))
        feature.append(np.where(leaf, 0, t.feature))
        threshold.append(t.threshold)
        v = t.value[:, 0, :]
        value.append(v[:, 1] / v.sum(axis=1))
        offset += t.node_count
    params = {
        "left": np.concatenate(left).astype(np.int64),
        "right": np.concatenate(right).astype(np.int64),
        "feature": np.concatenate(feature).astype(np.int64),
        "threshold": np.concatenate(threshold).astype(np.float64),
        "p_right": np.concatenate(value).astype(np.float64),
        "roots": np.asarray(roots, dtype=np.int64),
    }
    return Trained(est, params)


class ForestEvaluator:
    input_kind = "vector"

    def __init__(self, params: dict[str, np.ndarray], fast: bool = False) -> None:
        self.p = {k: np.asarray(v) for k, v in params.items()}

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        p = self.p
        # sklearn compares float32-cast features with float64 thresholds.
        x = np.asarray(x, dtype=np.float32).astype(np.float64)
        nodes = np.broadcast_to(p["roots"], (x.shape[0], p["roots"].size)).copy()
        rows = np.arange(x.shape[0])[:, None]
        while True:
            inner = p["left"][nodes] >= 0
            if not inner.any():
                break
            go_left = x[rows, p["feature"][nodes]] <= p["threshold"][nodes]
            nxt = np.where(go_left, p["left"][nodes], p["right"][nodes])
            nodes = np.where(inner, nxt, nodes)
        p_right = p["p_right"][nodes].mean(axis=1)
        return np.stack([1.0 - p_right, p_right], axis=1)
