"""Outcome metrics: what a robot acting on the directives would have done (one implementation).

Used by ``intentd evaluate --json``, ``intentd report``, ``benchmarks/accuracy.py``, the training's
search of the decision levels and the demo summary. Definitions (docs/offline.md):

- a *trial* is a left/right cue: its onset, end and side;
- *clean rest* runs from ``settle_s`` (2 s, one covariance window) after a rest (T0) onset to the
  next cue (or the rest event's end when no cue follows): every window ending there holds rest only;
- self-paced mode: a trial's directive is the first directive whose newest sample lies in
  ``[onset + span[0], end + span[1])``; cued mode: the directive answering the trial's cue
  (matched by ``t_cue``);
- ``directive_accuracy`` / ``directive_wrong_rate`` / ``directive_none_rate``: fractions of all
  trials whose directive names the cued side / the other side / no side (no directive or NONE);
- ``directive_latency_s_median``: median over trials with a side of (directive time - onset);
- ``false_directives_per_min``: directives with a side whose newest sample lies in clean rest,
  per minute of clean rest;
- ``itr_bits_per_min``: Wolpaw's bits per selection, ``log2 N + P log2 P + (1-P) log2((1-P)/(N-1))``
  with N = 2 and P = correct / selections (0 when P <= 1/N), times the selections actually made
  per minute of the run; selections are the trials' directives with a side plus the false ones.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from daemon.core.decision.vocab import Side

SETTLE_S = 2.0  # a window that ends this long after a rest onset holds rest only (2 s windows)


class OutcomeMode(StrEnum):
    SELF_PACED = "self-paced"
    CUED = "cued"


@dataclass(frozen=True)
class Trial:
    """One cue: onset and end (s, the directives' clock) and the side asked for."""

    onset: float
    end: float
    side: Side


@dataclass(frozen=True)
class Event:
    """A directive as the metrics see it: the time of its newest sample, its side, its cue time."""

    t: float
    side: Side
    t_cue: float | None = None


def trials_of(recording, offset_s: float = 0.0) -> list[Trial]:
    """Left/right events of a :class:`~daemon.datasets.Recording` as trials (s)."""
    fs = recording.sfreq
    return [Trial(offset_s + e.onset / fs, offset_s + (e.onset + e.duration) / fs, Side(e.label))
            for e in recording.events if e.label in ("left", "right")]


def majority_verdict(codes: np.ndarray) -> int | None:
    """A trial's verdict from its decisions' codes (0 left, 1 right; ``none`` already removed):
    the majority, a tie going to the last one; None without any (the study's per-trial rule)."""
    if codes.size == 0:
        return None
    counts = np.bincount(codes, minlength=2)
    return int(np.argmax(counts)) if counts[0] != counts[1] else int(codes[-1])


def clean_rest_of(recording, settle_s: float = SETTLE_S, offset_s: float = 0.0) -> list[tuple[float, float]]:
    """Clean-rest intervals (s) of a recording: ``settle_s`` after each rest onset to the next cue."""
    fs = recording.sfreq
    cues = sorted(e.onset for e in recording.events if e.label in ("left", "right"))
    out = []
    for e in recording.events:
        if e.label != "rest":
            continue
        nxt = [c for c in cues if c > e.onset]
        stop = nxt[0] if nxt else e.onset + e.duration
        a, b = e.onset / fs + settle_s, stop / fs
        if b > a:
            out.append((offset_s + a, offset_s + b))
    return out


def wolpaw_bits(p: float, n: int = 2) -> float:
    """Bits per selection of an n-way choice made with accuracy p (0 at or below chance)."""
    if not p > 1.0 / n:
        return 0.0
    if p >= 1.0:
        return math.log2(n)
    return math.log2(n) + p * math.log2(p) + (1 - p) * math.log2((1 - p) / (n - 1))


def outcomes(
    events: Iterable[Event], trials: Sequence[Trial], clean_rest: Sequence[tuple[float, float]],
    duration_s: float, mode: OutcomeMode | str = OutcomeMode.SELF_PACED, span: tuple[float, float] = (0.0, 0.0),
) -> dict:
    """The outcome summary (keys in the module docstring, plus counts).

    Parameters
    ----------
    events : iterable of Event
        Directives in any order.
    trials : sequence of Trial
    clean_rest : sequence of (start, stop)
        Clean-rest intervals (s).
    duration_s : float
        Length of the run (s), for the ITR's selection rate.
    mode : OutcomeMode
        How a trial's directive is found (self-paced: in its span; cued: by its cue time).
    span : (float, float)
        Self-paced: the trial's window is ``[onset + span[0], end + span[1])``.
    """
    mode = OutcomeMode(mode)
    ev = sorted(events, key=lambda e: e.t)
    correct = wrong = 0
    latencies = []
    for tr in trials:
        if mode is OutcomeMode.CUED:
            mine = [e for e in ev if e.t_cue is not None and abs(e.t_cue - tr.onset) < 1e-6]
        else:
            mine = [e for e in ev if tr.onset + span[0] <= e.t < tr.end + span[1]]
        first = mine[0] if mine else None
        if first is None or first.side is Side.NONE:
            continue
        latencies.append(first.t - tr.onset)
        if first.side == tr.side:
            correct += 1
        else:
            wrong += 1
    sided = [e for e in ev if e.side is not Side.NONE]
    false = sum(1 for e in sided if any(a <= e.t < b for a, b in clean_rest))
    rest_min = sum(b - a for a, b in clean_rest) / 60.0
    n = len(trials)
    selections = correct + wrong + false
    p = correct / selections if selections else 0.0
    minutes = duration_s / 60.0
    nan = float("nan")
    return {
        "mode": mode.value,
        "directive_accuracy": correct / n if n else nan,
        "directive_wrong_rate": wrong / n if n else nan,
        "directive_none_rate": (n - correct - wrong) / n if n else nan,
        "directive_latency_s_median": float(np.median(latencies)) if latencies else None,
        "false_directives_per_min": false / rest_min if rest_min > 0 else nan,
        "itr_bits_per_min": wolpaw_bits(p) * selections / minutes if minutes > 0 else nan,
        "n_trials": n,
        "n_correct": correct,
        "n_wrong": wrong,
        "n_directives": len(ev),
        "n_false_directives": false,
        "clean_rest_min": rest_min,
    }


def recording_outcomes(events: Iterable[Event], recording, mode: OutcomeMode | str = OutcomeMode.SELF_PACED,
                       span: tuple[float, float] = (0.0, 0.0), settle_s: float = SETTLE_S) -> dict:
    """:func:`outcomes` of directives against a recording's events (time 0 = its first sample)."""
    return outcomes(events, trials_of(recording), clean_rest_of(recording, settle_s),
                    recording.n_samples / recording.sfreq, mode, span)
