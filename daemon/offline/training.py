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
from typing import TYPE_CHECKING

import numpy as np
from pyriemann.geometry.mean import mean_riemann

from daemon.config.engine import EngineConfig
from daemon.core.classifier import Trained, fit_classifier
from daemon.core.classifier.staged import rest_classifier, rest_targets, stage_columns
from daemon.core.engine import batch_covariances, features
from daemon.core.features import TangentSpace
from daemon.core.features.filterbank import TangentBank, branch_columns
from daemon.core.model import Model, RestStage, with_id
from daemon.offline.labelling import LEFT, REST, RIGHT

if TYPE_CHECKING:  # a type only: prior.py imports this module
    from daemon.offline.prior import Prior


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
    prior: Prior | None = None,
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
    items: Sequence[LabelledData], engine: EngineConfig, provenance: dict | None = None, prior: Prior | None = None
) -> TrainResult:
    chans = list(items[0].channels)
    for it in items[1:]:
        if list(it.channels) != chans:
            raise ValueError("all training recordings must have the same channels in the same order")
    return fit_windows(windows_of(items, engine), chans, engine, provenance, prior)


def labelled_from_cues(recording, pre_s: float = 0.0, post_s: float = 0.0,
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
    from daemon.offline.labelling import cue_labels, whole_window_labels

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
    :func:`daemon.offline.search.grouped_folds`). Blocks are unions of whole trials.
    """
    from daemon.offline.search import trial_blocks

    blocks = trial_blocks(item.trials, n_blocks)
    return LabelledData(item.data, item.sfreq, item.channels, item.labels, blocks, item.rest_labels)


@dataclass
class SubjectTraining:
    """A searched and fitted per-subject model: the fit, the search and the time it took."""

    result: TrainResult
    search: object  # daemon.offline.search.SearchResult
    seconds: float


def train_subject(
    recordings: Sequence, base: EngineConfig, space=None, provenance: dict | None = None, progress=None,
    rest: bool = True, policy_grid=None, cue_offset_s: float = 0.0, rest_bands: Sequence = (),
    prior_sources: dict[str, Sequence] | None = None, rest_stages: Sequence | None = None,
) -> SubjectTraining:
    """Grid search (grouped CV) then the final fit of the best candidate on all recordings.

    Parameters
    ----------
    recordings : sequence of Recording
        Training runs of one subject with left/right cue events.
    base : EngineConfig
        Settings that are not searched.
    space : daemon.offline.search.SearchSpace, optional
    provenance : dict, optional
        Extra provenance stored in the artifact (dataset, subject, runs).
    progress : callable, optional
        ``progress(what, done, total)``.
    rest : bool
        Learn a rest stage from the recordings' rest events (clean rest, see
        :mod:`daemon.offline.labelling`) and choose the evidence policy's levels and the study
        stage's threshold by CV (:func:`daemon.offline.search.search_decision`). Without rest
        events the model is binary and keeps the configured threshold.
    policy_grid : daemon.offline.search.PolicyGrid, optional
    rest_bands : sequence of (low, high)
        Candidate bands of the rest stage's own branch (``dsp.rest_band``), chosen by
        :func:`daemon.offline.search.choose_rest_band` against the left/right features; empty
        (the default): the rest stage reads the left/right features.
    rest_stages : sequence of daemon.offline.search.RestStageCandidate, optional
        Candidates for the windows and features the rest stage learns from, chosen with the
        decision levels by :func:`daemon.offline.search.choose_rest_stage` (default:
        :func:`daemon.offline.search.rest_stage_candidates`).
    cue_offset_s : float
        Cued mode's cue relative to each left/right event (s): 0 when those markers are the
        cues, the go delay when go markers are (see :func:`daemon.offline.search.search_decision`).
    prior_sources : dict of name -> recordings, optional
        Other subjects' training runs: a cross-subject prior at the searched features, whose
        weight (or none) leave-one-run-out CV chooses (:mod:`daemon.offline.prior`). It needs
        at least two training runs; with one it is skipped (said in the provenance).
    """
    import time

    from threadpoolctl import threadpool_limits

    from daemon.offline.labelling import REST_SETTLE_S, RestWindows
    from daemon.offline.regions import CHANNEL_SETS, select
    from daemon.offline.search import (
        choose_rest_band,
        choose_rest_stage,
        compare_rest_structures,
        rest_window_s,
        search,
    )

    t0 = time.perf_counter()
    found = search(recordings, base, space, progress=progress)
    engine = found.engine(base)
    shift = found.best.shift
    recs = [select(r, CHANNEL_SETS[found.best.channels]) for r in recordings]
    with_rest = rest and any(e.label == "rest" for r in recs for e in r.events)
    settle = REST_SETTLE_S if with_rest else None
    prov = {
        "labelling": {"source": "cue", "pre_s": 0.0 - shift, "post_s": shift,
                      **({"rest_settle_s": settle} if with_rest else {})},
        "channel_set": found.best.channels,
        "search": {
            "best": found.table()[0],
            "n_candidates": len(found.candidates),
        },
        **(provenance or {}),
    }
    with threadpool_limits(1):
        prior = None
        whole = None  # the rest stage's whole-window length, when it learns from whole windows only
        if prior_sources:
            prior, engine, prov["prior_cv"] = _choose_prior(recs, engine, shift, prior_sources, progress)
        if with_rest:
            if progress:
                progress("decision levels (out-of-fold)", 0, 1)
            prov["rest_structure_cv"] = compare_rest_structures(recs, engine, shift)
            if rest_bands:
                rb = choose_rest_band(recs, engine, shift, (None, *(tuple(b) for b in rest_bands)))
                engine = engine.model_copy(update={"dsp": engine.dsp.model_copy(update={"rest_band": rb.band})})
                prov["rest_band_cv"] = {"chosen": None if rb.band is None else list(rb.band),
                                        "candidates": rb.table()}
            ds, chosen, rest_stage_cv = choose_rest_stage(recs, engine, shift, policy_grid, cue_offset_s, prior,
                                                          rest_stages)
            engine = chosen.engine(engine)
            whole = rest_window_s(engine) if chosen.windows is RestWindows.WHOLE else None
            prov["labelling"]["rest_windows"] = RestWindows(chosen.windows).value
            engine = engine.model_copy(update={"decision": engine.decision.model_copy(
                update={**ds.best.settings(), "cue_span_s": ds.cue_span, "cue_rule": ds.cue_rule.value,
                        "threshold": ds.threshold})})
            prov["decision_search"] = {"best": {**ds.best.settings(), "cv_directive_accuracy": ds.best.directive_accuracy,
                                                "cv_false_directives_per_min": ds.best.false_per_min},
                                       "curve": ds.curve(), "n_candidates": len(ds.candidates),
                                       "cue_span_s": list(ds.cue_span), "cue_rule": ds.cue_rule.value,
                                       "cue_rules": ds.cue_rules, "rest_stage": rest_stage_cv,
                                       "cue_spans": [{"span_s": list(k), "cv_directive_accuracy": v}
                                                     for k, v in ds.cue_spans.items()],
                                       "threshold": ds.threshold,
                                       "thresholds": [{"threshold": k, "cv_decision_accuracy": v}
                                                      for k, v in ds.thresholds.items()]}
            if progress:
                progress("decision levels (out-of-fold)", 1, 1)
        items = [calibration_blocks(labelled_from_cues(r, -shift, shift, settle, whole)) for r in recs]
        result = fit_model(items, engine, prov, prior)
    return SubjectTraining(result, found, time.perf_counter() - t0)


def refuse_own_recordings(recs: Sequence, sources: dict[str, Sequence]) -> None:
    """Raise :class:`~daemon.offline.prior.PriorError` if a prior source holds any of the
    training recordings ``recs`` (by source name): a subject is never its own prior."""
    from daemon.offline.prior import PriorError

    own = {r.source for r in recs if r.source}
    for name, rs in sources.items():
        if own & {r.source for r in rs}:
            raise PriorError(f"prior subject {name} holds training recordings of this subject")


def _choose_prior(recs: Sequence, engine: EngineConfig, shift: float, sources: dict[str, Sequence],
                  progress=None) -> tuple[Prior | None, EngineConfig, dict]:
    """(prior or None, engine with the chosen C, provenance) by leave-one-run-out CV."""
    from daemon.offline.prior import choose_prior, prior_vectors

    refuse_own_recordings(recs, sources)
    if len(recs) < 2:
        return None, engine, {"skipped": "leave-one-run-out CV needs at least two training runs"}
    if progress:
        progress("cross-subject prior (leave one run out)", 0, 1)
    pv = prior_vectors(list(sources.values()), list(sources), engine, recs[0].channels, shift)
    choice = choose_prior(recs, engine, shift, pv)
    prov = {"subjects": list(sources), "n_windows": int(len(pv.y)), "chosen_weight": choice.weight,
            "C": choice.C, "candidates": choice.table()}
    if progress:
        progress("cross-subject prior (leave one run out)", 1, 1)
    if choice.weight is None:
        return None, engine, prov
    clf = engine.classifier.model_copy(update={"C": choice.C})
    return pv.with_weight(choice.weight), engine.model_copy(update={"classifier": clf}), prov


def train_selected(
    recordings: Sequence, base: EngineConfig, pipelines=None, provenance: dict | None = None, progress=None
) -> SubjectTraining:
    """Choose a whole pipeline by nested block CV, then fit it on all ``recordings``.

    See :func:`daemon.offline.candidates.select_pipeline`. The model is trained on the cue
    span (no label shift) with the C chosen by block CV on all training trials.

    Parameters
    ----------
    recordings : sequence of Recording
        Training runs of one subject with left/right cue events.
    base : EngineConfig
        Settings that the pipelines do not set (order, regularisation, decision stage).
    pipelines : sequence of Pipeline, optional
        Candidates, simplest first (default ``candidates.DEFAULT_PIPELINES``).
    provenance : dict, optional
    progress : callable, optional
        ``progress(what, done, total)``.
    """
    import time

    from threadpoolctl import threadpool_limits

    from daemon.offline import candidates
    from daemon.offline.regions import CHANNEL_SETS, select

    t0 = time.perf_counter()
    with threadpool_limits(1):
        sel = candidates.select_pipeline(recordings, base, pipelines or candidates.DEFAULT_PIPELINES,
                                         progress=progress)
        p = sel.chosen.pipeline
        engine = p.engine(base, C=sel.C)
        recs = [select(r, CHANNEL_SETS[p.channels]) for r in recordings]
        items = [calibration_blocks(labelled_from_cues(r)) for r in recs]
        prov = {
            "labelling": {"source": "cue", "pre_s": 0.0, "post_s": 0.0},
            "channel_set": p.channels,
            "selection": {"chosen": p.name, "pipeline": p.describe(), "C": sel.C, "candidates": sel.table()},
            **(provenance or {}),
        }
        result = fit_model(items, engine, prov)
    return SubjectTraining(result, sel, time.perf_counter() - t0)
