"""Fitting a model artifact from labelled recordings, through the live path's own math.

Windows come from :func:`daemon.core.engine.batch_covariances` (the streaming DSP and incremental
covariance fed whole recordings), every ``features.train_stride``-th sample: neighbouring
windows share all but a few samples, so using every one multiplies training time and support
vectors without adding information. A window is labelled by its newest sample.

Labels 0/1 (left/right) give today's binary model. With rest windows (label 2, see
:mod:`daemon.offline.labelling`) the model gets two stages on the same tangent vectors
(:mod:`daemon.core.classifier.staged`): rest-vs-intention on all windows, left/right on the
intention windows.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata
from typing import Protocol

import numpy as np
from pyriemann.geometry.mean import mean_riemann

from daemon.config.engine import EngineConfig
from daemon.core.classifier import Trained, fit_classifier
from daemon.core.classifier.staged import rest_classifier, rest_targets, stage_columns
from daemon.core.engine import batch_covariances, features
from daemon.core.features import TangentSpace
from daemon.core.features.filterbank import TangentBank, branch_columns
from daemon.core.model import Model, RestStage, with_id
from daemon.datasets import Recording
from daemon.offline.labelling import LEFT, REST, RIGHT, cue_labels, whole_window_labels
from daemon.offline.windows import trial_blocks


class PooledPrior(Protocol):
    """What a fit needs of a cross-subject prior (:class:`daemon.offline.prior.Prior`): its
    rows pooled with the new subject's, and a description for the provenance."""

    def pooled(self, x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, ...]: ...

    def describe(self) -> dict: ...


@dataclass(frozen=True)
class LabelledData:
    """One recording with per-sample labels (0 left, 1 right, 2 rest, -1 none) and trial ids (-1 none).

    ``rest_labels`` (optional): the labels the rest stage learns from, a subset of ``labels``
    (:func:`daemon.offline.labelling.whole_window_labels`); None: ``labels``.
    """

    data: np.ndarray
    sfreq: float
    channels: Sequence[str]
    labels: np.ndarray
    trials: np.ndarray
    rest_labels: np.ndarray | None = None


@dataclass
class WindowSet:
    covs: np.ndarray  # (K, n, n) regularised, or (K, n_branches, n, n) for a filter bank
    y: np.ndarray  # (K,)
    groups: np.ndarray  # (K,) trial ids, unique across recordings
    y_rest: np.ndarray | None = None  # (K,) the rest stage's labels (-1: not learnt from); None: y


@dataclass
class TrainResult:
    model: Model
    trained: Trained  # the left/right classifier
    windows: WindowSet
    rest: Trained | None = None  # the rest-vs-intention stage, when rest windows were given
    features: np.ndarray | None = None  # (K, d) the windows' feature vectors at the model's reference


def windows_of(items: Sequence[LabelledData], engine: EngineConfig, stride: int | None = None) -> WindowSet:
    """Labelled windows of several recordings (trial ids made unique across recordings)."""
    stride = engine.features.train_stride if stride is None else stride
    covs, ys, gs, rs = [], [], [], []
    offset = 0
    for item in items:
        c, idx = batch_covariances(item.data, item.sfreq, engine, stride=stride)
        src = np.minimum(np.round(idx * item.sfreq / engine.dsp.sfreq).astype(np.int64), len(item.labels) - 1)
        lab, tri = item.labels[src], item.trials[src]
        keep = lab >= 0
        covs.append(c[keep])
        ys.append(lab[keep].astype(np.int64))
        gs.append(tri[keep] + offset)
        rs.append((lab if item.rest_labels is None else item.rest_labels[src])[keep].astype(np.int64))
        offset += int(item.trials.max(initial=-1)) + 1
    n = len(items[0].channels)
    stack = (len(engine.branches),) if len(engine.branches) > 1 else ()
    empty = np.zeros(0, np.int64)
    return WindowSet(
        np.concatenate(covs) if covs else np.zeros((0, *stack, n, n)),
        np.concatenate(ys) if ys else empty,
        np.concatenate(gs) if gs else empty,
        np.concatenate(rs) if any(it.rest_labels is not None for it in items) else None,
    )


