"""Fitting a model artifact from labelled recordings, through the live path's own math.

Windows come from :func:`daemon.engine.batch_covariances` (the streaming DSP and incremental
covariance fed whole recordings), every ``features.train_stride``-th sample: neighbouring
windows share all but a few samples, so using every one multiplies training time and support
vectors without adding information. A window is labelled by its newest sample.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata

import numpy as np
from pyriemann.geometry.mean import mean_riemann

from daemon.classifier import Trained, fit_classifier
from daemon.config.engine import EngineConfig
from daemon.engine import batch_covariances, features
from daemon.features import TangentSpace
from daemon.model import Model, with_id


@dataclass(frozen=True)
class LabelledData:
    """One recording with per-sample labels (0 left, 1 right, -1 none) and trial ids (-1 none)."""

    data: np.ndarray
    sfreq: float
    channels: Sequence[str]
    labels: np.ndarray
    trials: np.ndarray


@dataclass
class WindowSet:
    covs: np.ndarray  # (K, n, n) regularised
    y: np.ndarray  # (K,)
    groups: np.ndarray  # (K,) trial ids, unique across recordings


@dataclass
class TrainResult:
    model: Model
    trained: Trained
    windows: WindowSet


def windows_of(items: Sequence[LabelledData], engine: EngineConfig, stride: int | None = None) -> WindowSet:
    """Labelled windows of several recordings (trial ids made unique across recordings)."""
    stride = engine.features.train_stride if stride is None else stride
    covs, ys, gs = [], [], []
    offset = 0
    for item in items:
        c, idx = batch_covariances(item.data, item.sfreq, engine, stride=stride)
        src = np.minimum(np.round(idx * item.sfreq / engine.dsp.sfreq).astype(np.int64), len(item.labels) - 1)
        lab, tri = item.labels[src], item.trials[src]
        keep = lab >= 0
        covs.append(c[keep])
        ys.append(lab[keep].astype(np.int64))
        gs.append(tri[keep] + offset)
        offset += int(item.trials.max(initial=-1)) + 1
    n = len(items[0].channels)
    return WindowSet(
        np.concatenate(covs) if covs else np.zeros((0, n, n)),
        np.concatenate(ys) if ys else np.zeros(0, np.int64),
        np.concatenate(gs) if gs else np.zeros(0, np.int64),
    )


def library_versions() -> dict[str, str]:
    out = {}
    for pkg in ("intentd", "numpy", "scipy", "scikit-learn", "pyriemann"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def fit_windows(
    ws: WindowSet, channels: Sequence[str], engine: EngineConfig, provenance: dict | None = None
) -> TrainResult:
    """Reference = Riemannian mean of the training covariances; classifier on tangent vectors."""
    if len(np.unique(ws.y)) != 2:
        raise ValueError("training needs windows of both classes (left and right)")
    reference = mean_riemann(ws.covs)
    tangent = TangentSpace(reference)
    x, valid = features(ws.covs, engine.features.kind, tangent)
    if not valid.all():
        raise ValueError(f"{int((~valid).sum())} training windows are not positive definite")
    trained = fit_classifier(engine.classifier, x, ws.y, ws.groups, covs=ws.covs)
    prov = {
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "n_windows": int(len(ws.y)),
        "n_trials": int(len(np.unique(ws.groups))),
        "versions": library_versions(),
        **(provenance or {}),
    }
    model = with_id(Model(tuple(channels), engine, reference, engine.classifier.kind, trained.params, prov))
    return TrainResult(model, trained, ws)


def fit_model(
    items: Sequence[LabelledData], engine: EngineConfig, provenance: dict | None = None
) -> TrainResult:
    chans = list(items[0].channels)
    for it in items[1:]:
        if list(it.channels) != chans:
            raise ValueError("all training recordings must have the same channels in the same order")
    return fit_windows(windows_of(items, engine), chans, engine, provenance)
