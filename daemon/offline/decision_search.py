"""The decision policy's levels, the cued span and rule and the study stage's threshold, chosen on
out-of-fold probabilities.

The model is fitted fold by fold (:func:`out_of_folds`: both stages, the cross-subject prior
if the final fit has one) and predicts every window of the held-out block of consecutive trials
and rest periods. The live decision code then runs over those probabilities
(:class:`daemon.core.decision.EvidencePolicy`, the cued answer, the study's
:class:`~daemon.core.decision.DecisionStage`), and :mod:`daemon.offline.outcomes` scores what it
would have published (:func:`search_decision`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from daemon.config.engine import EngineConfig
from daemon.core.decision import SIDES, DecisionStage, EvidencePolicy, effective
from daemon.core.decision.policy import cue_answer
from daemon.core.decision.vocab import CueRule
from daemon.core.engine import features, make_tangent, model_evaluator
from daemon.offline.fitting import (
    WindowSet,
    can_fit_rest_stage,
    fit_windows,
    with_rest_branch,
    with_rest_labels,
)
from daemon.offline.outcomes import Event, clean_rest_of, majority_verdict, outcomes, trials_of
from daemon.offline.prior import Prior
from daemon.offline.windows import (
    RestStageCandidate,
    labelled_windows,
    rest_stage_labels,
    trial_blocks,
)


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


@dataclass
class OutOfFold:
    """Out-of-fold [p_left, p_right, p_rest] of every ``stride``-th window, in time order, per
    held-out segment: (recording index, newest input sample per window, probabilities)."""

    segments: list[tuple[int, np.ndarray, np.ndarray]]
    fs: float  # window rate


def out_of_fold(recordings: Sequence, engine: EngineConfig, shift: float, folds: int = 4, stride: int = 4,
                settle_s: float = 2.0, train_stride: int = 8, prior: Prior | None = None) -> OutOfFold:
    """Two-stage probabilities of held-out blocks of consecutive trials and rest periods.

    Each fold fits the model (:func:`daemon.offline.fitting.fit_windows`, both stages, with the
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
    on that branch (:func:`daemon.offline.fitting.with_rest_branch`).

    A candidate whose windows leave a fold without rest or intention windows to learn from (whole
    windows longer than the trials or rests, say) cannot be cross-validated: it is left out of
    the result."""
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


def _score_policy(segs: list, fs: float, reject: float, commit: float, gate: float, tau: float, dwell: float,
                  refr: float) -> PolicyCandidate:
    """Run the live evidence policy over each held-out segment and pool the outcome counts."""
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
    n = correct = 0
    for t, p, trials, _, _ in segs:
        for tr in trials:
            m = (t >= tr.onset + span[0]) & (t <= tr.onset + span[1]) & np.isfinite(p[:, 0])
            n += 1
            if m.any():
                e = cue_answer(p[m, :2], rule)
                correct += int(e != 0 and (e > 0) == (tr.side == "right"))
    return correct / n if n else 0.0
