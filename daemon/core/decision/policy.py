"""The decision policy of one stream: per-sample decisions and directives, self-paced or cued.

:class:`DecisionPolicy` composes the study's :class:`~daemon.core.decision.stage.DecisionStage` or the
:class:`~daemon.core.decision.evidence.EvidencePolicy` with the mode (docs/decision.md):

- self-paced: a directive whenever the policy commits. The study policy commits when the vote's
  label changes to a side (the first ``ok`` of a run of decisions naming that side);
- cued: exactly one directive per cue, issued at the first output sample later than
  ``t_cue + cue_span_s[1]``, from the samples whose time lies in ``t_cue + cue_span_s``; nothing
  between cues. The study policy answers with the queue's majority at the span's end (the
  study's online protocol), the evidence policy by its ``cue_rule`` (:func:`cue_answer`): the
  sign of the span's mean log(p_right / p_left), or the side most samples favour; ``Side.NONE``
  below ``cue_reject`` or without a valid sample.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from daemon.config.engine import DecisionConfig
from daemon.core.decision.directive import Directive
from daemon.core.decision.evidence import EvidencePolicy, logit
from daemon.core.decision.stage import DecisionOutput, DecisionStage
from daemon.core.decision.vocab import SIDES, CueRule, Mode, Policy, Reason, Side, cue_kind

MAX_PENDING_CUES = 64  # a flood of markers cannot grow memory; the oldest are dropped (counted)
LEVELS = ("threshold", "tau_s", "reject", "commit", "rest_gate", "dwell_s", "refractory_s", "cue_span_s", "cue_rule")
DEFAULT_LEVELS = {"threshold": 0.6, "tau_s": 0.5, "reject": 0.2, "commit": 1.0, "rest_gate": 10.0, "dwell_s": 0.25,
                  "refractory_s": 3.0, "cue_span_s": (0.5, 2.0), "cue_rule": "mean_log_odds"}


def effective(decision: DecisionConfig, model_decision: DecisionConfig | None = None) -> DecisionConfig:
    """``decision`` with every unset (null) level, threshold and cue span taken from the model's
    decision settings (chosen by CV at training), else from :data:`DEFAULT_LEVELS`."""
    fill = {}
    for k in LEVELS:
        if getattr(decision, k) is None:
            own = getattr(model_decision, k) if model_decision is not None else None
            fill[k] = own if own is not None else DEFAULT_LEVELS[k]
    return decision.model_copy(update=fill) if fill else decision


def cue_answer(p: np.ndarray, rule: CueRule) -> float:
    """Signed evidence of a cue's span from its valid samples' [p_left, p_right] rows (> 0: right).

    ``mean_log_odds``: mean log(p_right / p_left); ``vote``: 2 f - 1, with f the fraction of
    samples with p_right > p_left.
    """
    if rule is CueRule.VOTE:
        return float(2.0 * np.mean(p[:, 1] > p[:, 0]) - 1.0)
    return float(np.mean(logit(p[:, 1]) - logit(p[:, 0]))) / 2.0


def resolve_policy(decision: DecisionConfig, has_rest: bool) -> Policy:
    """``auto`` -> ``evidence`` with a rest stage, ``study`` for a binary model."""
    p = Policy(decision.policy)
    if p is Policy.AUTO:
        return Policy.EVIDENCE if has_rest else Policy.STUDY
    return p


@dataclass(frozen=True)
class _Sample:
    t: float
    p: np.ndarray | None  # [p_left, p_right] or None (abstention)
    label: Side


class DecisionPolicy:
    """Per output sample: one :class:`DecisionOutput` and the directives it commits.

    Parameters
    ----------
    decision : DecisionConfig
        Unset evidence levels come from ``model_decision``, else the defaults (:func:`effective`).
    fs : float
        Output rate (the model rate).
    has_rest : bool
        Whether the model supplies p(rest) (decides ``policy: auto``).
    model_decision : DecisionConfig, optional
        The model's own decision settings.
    """

    def __init__(self, decision: DecisionConfig, fs: float, has_rest: bool,
                 model_decision: DecisionConfig | None = None) -> None:
        decision = effective(decision, model_decision)
        self.config = decision
        self.fs = fs
        self.policy = resolve_policy(decision, has_rest)
        self.mode = Mode(decision.mode)
        self.cue_rule = CueRule(decision.cue_rule)
        d = decision
        self.stage = DecisionStage(d.threshold, d.queue, d.majority)
        self.evidence = (
            EvidencePolicy(fs, d.tau_s, d.reject, d.commit, d.dwell_s, d.refractory_s, d.rest_gate)
            if self.policy is Policy.EVIDENCE else None
        )
        start, end = d.cue_span_s
        self.span = (float(start), float(end))
        self.history: deque[_Sample] = deque(maxlen=int(math.ceil((end + 1.0) * fs)) + 1)
        self.pending: list[tuple[float, str]] = []
        self.dropped_cues = 0
        self._last_label = Side.NONE
        self._first_vote = [None, None]
        self.n = 0
        self.study_labels: list[Side] | None = None  # see record_study

    def record_study(self) -> list[Side]:
        """From now on, append the study stage's per-sample label (threshold, queue, vote) to the
        returned list, whatever the policy: the evaluation scores the study's decision accuracy of
        a model whose live policy is the evidence policy from the same run."""
        self.study_labels = []
        return self.study_labels

    def reset(self) -> None:
        """After a gap: no decision or commit from data before it (pending cues stay)."""
        self.stage.reset()
        if self.evidence is not None:
            self.evidence.reset()
        self._last_label = Side.NONE
        self._first_vote = [None, None]

    def cue(self, label: str, t: float) -> bool:
        """Register a cue at source time ``t``; False (and ignored) when the label is no cue."""
        if self.mode is not Mode.CUED or cue_kind(label) is None:
            return False
        self.pending.append((float(t), label))
        self.pending.sort(key=lambda c: c[0])
        while len(self.pending) > MAX_PENDING_CUES:
            self.pending.pop(0)
            self.dropped_cues += 1
        return True

    def pending_cues(self) -> list[tuple[float, str]]:
        """The cues still waiting for their answer, as (t, label): a policy that replaces this
        one takes them over (:meth:`cue`), so a reload answers every cue exactly once."""
        return list(self.pending)

    def step(self, p: np.ndarray | None, p_rest: float, abstain: Reason | None, position: int,
             t: float) -> tuple[DecisionOutput, list[Directive]]:
        self.n += 1
        if self.evidence is not None:
            out, commit = self.evidence.step(p, p_rest, abstain, position, t)
            if self.study_labels is not None:
                self.study_labels.append(self.stage.step(p, abstain).label)
        else:
            out = self.stage.step(p, abstain)
            commit = self._study_commit(out, position, t)
            if self.study_labels is not None:
                self.study_labels.append(out.label)
        directives: list[Directive] = []
        if self.mode is Mode.SELF_PACED:
            if commit is not None:
                directives.append(commit)
            return out, directives
        self.history.append(_Sample(t, None if p is None or abstain is not None else np.asarray(p[:2]), out.label))
        end = self.span[1]
        while self.pending and t > self.pending[0][0] + end:
            t_cue, label = self.pending.pop(0)
            directives.append(self._answer(t_cue, label, position, t))
        return out, directives

    def _study_commit(self, out: DecisionOutput, position: int, t: float) -> Directive | None:
        for s in (0, 1):
            votes = (out.votes_left, out.votes_right)[s]
            if votes == 0:
                self._first_vote[s] = None
            elif self._first_vote[s] is None:
                self._first_vote[s] = self.n
        label, self._last_label = self._last_label, out.label
        if out.label is Side.NONE or out.label == label:
            return None
        s = SIDES.index(out.label)
        votes = (out.votes_left, out.votes_right)[s]
        first = self._first_vote[s] if self._first_vote[s] is not None else self.n
        prob = None if out.p_left is None else (out.p_left, out.p_right)[s]
        return Directive(out.label, prob, votes / self.stage.q, (self.n - first) / self.fs, position, t=t)

    def _answer(self, t_cue: float, label: str, position: int, t: float) -> Directive:
        a, b = t_cue + self.span[0], t_cue + self.span[1]
        inside = [h for h in self.history if a <= h.t <= b]
        valid = [h.p for h in inside if h.p is not None]
        none = Directive(Side.NONE, None, 0.0, b - a, position, label, t_cue, t)
        if self.policy is Policy.STUDY:
            if not inside or inside[-1].label is Side.NONE:
                return none
            side = inside[-1].label
            s = SIDES.index(side)
            prob = float(np.mean([v[s] for v in valid])) if valid else None
            return Directive(side, prob, float(self.stage.votes[s]) / self.stage.q, b - a, position, label, t_cue, t)
        if not valid:
            return none
        pv = np.array(valid)
        e = cue_answer(pv, self.cue_rule)  # signed evidence: mean log-odds or vote margin
        if abs(e) < self.config.cue_reject or e == 0.0:
            return Directive(Side.NONE, None, abs(e), b - a, position, label, t_cue, t)
        s = int(e > 0)
        return Directive(SIDES[s], float(np.mean(pv[:, s])), abs(e), b - a, position, label, t_cue, t)