def library_versions() -> dict[str, str]:
    out = {}
    for pkg in ("intentd", "numpy", "scipy", "scikit-learn", "pyriemann"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def training_reference(covs: np.ndarray) -> np.ndarray:
    """Riemannian mean of the training covariances; per branch for filter-bank stacks
    (K, n_branches, n, n) -> (n_branches, n, n)."""
    if covs.ndim == 4:
        return np.stack([mean_riemann(covs[:, k]) for k in range(covs.shape[1])])
    return mean_riemann(covs)


def fit_windows(
    ws: WindowSet, channels: Sequence[str], engine: EngineConfig, provenance: dict | None = None,
    prior: PooledPrior | None = None,
) -> TrainResult:
    """Reference = Riemannian mean of the training covariances; classifier on tangent vectors.

    With rest windows (label 2) a second, rest-vs-intention stage is fitted on all windows (or
    those ``ws.y_rest`` labels) and the left/right classifier on the others; with
    ``dsp.rest_band`` each stage on its own branches' columns (``EngineConfig.stage_branches``). A ``prior``
    (:class:`daemon.offline.prior.Prior`) is pooled into the left/right classifier's windows,
    weighted; the rest stage and the reference use the new subject's windows only.
    """
    classes = set(np.unique(ws.y).tolist())
    if not {0, 1} <= classes or not classes <= {0, 1, 2}:
        raise ValueError("training needs windows of both classes (left and right)")
    with_rest = 2 in classes
    if with_rest and engine.classifier.kind == "mdm":
        raise ValueError("a rest stage needs a tangent-space classifier (not mdm)")
    reference = training_reference(ws.covs)
    tangent = TangentBank(reference) if ws.covs.ndim == 4 else TangentSpace(reference)
    x, valid = features(ws.covs, engine.features.kind, tangent)
    if not valid.all():
        raise ValueError(f"{int((~valid).sum())} training windows are not positive definite")
    if engine.rest_has_own_branch and not with_rest:
        raise ValueError("dsp.rest_band and features.rest_window need rest windows (label 2) to train the rest "
                         "stage on")
    lr = ws.y < 2
    n, nb = ws.covs.shape[-1], len(engine.branches)
    x_lr = stage_columns(x, branch_columns(n, engine.stage_branches[0], nb))
    if prior is None:
        trained = fit_classifier(engine.classifier, x_lr[lr], ws.y[lr], ws.groups[lr], covs=ws.covs[lr])
    else:
        # The prior holds one branch of features: the left/right stage's own (a rest stage may
        # read a band of its own beside it).
        if len(engine.stage_branches[0]) > 1:
            raise ValueError("a cross-subject prior needs single-branch left/right features (no filter bank)")
        xp, yp, gp, sw = prior.pooled(x_lr[lr], ws.y[lr], ws.groups[lr])
        trained = fit_classifier(engine.classifier, xp, yp, gp, sample_weight=sw)
    rest = fit_rest_stage(x, ws.y if ws.y_rest is None else ws.y_rest, ws.groups, engine, n) if with_rest else None
    prov = {
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "n_windows": int(len(ws.y)),
        "n_trials": int(len(np.unique(ws.groups))),
        **({"prior": prior.describe()} if prior is not None else {}),
        "versions": library_versions(),
        **(provenance or {}),
    }
    stage = RestStage(engine.classifier.kind, rest.params) if rest is not None else None
    model = with_id(Model(tuple(channels), engine, reference, engine.classifier.kind, trained.params, prov,
                          rest=stage))
    return TrainResult(model, trained, ws, rest, x)


def fit_rest_stage(x: np.ndarray, y_rest: np.ndarray, groups: np.ndarray, engine: EngineConfig,
                   n_channels: int) -> Trained:
    """The rest-vs-intention stage, fitted on the feature vectors ``x`` of the windows ``y_rest``
    labels (0/1 intention, 2 rest, -1 not learnt from), on its own branches' columns."""
    if not can_fit_rest_stage(y_rest):
        raise ValueError("the rest stage needs rest and intention windows to learn from")
    m = y_rest >= 0
    cols = branch_columns(n_channels, engine.stage_branches[1], len(engine.branches))
    return fit_classifier(rest_classifier(engine), stage_columns(x, cols)[m], rest_targets(y_rest[m]), groups[m])


def can_fit_rest_stage(y_rest: np.ndarray) -> bool:
    """Whether the labels ``y_rest`` (-1: not learnt from) hold rest and intention windows."""
    return bool((y_rest == REST).any() and ((y_rest == LEFT) | (y_rest == RIGHT)).any())


def with_rest_labels(result: TrainResult, y_rest: np.ndarray) -> TrainResult:
    """``result`` with its rest stage refitted on the windows ``y_rest`` labels: the same
    reference and left/right stage, so candidates for the rest stage's windows share one fit."""
    m, ws = result.model, result.windows
    rest = fit_rest_stage(result.features, y_rest, ws.groups, m.engine, ws.covs.shape[-1])
    model = with_id(dataclasses.replace(m, rest=RestStage(m.engine.classifier.kind, rest.params)))
    return TrainResult(model, result.trained, WindowSet(ws.covs, ws.y, ws.groups, y_rest), rest, result.features)


def with_rest_branch(result: TrainResult, covs: np.ndarray, y_rest: np.ndarray, engine: EngineConfig) -> TrainResult:
    """``result`` (a one-branch fit) with a rest stage on a branch of its own (``features.rest_window``
    of ``engine``): ``covs`` are the same windows' (K, 2, n, n) stacks, whose first branch holds
    the covariances ``result`` was fitted on. The reference of that branch and the left/right
    stage are kept; the rest branch gets its own reference and the rest stage is fitted on it."""
    m = result.model
    if engine.stage_branches != ((0,), (1,)) or covs.shape[1] != 2:
        raise ValueError("with_rest_branch needs a one-branch fit and an engine with a rest branch")
    reference = np.stack([m.reference, training_reference(covs[:, 1])])
    x1, valid = features(covs[:, 1], engine.features.kind, TangentSpace(reference[1]))
    if not valid.all():
        raise ValueError(f"{int((~valid).sum())} training windows are not positive definite")
    x = np.hstack([result.features, x1])
    rest = fit_rest_stage(x, y_rest, result.windows.groups, engine, covs.shape[-1])
    model = with_id(Model(m.channels, engine, reference, m.classifier, m.params, m.provenance,
                          rest=RestStage(engine.classifier.kind, rest.params)))
    ws = result.windows
    return TrainResult(model, result.trained, WindowSet(covs, ws.y, ws.groups, y_rest), rest, x)


def fit_model(
    items: Sequence[LabelledData], engine: EngineConfig, provenance: dict | None = None,
    prior: PooledPrior | None = None,
) -> TrainResult:
    chans = list(items[0].channels)
    for it in items[1:]:
        if list(it.channels) != chans:
            raise ValueError("all training recordings must have the same channels in the same order")
    return fit_windows(windows_of(items, engine), chans, engine, provenance, prior)


def labelled_from_cues(recording: Recording, pre_s: float = 0.0, post_s: float = 0.0,
                       rest_settle_s: float | None = None, rest_window_s: float | None = None) -> LabelledData:
    """A :class:`~daemon.datasets.Recording` labelled from its left/right events.

    Parameters
    ----------
    recording : Recording
    pre_s, post_s : float
        Span of each trial relative to its cue (see :func:`daemon.offline.labelling.cue_labels`);
        ``pre_s=-1, post_s=1`` shifts the span one second later.
    rest_settle_s : float, optional
        Also label clean rest from the recording's rest events (see ``cue_labels``).
    rest_window_s : float, optional
        The rest stage learns only from whole windows of this length
        (:func:`daemon.offline.labelling.whole_window_labels`); None: from every labelled window.
    """
    labels, trials = cue_labels(recording.n_samples, recording.events, recording.sfreq, pre_s, post_s,
                                rest_settle_s)
    rest = (None if rest_window_s is None
            else whole_window_labels(labels, recording.events, recording.sfreq, rest_window_s))
    return LabelledData(recording.data, recording.sfreq, recording.channels, labels, trials, rest)


def calibration_blocks(item: LabelledData, n_blocks: int = 4) -> LabelledData:
    """The same data with trial ids replaced by ids of blocks of consecutive trials.

    The SVM's Platt calibration folds are grouped by these ids: with single trials shuffled
    across folds the out-of-fold scores are dominated by slow drifts shared with neighbouring
    trials and the fitted sigmoid can come out *inverted* (see
    :func:`daemon.offline.windows.grouped_folds`). Blocks are unions of whole trials.
    """
    blocks = trial_blocks(item.trials, n_blocks)
    return LabelledData(item.data, item.sfreq, item.channels, item.labels, blocks, item.rest_labels)
