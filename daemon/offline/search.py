"""Hyper-parameter search: window x band x label shift x C x gamma, cross-validated by trial.

Covariances are computed once per (window, band) with the live path's own code
(:func:`daemon.core.engine.batch_covariances`), projected once to the tangent space at their
Riemannian mean (label-free), and the SVM grid (C x gamma) runs on precomputed RBF kernels of
the resulting vectors. Folds hold out whole trials, so overlapping windows of one trial are never on both sides of a split
(:func:`grouped_folds`): contiguous blocks of trials.

Every candidate is scored on the same target: the windows of the held-out trials whose newest
sample lies in the *score* span (by default the cue span, onset to end), whatever span the
candidate was trained on. So label shifts compete fairly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from pyriemann.geometry.mean import mean_riemann
from sklearn.svm import SVC
from threadpoolctl import threadpool_limits

from daemon.config.engine import EngineConfig
from daemon.core.decision.vocab import CueRule
from daemon.core.engine import batch_covariances, features
from daemon.core.features import TangentSpace
from daemon.offline.labelling import RestWindows, cue_labels, whole_window_labels
from daemon.offline.regions import CHANNEL_SETS, select

if TYPE_CHECKING:  # a type only: prior.py imports this module
    from daemon.offline.prior import Prior

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class SearchSpace:
    """The grid. ``gammas`` are multiples of 1 / (n_features * var(X)) (scikit-learn's 'scale');
    ``study_point`` adds the study's absolute (C=0.1, gamma=0.5) as a candidate."""

    channel_sets: tuple[str, ...] = ("sensorimotor", "regions")
    windows: tuple[int, ...] = (320, 480)
    bands: tuple[tuple[float, float], ...] = ((5.0, 15.0), (8.0, 30.0))
    shifts: tuple[float, ...] = (0.0, 0.5, 1.0)
    Cs: tuple[float, ...] = (0.1, 1.0, 10.0)
    gammas: tuple[float, ...] = (0.1, 0.3, 1.0)
    study_point: bool = True
    folds: int = 4
    stride: int = 16
    seed: int = 0


@dataclass(frozen=True)
class Candidate:
    channels: str  # name in daemon.offline.regions.CHANNEL_SETS
    window: int
    band: tuple[float, float]
    shift: float
    C: float
    gamma: float  # absolute RBF gamma
    gamma_label: str  # "0.3 x scale" or "study 0.5"
    score: float  # mean grouped-CV accuracy on the score span
    fold_scores: tuple[float, ...]


@dataclass
class SearchResult:
    best: Candidate
    candidates: list[Candidate] = field(default_factory=list)

    def engine(self, base: EngineConfig) -> EngineConfig:
        """``base`` with the best window, band, C and gamma."""
        b = self.best
        return base.model_copy(
            update={
                "dsp": base.dsp.model_copy(update={"band": b.band}),
                "features": base.features.model_copy(update={"window": b.window}),
                "classifier": base.classifier.model_copy(update={"C": b.C, "gamma": b.gamma}),
            }
        )

    def table(self) -> list[dict]:
        return [
            {"channels": c.channels, "window": c.window, "band": list(c.band), "shift_s": c.shift, "C": c.C,
             "gamma": c.gamma, "gamma_label": c.gamma_label, "cv_accuracy": c.score}
            for c in sorted(self.candidates, key=lambda c: -c.score)
        ]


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


def _sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.einsum("ij,ij->i", a, a)[:, None] + np.einsum("ij,ij->i", b, b)[None, :] - 2.0 * a @ b.T
    return np.maximum(d, 0.0)


def search(
    recordings: Sequence,
    base: EngineConfig,
    space: SearchSpace | None = None,
    score_span: tuple[float, float] = (0.0, 0.0),
    progress: Progress | None = None,
) -> SearchResult:
    """Grouped-CV grid search on cue-labelled recordings.

    Parameters
    ----------
    recordings : sequence of Recording
        Training recordings (same channels), with left/right events.
    base : EngineConfig
        Everything not searched (order, derivative, regularisation, decision stage).
    space : SearchSpace
        The grid (defaults: :class:`SearchSpace`).
    score_span : (pre_s, post_s)
        Span (relative to each cue) of the windows every candidate is scored on.
    progress : callable, optional
        ``progress(what, done, total)`` after each (window, band).

    Returns
    -------
    SearchResult
    """
    space = space or SearchSpace()
    blocks = [(c, w, b) for c in space.channel_sets for w in space.windows for b in space.bands]
    out: list[Candidate] = []
    with threadpool_limits(1):
        for i, (chans, win, band) in enumerate(blocks):
            eng = with_dsp(base, win, band)
            recs = [select(r, CHANNEL_SETS[chans]) for r in recordings]
            w = all_windows(recs, eng, space.stride)
            ys, gs = window_labels(recs, w, score_span[0], score_span[1])
            trained = {s: window_labels(recs, w, -s, s) for s in space.shifts}
            use = (ys >= 0) | np.any([t[0] >= 0 for t in trained.values()], axis=0)
            reference = mean_riemann(w.covs[use])
            x, valid = features(w.covs, "tangent", TangentSpace(reference))
            if not valid.all():
                raise ValueError(f"{int((~valid).sum())} windows are not positive definite")
            # Folds over trials of the score span; every shift trains on the same training trials.
            scored = np.flatnonzero(ys >= 0)
            folds = grouped_folds(ys[scored], gs[scored], space.folds, space.seed)
            for shift in space.shifts:
                yt, gt = trained[shift]
                out += _svm_grid(x, yt, gt, ys, gs, scored, folds, chans, win, band, shift, space)
            if progress:
                progress(f"{chans} window {win} band {band[0]:g}-{band[1]:g}", i + 1, len(blocks))
    best = max(out, key=lambda c: c.score)
    return SearchResult(best, out)


def _svm_grid(
    x: np.ndarray, yt: np.ndarray, gt: np.ndarray, ys: np.ndarray, gs: np.ndarray,
    scored: np.ndarray, folds: list, chans: str, win: int, band: tuple[float, float], shift: float,
    space: SearchSpace,
) -> list[Candidate]:
    labelled = yt >= 0
    scale = 1.0 / (x.shape[1] * x[labelled].var())
    gammas = [(g * scale, f"{g:g} x scale") for g in space.gammas]
    points = [(c, g, lab) for c in space.Cs for g, lab in gammas]
    if space.study_point:
        points.append((0.1, 0.5, "study 0.5"))
    scores: dict[tuple[float, float, str], list[float]] = {p: [] for p in points}
    for tr, ev in split_windows(yt, gt, gs, scored, folds):
        d_tr, d_ev = _sq_dists(x[tr], x[tr]), _sq_dists(x[ev], x[tr])
        for gamma in {p[1] for p in points}:
            k_tr, k_ev = np.exp(-gamma * d_tr), np.exp(-gamma * d_ev)
            for p in points:
                if p[1] != gamma:
                    continue
                clf = SVC(kernel="precomputed", C=p[0]).fit(k_tr, yt[tr])
                scores[p].append(float(np.mean(clf.predict(k_ev) == ys[ev])))
    return [
        Candidate(chans, win, tuple(band), shift, float(c), float(g), lab, float(np.mean(s)) if s else 0.0, tuple(s))
        for (c, g, lab), s in scores.items()
    ]


# -- the decision policy's levels, chosen on out-of-fold probabilities ------------------------


@dataclass(frozen=True)
class PolicyGrid:
    """Evidence-policy settings searched by :func:`search_decision` (``reject = reject_ratio * commit``).

    ``max_false_per_min``: the most false directives per minute of clean rest a candidate may
    make in CV; among those the best directive accuracy wins (none: the fewest false ones).
    """

    commits: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0)
    rest_gates: tuple[float, ...] = (10.0, 0.0, -0.5, -1.0)
    reject_ratio: float = 0.3
    taus: tuple[float, ...] = (0.5, 1.0)
    dwells: tuple[float, ...] = (0.0, 0.25)
    refractory: tuple[float, ...] = (3.0,)
    max_false_per_min: float = 1.5
    # Cued spans (s after the cue) up to the labelled extent of a trial: EEGMMIDB's 4 s of action
    # and the 1 s after it that still labels windows (their 2-3 s hold the whole movement).
    cue_starts: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)
    cue_ends: tuple[float, ...] = (2.0, 2.5, 3.0, 4.0, 5.0)
    # Only spans that end at most this long after the cue are candidates: the answer goes out with
    # the chunk holding the first sample after the span, so a person never waits much longer.
    cue_latency_s: float = 3.0
    cue_rules: tuple[str, ...] = ("mean_log_odds", "vote")  # daemon.core.decision.CueRule, simplest first
    # The study stage's score threshold (delta), scored by its per-trial majority; the queue stays.
    thresholds: tuple[float, ...] = (0.5, 0.55, 0.6, 0.65, 0.7, 0.8)
    folds: int = 4
    stride: int = 4
    settle_s: float = 2.0


