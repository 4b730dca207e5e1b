"""Streaming evaluation: a held-out recording through the live daemon's per-stream code, scored.

The full-speed path feeds wire-encoded chunks to :class:`daemon.service.stream_session.StreamSession`
(the object the daemon runs per stream: channel map, seq bookkeeping, :class:`StreamEngine`).
The real-time path (:mod:`daemon.apps.zenoh_eval`) publishes the same chunks over Zenoh to an
in-process daemon and collects its decisions. Both produce a :class:`Trace`; :func:`score` turns a
trace into the summary.

Definitions (per recording; spans relative to each left/right cue, ``span=(pre_s, post_s)``):

- ``sample_accuracy``: over predictions (p not NaN) whose newest sample lies in a trial span,
  the fraction whose argmax is the trial's label.
- ``decision_accuracy``: per trial, the majority label of the study's decisions (threshold,
  queue, vote) that are not ``none`` within the span; a trial without one counts as wrong. The
  study stage runs over the live engine's probabilities whatever the live policy
  (:attr:`Streamed.study`), so the figure means the same for a model whose policy is the
  evidence policy; that policy's own answers are scored as directives
  (:mod:`daemon.offline.outcomes`). Scored on :attr:`Streamed.published` (and over Zenoh), it is
  the published labels' figure: the live policy's.
- ``time_to_first_correct_s``: from the cue to the first decision equal to the trial's label
  (within the span), median over trials that have one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from daemon.config.engine import DecisionConfig
from daemon.core.classifier.base import CLASSES
from daemon.core.decision import Directive, Policy, cue_kind
from daemon.core.model import Model
from daemon.datasets import Recording, recording_description
from daemon.offline.labelling import cue_labels
from daemon.offline.outcomes import Event, majority_verdict
from daemon.service.stream_session import StreamSession
from daemon.wire import StreamInfo, decode_chunk, encode_chunk

LABEL_CODE = {"left": 0, "right": 1, "none": -1}


@dataclass
class Trace:
    """Outputs of a streaming run, one row per output: newest input sample, p_right, label."""

    seq: np.ndarray  # (m,) int, newest input sample index
    p_right: np.ndarray  # (m,) float, NaN when abstaining
    decision: np.ndarray  # (m,) int, 0 left, 1 right, -1 none

    @staticmethod
    def empty() -> Trace:
        return Trace(np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64))


def stream_info_of(recording: Recording, stream: str = "eval", dtype: str = "float32") -> StreamInfo:
    """Description of a recording streamed in microvolts (same fields as a replay source)."""
    return recording_description(recording, stream, dtype)


@dataclass
class Streamed:
    """A streaming run: per-sample and published traces, and every directive issued.

    ``samples`` and ``published`` carry the live policy's labels; ``study`` is ``samples`` with
    the study stage's labels (threshold, queue, vote) over the same probabilities, the ones the
    module's ``decision_accuracy`` is defined on (equal to ``samples`` under the study policy).
    """

    samples: Trace
    published: Trace
    directives: list[Directive]
    policy: Policy  # the policy the engine resolved (auto -> evidence or study)
    study: Trace

    def events(self) -> list[Event]:
        """The directives as outcome events (times from the recording's first sample)."""
        return [Event(d.t, d.side, d.t_cue) for d in self.directives]


def stream_full_speed(
    model: Model,
    recording: Recording,
    chunk: int = 16,
    decision: DecisionConfig | None = None,
    dtype: str = "float32",
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Trace, Trace]:
    """Feed the recording chunk by chunk to a StreamSession as fast as possible.

    Chunks go through the wire encoding (``dtype``) like on the bus.

    Returns
    -------
    samples : Trace
        Every model-rate output.
    published : Trace
        The output the daemon publishes per chunk (its newest sample), as over Zenoh.
    """
    run = stream_run(model, recording, chunk, decision, dtype, progress)
    return run.samples, run.published


def stream_run(
    model: Model,
    recording: Recording,
    chunk: int = 16,
    decision: DecisionConfig | None = None,
    dtype: str = "float32",
    progress: Callable[[int, int], None] | None = None,
) -> Streamed:
    """:func:`stream_full_speed` that also collects the directives.

    In cued mode (``decision.mode``) every left/right event of the recording is given to the
    engine as a cue (its label, at its onset) before the chunk that holds it, as the daemon
    does with the stream's markers.
    """
    info = stream_info_of(recording, dtype=dtype)
    decision = decision or model.engine.decision
    session = StreamSession("eval", model, decision)
    session.on_info(info)
    directives: list[Directive] = []
    session.engine.on_directive = directives.append
    study = session.engine.policy.record_study()
    cues = sorted((e.onset, e.label) for e in recording.events if cue_kind(e.label) is not None)
    ratio = recording.sfreq / model.engine.dsp.sfreq
    s_seq, s_p, s_d, p_seq, p_p, p_d = [], [], [], [], [], []
    n = recording.n_samples
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        while cues and cues[0][0] < b:
            onset, label = cues.pop(0)
            session.engine.cue(label, onset / recording.sfreq)
        c = decode_chunk(encode_chunk(recording.data[a:b], a, a / recording.sfreq, info.desc_id, dtype))
        out = session.on_chunk(c, time.time())
        if out is None or not out.outputs:
            continue
        m = len(out.outputs)
        if ratio == 1.0:  # one output per input sample (the newest m if fewer came out)
            pos = np.arange(b - m, b)
        else:  # resampling: the k-th output of the chunk ~ input sample a + (k+1) * ratio - 1
            pos = np.minimum(a + np.round((np.arange(m) + 1) * ratio).astype(np.int64) - 1, b - 1)
        s_seq.append(pos)
        s_p.append(out.proba[:, 1])
        s_d.append(np.array([LABEL_CODE[o.label] for o in out.outputs]))
        if out.decision is not None:
            d = out.decision
            p_seq.append(d.seq)
            p_p.append(np.nan if d.p_right is None else d.p_right)
            p_d.append(LABEL_CODE[d.label])
        if progress:
            progress(b, n)
    samples = Trace(np.concatenate(s_seq), np.concatenate(s_p), np.concatenate(s_d)) if s_seq else Trace.empty()
    published = Trace(np.array(p_seq, np.int64), np.array(p_p, float), np.array(p_d, np.int64))
    if len(study) != len(samples.seq):  # the policy steps once per output: study[k] is output k's
        raise RuntimeError(f"the study stage gave {len(study)} labels for {len(samples.seq)} outputs")
    study_codes = np.array([LABEL_CODE[label] for label in study], np.int64)
    return Streamed(samples, published, directives, session.engine.policy.policy,
                    Trace(samples.seq, samples.p_right, study_codes))


def labelled_span(model: Model) -> tuple[float, float]:
    """The scored span of each cue (pre_s, post_s) of ``model``'s training labelling, the span
    its ``decision_accuracy`` is defined on; (0, 0), the cue span, without one."""
    lab = model.provenance.get("labelling", {})
    return float(lab.get("pre_s", 0.0)), float(lab.get("post_s", 0.0))


def trial_verdicts(decision: np.ndarray, trial: np.ndarray, recording: Recording) -> list[tuple[int, int]]:
    """Per left/right trial in cue order, (true class, verdict): the verdict is the majority of
    the trial's committed decisions (``decision`` codes >= 0 of outputs whose ``trial`` id is the
    trial's), a tie going to the last one, and 2 (``none``) without any. ``decision_accuracy``
    is the fraction with verdict == truth: a trial without a decision counts as wrong."""
    truths = [CLASSES.index(e.label) for e in recording.events if e.label in CLASSES]
    out = []
    for k, truth in enumerate(truths):
        verdict = majority_verdict(decision[(trial == k) & (decision >= 0)])
        out.append((truth, 2 if verdict is None else verdict))
    return out


def score(trace: Trace, recording: Recording, span: tuple[float, float] = (0.0, 0.0)) -> dict:
    """Summary of a trace against the recording's cues (see the module docstring)."""
    labels, trials = cue_labels(recording.n_samples, recording.events, recording.sfreq, span[0], span[1])
    seq = np.clip(trace.seq, 0, recording.n_samples - 1)
    y, tr = labels[seq].astype(np.int64), trials[seq]
    predicted = np.isfinite(trace.p_right)
    use = (y >= 0) & predicted
    pred = (trace.p_right[use] > 0.5).astype(np.int64)
    conf = np.zeros((2, 2), dtype=np.int64)
    np.add.at(conf, (y[use], pred), 1)
    cue_onsets = [e.onset for e in recording.events if e.label in CLASSES]
    verdicts = trial_verdicts(trace.decision, tr, recording)
    dec_conf = np.zeros((2, 3), dtype=np.int64)  # true x (left, right, none)
    latencies, correct = [], 0
    for k, (onset, (truth, verdict)) in enumerate(zip(cue_onsets, verdicts, strict=True)):
        dec_conf[truth, verdict] += 1
        correct += int(verdict == truth)
        m = tr == k
        hit = np.flatnonzero(trace.decision[m] == truth)
        if hit.size:
            latencies.append((int(seq[m][hit[0]]) - onset) / recording.sfreq)
    n_trials = len(cue_onsets)
    return {
        "sample_accuracy": float(np.mean(pred == y[use])) if use.any() else float("nan"),
        "decision_accuracy": correct / n_trials if n_trials else float("nan"),
        "n_trials": n_trials,
        "n_predictions": int(predicted.sum()),
        "n_scored_samples": int(use.sum()),
        "n_outputs": int(len(trace.seq)),
        "span_s": list(span),
        "confusion": {"labels": list(CLASSES), "matrix": conf.tolist()},
        "decision_confusion": {"rows": list(CLASSES), "cols": [*CLASSES, "none"], "matrix": dec_conf.tolist()},
        "undecided_trials": int(dec_conf[:, 2].sum()),
        "time_to_first_correct_s": float(np.median(latencies)) if latencies else None,
        "trials_with_correct_decision": len(latencies),
    }
