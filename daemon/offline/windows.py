"""Windows, their labels and the folds over them: the first floor of the offline tools.

Every offline choice reads the live path's own covariances (:func:`all_windows` ->
:func:`daemon.core.engine.batch_covariances`), labels each window by its newest sample
(:func:`window_labels`, :func:`labelled_windows`) and cross-validates over folds that hold out
whole trials, in blocks of consecutive trials (:func:`grouped_folds`). Which windows a rest
stage learns from is a :class:`RestStageCandidate`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from daemon.config.engine import EngineConfig
from daemon.core.engine import batch_covariances
from daemon.offline.labelling import RestWindows, cue_labels, whole_window_labels

#: ``progress(what, done, total)``: how the long offline steps report.
Progress = Callable[[str, int, int], None]


def with_dsp(engine: EngineConfig, window: int, band: tuple[float, float]) -> EngineConfig:
    """``engine`` with another covariance window and band."""
    return engine.model_copy(
        update={
            "dsp": engine.dsp.model_copy(update={"band": tuple(band)}),
            "features": engine.features.model_copy(update={"window": int(window)}),
        }
    )


@dataclass
class Windows:
    """Covariances of several recordings with the newest-sample index of each window."""

    covs: np.ndarray  # (K, n, n)
    sample: np.ndarray  # (K,) newest input sample of each window, within its recording
    recording: np.ndarray  # (K,) index of the recording


def all_windows(recordings: Sequence, engine: EngineConfig, stride: int) -> Windows:
    """Every ``stride``-th complete window of each recording (the live path's covariances)."""
    covs, samples, recs = [], [], []
    for k, rec in enumerate(recordings):
        c, idx = batch_covariances(rec.data, rec.sfreq, engine, stride=stride)
        src = np.minimum(np.round(idx * rec.sfreq / engine.dsp.sfreq).astype(np.int64), rec.n_samples - 1)
        covs.append(c)
        samples.append(src)
        recs.append(np.full(len(src), k))
    return Windows(np.concatenate(covs), np.concatenate(samples), np.concatenate(recs))


def window_labels(
    recordings: Sequence, w: Windows, pre_s: float, post_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Label and trial id (unique across recordings, -1 none) of each window from cue events."""
    y = np.full(len(w.sample), -1, dtype=np.int64)
    g = np.full(len(w.sample), -1, dtype=np.int64)
    offset = 0
    for k, rec in enumerate(recordings):
        lab, tri = cue_labels(rec.n_samples, rec.events, rec.sfreq, pre_s, post_s)
        m = w.recording == k
        y[m] = lab[w.sample[m]]
        g[m] = np.where(tri[w.sample[m]] >= 0, tri[w.sample[m]] + offset, -1)
        offset += int(tri.max(initial=-1)) + 1
    return y, g


def labelled_windows(recordings: Sequence, engine: EngineConfig, stride: int, shift: float,
                     settle_s: float) -> tuple[Windows, np.ndarray, np.ndarray]:
    """Every ``stride``-th window of ``recordings`` with its label (0 left, 1 right, 2 clean rest,
    -1 none; :func:`~daemon.offline.labelling.cue_labels`) and its trial (or rest period) number,
    counted across the recordings (-1 for unlabelled windows)."""
    w = all_windows(recordings, engine, stride)
    y = np.full(len(w.sample), -1, dtype=np.int64)
    g = np.full(len(w.sample), -1, dtype=np.int64)
    offset = 0
    for k, rec in enumerate(recordings):
        lab, tri = cue_labels(rec.n_samples, rec.events, rec.sfreq, -shift, shift, settle_s)
        m = w.recording == k
        y[m] = lab[w.sample[m]]
        g[m] = np.where(tri[w.sample[m]] >= 0, tri[w.sample[m]] + offset, -1)
        offset += int(tri.max(initial=-1)) + 1
    return w, y, g


def trial_blocks(groups: np.ndarray, n_blocks: int) -> np.ndarray:
    """Block id of each window: trials (ids in temporal order) cut into ``n_blocks`` runs of
    consecutive trials. A block is a union of whole trials."""
    trials = np.unique(groups[groups >= 0])
    block_of = {t: int(i * n_blocks // len(trials)) for i, t in enumerate(trials)}
    return np.array([block_of.get(g, -1) for g in groups], dtype=np.int64)


def grouped_folds(y: np.ndarray, groups: np.ndarray, n_splits: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Folds that keep every trial on one side, made of contiguous blocks of trials.

    Consecutive trials share slow drifts (electrode impedance, arousal); with trials shuffled
    across folds a classifier can score by recognising the drift of a held-out trial's
    neighbours, whose labels anti-correlate with its own in a balanced protocol, which drives
    the cross-validated accuracy *below* chance. Blocks of consecutive trials avoid that: each
    fold holds out one block (``n_splits`` blocks, in time order).
    """
    blocks = trial_blocks(groups, n_splits)
    out = []
    for b in range(n_splits):
        te = np.flatnonzero(blocks == b)
        tr = np.flatnonzero((blocks != b) & (blocks >= 0))
        if len(te) and len(np.unique(y[tr])) == 2:
            out.append((tr, te))
    return out


def split_windows(
    yt: np.ndarray, gt: np.ndarray, gs: np.ndarray, scored: np.ndarray, folds: list
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, evaluation) window indices of each fold.

    ``folds`` index ``scored`` (windows of the score span, trial ids ``gs``); the training side
    is every window with a training label (``yt``, trial ids ``gt``) whose trial is not held out.
    """
    out = []
    for _, te in folds:
        held_out = np.unique(gs[scored[te]])
        tr = np.flatnonzero((yt >= 0) & ~np.isin(gt, held_out))
        if len(np.unique(yt[tr])) == 2:
            out.append((tr, scored[te]))
    return out


def fold_gain(richer: Sequence[float], simpler: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the fold-wise score differences of two candidates scored on the
    same folds (the paired one-standard-error rule's gain and its error)."""
    d = np.asarray(richer, dtype=float) - np.asarray(simpler, dtype=float)
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0


def sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances between the rows of ``a`` and ``b`` (for RBF kernels)."""
    d = np.einsum("ij,ij->i", a, a)[:, None] + np.einsum("ij,ij->i", b, b)[None, :] - 2.0 * a @ b.T
    return np.maximum(d, 0.0)


@dataclass(frozen=True)
class RestStageCandidate:
    """How a model's rest stage learns: from which windows (:class:`RestWindows`), on which features
    (``rest_window`` samples: a covariance branch of its own at the left/right band; None: the
    left/right classifier's features)."""

    windows: RestWindows = RestWindows.LABELLED
    rest_window: int | None = None

    def engine(self, engine: EngineConfig) -> EngineConfig:
        """``engine`` with this candidate's rest branch (``features.rest_window``)."""
        return engine.model_copy(update={"features": engine.features.model_copy(
            update={"rest_window": self.rest_window})})

    def describe(self, sfreq: float) -> dict:
        return {"windows": RestWindows(self.windows).value,
                "rest_window_s": None if self.rest_window is None else self.rest_window / sfreq}


def rest_window_s(engine: EngineConfig) -> float:
    """The rest stage's longest covariance window in seconds: what :attr:`RestWindows.WHOLE` waits for."""
    windows = [engine.branches[i][1] for i in engine.stage_branches[1]]
    return max(windows) / engine.dsp.sfreq


def rest_stage_labels(recordings: Sequence, w: Windows, y: np.ndarray, rest_windows: RestWindows,
                      engine: EngineConfig) -> np.ndarray | None:
    """The rest stage's label of each window of :func:`labelled_windows`, from their labels ``y``
    (None: ``y`` itself)."""
    if RestWindows(rest_windows) is RestWindows.LABELLED:
        return None
    out = y.copy()
    for k, rec in enumerate(recordings):
        m = w.recording == k
        out[m] = whole_window_labels(y[m], rec.events, rec.sfreq, rest_window_s(engine), at=w.sample[m])
    return out