@dataclass(frozen=True)
class PolicyCandidate:
    commit: float
    reject: float
    rest_gate: float
    tau_s: float
    dwell_s: float
    refractory_s: float
    directive_accuracy: float
    false_per_min: float

    def settings(self) -> dict:
        return {"commit": self.commit, "reject": self.reject, "rest_gate": self.rest_gate, "tau_s": self.tau_s,
                "dwell_s": self.dwell_s, "refractory_s": self.refractory_s}


@dataclass
class DecisionSearch:
    best: PolicyCandidate
    candidates: list[PolicyCandidate]
    cue_span: tuple[float, float] = (0.5, 2.0)  # cued mode's span, chosen by CV accuracy
    cue_spans: dict[tuple[float, float], float] = field(default_factory=dict)  # span -> CV accuracy (cue_rule)
    cue_rule: CueRule = CueRule.MEAN_LOG_ODDS  # cued mode's rule, chosen with the span
    cue_rules: dict[str, float] = field(default_factory=dict)  # rule -> CV accuracy at its best span
    threshold: float | None = None  # the study stage's threshold, chosen by CV (None: not searched)
    thresholds: dict[float, float] = field(default_factory=dict)  # threshold -> CV per-trial accuracy

    def curve(self) -> list[dict]:
        """The operating curve over commit levels at the best tau / dwell / gap / refractory."""
        b = self.best
        pts = [c for c in self.candidates if (c.tau_s, c.dwell_s, c.refractory_s, c.rest_gate)
               == (b.tau_s, b.dwell_s, b.refractory_s, b.rest_gate)]
        return [{"commit": c.commit, "directive_accuracy": c.directive_accuracy,
                 "false_directives_per_min": c.false_per_min} for c in sorted(pts, key=lambda c: c.commit)]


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


@dataclass
class OutOfFold:
    """Out-of-fold [p_left, p_right, p_rest] of every ``stride``-th window, in time order, per
    held-out segment: (recording index, newest input sample per window, probabilities)."""

    segments: list[tuple[int, np.ndarray, np.ndarray]]
    fs: float  # window rate


def out_of_fold(recordings: Sequence, engine: EngineConfig, shift: float, folds: int = 4, stride: int = 4,
                settle_s: float = 2.0, train_stride: int = 8, prior: Prior | None = None) -> OutOfFold:
    """Two-stage probabilities of held-out blocks of consecutive trials and rest periods.

    Each fold fits the model (:func:`daemon.offline.training.fit_windows`, both stages, with the
    cross-subject ``prior`` if the final fit has one) on the other blocks' labelled windows
    (every ``train_stride``-th sample, as the final fit) and predicts every window of the
    held-out block, labelled or not, so the policy runs on a realistic stream. Other ways of
    fitting the rest stage: :func:`out_of_folds`.
    """
    c = RestStageCandidate()
    return out_of_folds(recordings, engine, shift, folds, stride, settle_s, train_stride, prior, (c,))[c]


def out_of_folds(recordings: Sequence, engine: EngineConfig, shift: float, folds: int = 4, stride: int = 4,
                 settle_s: float = 2.0, train_stride: int = 8, prior: Prior | None = None,
                 candidates: Sequence[RestStageCandidate] = (),
                 ) -> dict[RestStageCandidate, OutOfFold]:
    """:func:`out_of_fold` for several ways of fitting the rest stage at once (``candidates``; at
    most one rest branch among them). Per fold the reference and the left/right stage are fitted
    once; each candidate refits only the rest stage, on its windows and, with a ``rest_window``,
    on that branch (:func:`daemon.offline.training.with_rest_branch`).

    A candidate whose windows leave a fold without rest or intention windows to learn from (whole
    windows longer than the trials or rests, say) cannot be cross-validated: it is left out of
    the result."""
    from daemon.core.engine import make_tangent, model_evaluator
    from daemon.offline.training import (
        WindowSet,
        can_fit_rest_stage,
        fit_windows,
        with_rest_branch,
        with_rest_labels,
    )

    candidates = list(dict.fromkeys(candidates)) or [RestStageCandidate()]
    branches = {c.rest_window for c in candidates} - {None}
    if len(branches) > 1:
        raise ValueError("out_of_folds takes candidates of at most one rest branch")
    wide = RestStageCandidate(rest_window=next(iter(branches))).engine(engine) if branches else engine
    w, y, g = labelled_windows(recordings, wide, stride, shift, settle_s)
    own = w.covs[:, 0] if branches else w.covs  # the left/right features' covariances
    yr = {c: rest_stage_labels(recordings, w, y, c.windows, c.engine(engine)) for c in candidates}
    blocks = trial_blocks(g, folds)
    # Unlabelled windows belong to the block of the labelled window before them (after: at the start).
    lab_idx = np.flatnonzero(blocks >= 0)
    pos = np.clip(np.searchsorted(lab_idx, np.arange(len(blocks)), side="right") - 1, 0, len(lab_idx) - 1)
    fold_of = np.where(blocks >= 0, blocks, blocks[lab_idx[pos]])
    fs = engine.dsp.sfreq / stride
    every = max(1, train_stride // stride)
    segments: dict[RestStageCandidate, list] = {c: [] for c in candidates}
    channels = list(recordings[0].channels)
    for b in range(folds):
        tr = np.flatnonzero((fold_of != b) & (y >= 0))[::every]
        if not {0, 1, 2} <= set(np.unique(y[tr]).tolist()):
            continue
        te = np.flatnonzero(fold_of == b)
        first = fit_windows(WindowSet(own[tr], y[tr], g[tr]), channels, engine, prior=prior)
        for c in candidates:
            if c not in segments:
                continue
            labels = y[tr] if yr[c] is None else yr[c][tr]
            if not can_fit_rest_stage(labels):
                del segments[c]
                continue
            if c.rest_window is not None:
                res = with_rest_branch(first, w.covs[tr], labels, c.engine(engine))
                x, valid = features(w.covs[te], "tangent", make_tangent(res.model))
            else:
                res = first if yr[c] is None else with_rest_labels(first, labels)
                x, valid = features(own[te], "tangent", make_tangent(res.model))
            p = np.full((len(te), 3), np.nan)
            p[valid] = model_evaluator(res.model).predict_proba(x[valid])
            # Contiguous runs of held-out windows of one recording.
            cut = np.flatnonzero((np.diff(te) != 1) | (np.diff(w.recording[te]) != 0)) + 1
            for seg in np.split(np.arange(len(te)), cut):
                i = te[seg]
                segments[c].append((int(w.recording[i[0]]), w.sample[i], p[seg]))
    return {c: OutOfFold(segments[c], fs) for c in candidates if c in segments}


def search_decision(recordings: Sequence, engine: EngineConfig, shift: float, grid: PolicyGrid | None = None,
                    oof: OutOfFold | None = None, cue_offset_s: float = 0.0,
                    prior: Prior | None = None) -> DecisionSearch:
    """Choose the evidence policy's levels, the cued span and rule and the study stage's
    threshold by CV inside the training recordings.

    Every candidate runs :class:`daemon.core.decision.EvidencePolicy` (the live code) over the
    out-of-fold probabilities; directives are scored by :mod:`daemon.offline.outcomes` against
    the held-out segment's trials and clean rest. The cued span and rule are chosen on the same
    probabilities, the span counted from ``cue_offset_s`` after each left/right event (the
    live cue: 0 when the left/right markers are the cues, the go delay when go markers are). The
    study stage's threshold is scored by its per-trial majority (:func:`_score_study`) with the
    configured queue, taken at the window rate over the same span of time.
    """
    from daemon.core.decision import effective
    from daemon.offline.outcomes import clean_rest_of, trials_of

    grid = grid or PolicyGrid()
    oof = oof or out_of_fold(recordings, engine, shift, grid.folds, grid.stride, grid.settle_s, prior=prior)
    segs = []
    for k, samples, p in oof.segments:
        rec = recordings[k]
        t = samples / rec.sfreq
        a, b = float(t[0]), float(t[-1])
        trials = [tr for tr in trials_of(rec) if a <= tr.onset < b]
        rest = [(max(a, x), min(b, y)) for x, y in clean_rest_of(rec, grid.settle_s) if min(b, y) > max(a, x)]
        segs.append((t, p, trials, rest, b - a))
    points = [(tau, dwell, refr, gate, commit) for tau in grid.taus for dwell in grid.dwells
              for refr in grid.refractory for gate in grid.rest_gates for commit in grid.commits]
    out = [_score_policy(segs, oof.fs, grid.reject_ratio * commit, commit, gate, tau, dwell, refr)
           for tau, dwell, refr, gate, commit in points]
    rules = [CueRule(r) for r in grid.cue_rules]
    cued = {(r, (a, b)): _score_cued(segs, (cue_offset_s + a, cue_offset_s + b), r) for r in rules
            for a in grid.cue_starts for b in grid.cue_ends if a < b <= grid.cue_latency_s}
    if not cued:
        raise ValueError(f"no cued span of the grid ends within the latency budget of {grid.cue_latency_s:g} s")
    # ties: the earlier answer, then the rule listed first
    cue_rule, cue_span = max(cued, key=lambda k: (cued[k], -k[1][1], -k[1][0], -rules.index(k[0])))
    spans = {span: v for (r, span), v in cued.items() if r is cue_rule}
    best = max(out, key=lambda c: policy_rank(c, grid.max_false_per_min))
    d = effective(engine.decision)
    queue = max(1, round(d.queue * oof.fs / engine.dsp.sfreq))  # the same span of time at the window rate
    thresholds = {th: _score_study(segs, th, queue, d.majority, shift) for th in grid.thresholds}
    # ties: the threshold nearest the configured one, then the lower
    threshold = max(thresholds, key=lambda th: (thresholds[th], -abs(th - d.threshold), -th))
    return DecisionSearch(best, out, cue_span, spans, cue_rule,
                          {r.value: max(v for (q, _), v in cued.items() if q is r) for r in rules},
                          threshold, thresholds)


def policy_rank(c: PolicyCandidate, max_false_per_min: float) -> tuple:
    """Preference order of policy candidates (higher is better): those within ``max_false_per_min``
    first, by directive accuracy, then fewer false directives; the others by fewer false
    directives, then accuracy."""
    if c.false_per_min <= max_false_per_min:
        return (True, c.directive_accuracy, -c.false_per_min)
    return (False, -c.false_per_min, c.directive_accuracy)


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


def rest_stage_candidates(engine: EngineConfig) -> tuple[RestStageCandidate, ...]:
    """The default candidates, simplest first: every labelled window, then whole windows, of the
    left/right features; then whole windows of a branch one second shorter than the left/right
    window (when that leaves at least 1 s), whose rest stage sees a movement's onset a second earlier."""
    out = [RestStageCandidate(RestWindows.LABELLED), RestStageCandidate(RestWindows.WHOLE)]
    second = int(round(engine.dsp.sfreq))
    if len(engine.branches) == 1 and engine.dsp.rest_band is None and engine.features.window - second >= second:
        out.append(RestStageCandidate(RestWindows.WHOLE, engine.features.window - second))
    return tuple(out)


def choose_rest_stage(recordings: Sequence, engine: EngineConfig, shift: float, grid: PolicyGrid | None = None,
                      cue_offset_s: float = 0.0, prior: Prior | None = None,
                      candidates: Sequence[RestStageCandidate] | None = None,
                      ) -> tuple[DecisionSearch, RestStageCandidate, list[dict]]:
    """:func:`search_decision` for each way the rest stage may learn (:class:`RestStageCandidate`,
    default :func:`rest_stage_candidates`); the one whose best policy ranks highest
    (:func:`policy_rank`) wins, ties to the earlier (simpler) candidate.

    Candidates of one rest branch share each fold's reference and left/right fit
    (:func:`out_of_folds`). The left/right stage is the same for all of them, so the cued choice
    is the same; what is compared is the self-paced operating point. Returns the winning search,
    the winning candidate, and per candidate its best CV point.
    """
    grid = grid or PolicyGrid()
    candidates = tuple(candidates or rest_stage_candidates(engine))
    found: dict[RestStageCandidate, DecisionSearch] = {}
    for rw in dict.fromkeys(c.rest_window for c in candidates if c.rest_window is not None) or [None]:
        group = [c for c in candidates if c.rest_window in (None, rw)]
        oofs = out_of_folds(recordings, engine, shift, grid.folds, grid.stride, grid.settle_s, prior=prior,
                            candidates=[c for c in group if c not in found])
        for c, oof in oofs.items():
            found[c] = search_decision(recordings, c.engine(engine), shift, grid, oof, cue_offset_s, prior)
    if not found:
        raise ValueError("no way of fitting the rest stage leaves rest and intention windows in every fold")
    best = max(found, key=lambda c: policy_rank(found[c].best, grid.max_false_per_min))
    table = [{**c.describe(engine.dsp.sfreq), "chosen": c == best,
              **({"cv_directive_accuracy": found[c].best.directive_accuracy,
                  "cv_false_directives_per_min": found[c].best.false_per_min} if c in found
                 else {"skipped": "a fold has no rest or no intention windows of this kind"})} for c in candidates]
    return found[best], best, table


def _score_policy(segs: list, fs: float, reject: float, commit: float, gate: float, tau: float, dwell: float,
                  refr: float) -> PolicyCandidate:
    """Run the live evidence policy over each held-out segment and pool the outcome counts."""
    from daemon.core.decision import EvidencePolicy
    from daemon.offline.outcomes import Event, outcomes

    n = correct = false = 0
    rest_min = 0.0
    for t, p, trials, rest, dur in segs:
        pol = EvidencePolicy(fs, tau, reject, commit, dwell, refr, gate)
        events = [Event(float(t[j]), side) for j, side in pol.commits(p[:, :2], p[:, 2])]
        o = outcomes(events, trials, rest, dur)
        n += o["n_trials"]
        correct += o["n_correct"]
        false += o["n_false_directives"]
        rest_min += o["clean_rest_min"]
    return PolicyCandidate(commit, reject, gate, tau, dwell, refr, correct / n if n else 0.0,
                           false / rest_min if rest_min else float("inf"))


def _score_study(segs: list, threshold: float, queue: int, majority: float, shift: float) -> float:
    """The study's per-trial accuracy of a threshold: the live decision stage over each held-out
    segment's left/right probabilities, and per trial the majority of its decisions in the
    labelled span (onset + ``shift`` to end + ``shift``: ``intentd evaluate``'s
    ``decision_accuracy``, :func:`daemon.offline.outcomes.majority_verdict`); undecided = wrong.
    The stage runs in batch (:meth:`DecisionStage.labels`, equal to its live ``step``)."""
    from daemon.core.decision import SIDES, DecisionStage
    from daemon.offline.outcomes import majority_verdict

    n = correct = 0
    for t, p, trials, _, _ in segs:
        codes = DecisionStage(threshold, queue, majority).labels(p[:, :2])
        for tr in trials:
            m = (t >= tr.onset + shift) & (t < tr.end + shift) & (codes >= 0)
            n += 1
            correct += int(majority_verdict(codes[m]) == SIDES.index(tr.side))
    return correct / n if n else 0.0


def _score_cued(segs: list, span: tuple[float, float], rule: CueRule) -> float:
    """Cued-mode accuracy of a span (s after each trial's onset) and rule: per trial, the live
    answer (:func:`daemon.core.decision.policy.cue_answer`) from its windows in the span."""
    from daemon.core.decision.policy import cue_answer

    n = correct = 0
    for t, p, trials, _, _ in segs:
        for tr in trials:
            m = (t >= tr.onset + span[0]) & (t <= tr.onset + span[1]) & np.isfinite(p[:, 0])
            n += 1
            if m.any():
                e = cue_answer(p[m, :2], rule)
                correct += int(e != 0 and (e > 0) == (tr.side == "right"))
    return correct / n if n else 0.0


def compare_rest_structures(recordings: Sequence, engine: EngineConfig, shift: float, folds: int = 4,
                            stride: int = 16, settle_s: float = 2.0) -> dict[str, float]:
    """Grouped-CV balanced accuracy (left / right / rest) of a 3-class SVM and of two stages
    (rest-vs-intention, then left/right) on the same tangent vectors, C and gamma.

    Folds hold out blocks of consecutive trials and rest periods (:func:`trial_blocks`);
    predictions are the SVMs' own (no calibration), so both structures are compared as classifiers.
    """
    from sklearn.metrics import balanced_accuracy_score

    w, y, g = labelled_windows(recordings, engine, stride, shift, settle_s)
    keep = y >= 0
    covs, y, g = w.covs[keep], y[keep], g[keep]
    x, _ = features(covs, "tangent", TangentSpace(mean_riemann(covs)))
    gamma = engine.classifier.gamma
    gamma = 1.0 / (x.shape[1] * x.var()) if gamma == "scale" else float(gamma)
    c = engine.classifier.C
    blocks = trial_blocks(g, folds)
    pred3, pred2, truth = [], [], []
    for b in range(folds):
        tr, te = np.flatnonzero(blocks != b), np.flatnonzero(blocks == b)
        if len(te) == 0 or len(np.unique(y[tr])) < 3:
            continue
        k_tr, k_te = np.exp(-gamma * _sq_dists(x[tr], x[tr])), np.exp(-gamma * _sq_dists(x[te], x[tr]))
        pred3.append(SVC(kernel="precomputed", C=c).fit(k_tr, y[tr]).predict(k_te))
        rest = SVC(kernel="precomputed", C=c).fit(k_tr, (y[tr] == 2).astype(int)).predict(k_te)
        it = np.flatnonzero(y[tr] < 2)
        lr = SVC(kernel="precomputed", C=c).fit(k_tr[np.ix_(it, it)], y[tr][it]).predict(k_te[:, it])
        pred2.append(np.where(rest == 1, 2, lr))
        truth.append(y[te])
    t = np.concatenate(truth)
    return {"three_class": float(balanced_accuracy_score(t, np.concatenate(pred3))),
            "two_stage": float(balanced_accuracy_score(t, np.concatenate(pred2)))}


REST_BANDS: tuple[tuple[float, float] | None, ...] = (None, (8.0, 30.0), (4.0, 40.0))  # intentd train --rest-bands 8-30,4-40


@dataclass
class RestBandChoice:
    """The rest stage's band chosen by :func:`choose_rest_band` and each candidate's fold AUCs."""

    band: tuple[float, float] | None  # None: the left/right classifier's features
    fold_auc: dict[tuple[float, float] | None, tuple[float, ...]]

    def table(self) -> list[dict]:
        return [{"rest_band": None if b is None else list(b), "cv_auc": float(np.mean(a)) if a else None,
                 "fold_auc": list(a)} for b, a in self.fold_auc.items()]


def choose_rest_band(recordings: Sequence, engine: EngineConfig, shift: float,
                     bands: Sequence[tuple[float, float] | None] = REST_BANDS, folds: int = 4, stride: int = 16,
                     settle_s: float = 2.0) -> RestBandChoice:
    """The rest stage's own band, by grouped CV of rest-vs-intention detection.

    Each candidate (``None``: the left/right classifier's band, as a model without
    ``dsp.rest_band``) is scored by the area under the ROC curve of the held-out decision values of
    the rest stage's classifier (:func:`daemon.core.classifier.staged.rest_classifier`) on
    clean rest against intention windows, over folds of blocks of consecutive trials and rest
    periods, the tangent reference fitted on the training side. A band replaces the simpler
    choice (candidates in order, ``None`` first) only when its mean fold-wise gain exceeds one
    standard error of those gains.
    """
    from sklearn.metrics import roc_auc_score

    from daemon.core.classifier.staged import rest_classifier

    fold_auc: dict = {}
    for band in bands:
        own = engine if band is None else with_dsp(engine, engine.features.window, band)
        cfg = rest_classifier(engine.model_copy(update={"dsp": engine.dsp.model_copy(update={"rest_band": band})}))
        w, y, g = labelled_windows(recordings, own, stride, shift, settle_s)
        keep = y >= 0
        covs, y, g = w.covs[keep], y[keep], g[keep]
        blocks = trial_blocks(g, folds)
        scores = []
        for b in range(folds):
            tr, te = blocks != b, blocks == b
            if not (te.any() and len(np.unique(y[te] == 2)) == 2 and len(np.unique(y[tr] == 2)) == 2):
                continue
            x, _ = features(covs, "tangent", TangentSpace(mean_riemann(covs[tr])))
            svc = SVC(kernel="rbf", C=cfg.C, gamma=cfg.gamma).fit(x[tr], (y[tr] == 2).astype(int))
            scores.append(float(roc_auc_score(y[te] == 2, svc.decision_function(x[te]))))
        fold_auc[band] = tuple(scores)
    chosen = bands[0]
    for band in bands[1:]:
        a, c = fold_auc[band], fold_auc[chosen]
        if len(a) != len(c) or len(a) < 2:
            continue
        gain, se = fold_gain(a, c)
        if gain - se > 0:
            chosen = band
    return RestBandChoice(chosen, fold_auc)
