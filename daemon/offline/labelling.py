"""Per-sample labels and trial ids from cue events or from motion capture.

Label codes: 0 = left, 1 = right, 2 = rest, -1 = unlabelled. A window is labelled by its newest
sample, so a label span ``[a, b)`` of samples selects the windows ending there.

Rest is labelled only when asked for (``rest_settle_s``): *clean rest* runs from
``rest_settle_s`` (default 2 s, one covariance window) after a rest marker (EEGMMIDB T0, a cue
file's or the synthetic source's rest) to the next cue, so every window ending there holds rest
only; for motion capture, from ``rest_settle_s`` after a movement's end to the start of the next
movement's label span (the study's rule: data more than 1 s before the onset is rest). Trial ids
then number the trials and the rest periods together in time order.

Two sources of movement timing:

- cues (:func:`cue_labels`): the span of each left/right event, optionally shifted;
- motion capture (:func:`mocap_segments`, :func:`mocap_labels`): hand positions at their own
  rate are resampled to the EEG rate, the speed of each hand is thresholded, and every movement
  is labelled from ``pre_s`` (default 1 s) before its onset to its end (the study's rule).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from scipy.ndimage import uniform_filter1d

from daemon.core.classifier.base import CLASSES

LEFT, RIGHT, NONE, REST = 0, 1, -1, 2
REST_SETTLE_S = 2.0  # a 2 s window ending this long after rest starts holds rest only


class RestWindows(StrEnum):
    """Which labelled windows a model's rest-vs-intention stage learns from.

    ``labelled``: every labelled window (the left/right stage's span and clean rest).
    ``whole``: only the windows that start at or after their state's onset (:func:`whole_window_labels`),
    so none mixes the rest before a cue with the movement after it.
    """

    LABELLED = "labelled"
    WHOLE = "whole"


def _number_in_time(labels: np.ndarray) -> np.ndarray:
    """Trial ids of the labelled runs of ``labels`` (a change of label starts a new run)."""
    trials = np.full(len(labels), -1, dtype=np.int64)
    on = labels >= 0
    if not on.any():
        return trials
    start = on & np.concatenate([[True], (labels[1:] != labels[:-1]) | ~on[:-1]])
    trials[on] = np.cumsum(start)[on] - 1
    return trials


def cue_labels(
    n_samples: int, events: Sequence, sfreq: float, pre_s: float = 0.0, post_s: float = 0.0,
    rest_settle_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Label each left/right event from ``pre_s`` before its onset to ``post_s`` after its end.

    Parameters
    ----------
    n_samples : int
        Length of the recording.
    events : sequence of Event
        Objects with ``onset`` and ``duration`` in samples and a ``label``.
    sfreq : float
        Sampling rate of the recording.
    pre_s, post_s : float
        Extension before the onset / after the end in seconds; negative values shrink the span
        (``pre_s=-1`` starts one second after the cue).
    rest_settle_s : float, optional
        Also label clean rest (``REST``) from this long after each ``rest`` event's onset to the
        next left/right cue (or the event's end); trial spans win where they overlap.

    Returns
    -------
    labels : ndarray of int8, shape (n_samples,)
    trials : ndarray of int64, shape (n_samples,)
        Trial id (left/right events counted in order), -1 outside trials; with rest, the ids of
        trials and rest periods together in time order.
    """
    if rest_settle_s is not None:
        labels, _ = cue_labels(n_samples, events, sfreq, pre_s, post_s)
        rest = np.zeros(n_samples, dtype=bool)
        cues = sorted(ev.onset for ev in events if ev.label in CLASSES)
        for ev in events:
            if ev.label != "rest":
                continue
            nxt = [c for c in cues if c > ev.onset]
            a = ev.onset + int(round(rest_settle_s * sfreq))
            rest[max(0, a) : min(n_samples, nxt[0] if nxt else ev.onset + ev.duration)] = True
        labels[rest & (labels == NONE)] = REST
        return labels, _number_in_time(labels)
    labels = np.full(n_samples, NONE, dtype=np.int8)
    trials = np.full(n_samples, -1, dtype=np.int64)
    trial = 0
    for ev in events:
        if ev.label not in CLASSES:
            continue
        a = max(0, ev.onset - int(round(pre_s * sfreq)))
        b = min(n_samples, ev.onset + ev.duration + int(round(post_s * sfreq)))
        if b > a:
            labels[a:b] = CLASSES.index(ev.label)
            trials[a:b] = trial
        trial += 1
    return labels, trials


def whole_window_labels(labels: np.ndarray, events: Sequence, sfreq: float, window_s: float,
                        at: np.ndarray | None = None) -> np.ndarray:
    """``labels`` where the window of ``window_s`` ending at a sample lies after its state's onset.

    A window is labelled by its newest sample, so one ending less than a window after a cue
    holds the rest before the cue as well (with a label shift of 0.5 s and a 3 s window, 83% of
    the first intention window is rest), and one ending less than a window after a rest onset
    holds the movement before it. Those samples become unlabelled (-1): a left/right event's
    label from a window before its onset (a span that starts early) to a window after it, and
    a rest event's rest label in the window after its onset. The rest-vs-intention stage learns
    from what remains (:attr:`RestWindows.WHOLE`); the left/right stage keeps ``labels``.

    ``at``: the sample of each entry of ``labels`` (default: ``labels`` is per sample), so the
    labels of windows ending at those samples can be given instead.
    """
    out = labels.copy()
    at = np.arange(len(out)) if at is None else np.asarray(at)
    w = int(round(window_s * sfreq))
    for ev in events:
        if ev.label in CLASSES:
            code = CLASSES.index(ev.label)
        elif ev.label == "rest":
            code = REST
        else:
            continue
        a = ev.onset - (w if code != REST else 0)
        out[(at >= a) & (at < ev.onset + w) & (out == code)] = NONE
    return out


@dataclass(frozen=True)
class Movement:
    """One movement found in motion capture, in samples of the target rate.

    Parameters
    ----------
    onset, end : int
        First sample above the speed threshold and first sample back below it.
    label : str
        ``"left"`` or ``"right"`` (which hand moved).
    """

    onset: int
    end: int
    label: str


def resample_positions(t: np.ndarray, pos: np.ndarray, sfreq: float, n_samples: int, t0: float = 0.0) -> np.ndarray:
    """Linear interpolation of positions sampled at times ``t`` onto ``t0 + k / sfreq``.

    Parameters
    ----------
    t : ndarray, shape (m,)
        Strictly increasing timestamps of the mocap samples (s, same clock as ``t0``).
    pos : ndarray, shape (m, d)
        Positions (any unit), e.g. x, y, z of one hand.
    sfreq : float
        Target rate (the EEG's, e.g. 160 Hz).
    n_samples : int
        Number of target samples.
    t0 : float
        Time of target sample 0.

    Returns
    -------
    ndarray, shape (n_samples, d)
        Positions at the target samples; held constant outside the mocap time range.
    """
    t = np.asarray(t, dtype=np.float64)
    pos = np.asarray(pos, dtype=np.float64).reshape(len(t), -1)
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("mocap timestamps must be at least two and strictly increasing")
    grid = t0 + np.arange(n_samples) / sfreq
    return np.stack([np.interp(grid, t, pos[:, j]) for j in range(pos.shape[1])], axis=1)


def speed(pos: np.ndarray, sfreq: float, smooth_s: float = 0.05) -> np.ndarray:
    """Speed (units per second) of positions (n, d), smoothed by a centred moving average."""
    v = np.gradient(np.asarray(pos, dtype=np.float64), axis=0) * sfreq
    s = np.linalg.norm(v, axis=1)
    width = max(1, int(round(smooth_s * sfreq)))
    return uniform_filter1d(s, width, mode="nearest") if width > 1 else s


def movement_segments(
    spd: np.ndarray, sfreq: float, threshold: float, min_duration_s: float = 0.2, merge_gap_s: float = 0.4
) -> list[tuple[int, int]]:
    """``(onset, end)`` sample pairs where ``spd`` exceeds ``threshold``.

    Segments separated by less than ``merge_gap_s`` are merged; segments shorter than
    ``min_duration_s`` are dropped (tremor, marker jitter).
    """
    above = np.asarray(spd) > threshold
    if not above.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], above.astype(np.int8), [0]])))
    segs = [[int(a), int(b)] for a, b in zip(edges[::2], edges[1::2], strict=True)]
    merged: list[list[int]] = [segs[0]]
    for a, b in segs[1:]:
        if a - merged[-1][1] < merge_gap_s * sfreq:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged if b - a >= min_duration_s * sfreq]


def mocap_segments(
    t: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    sfreq: float,
    n_samples: int,
    t0: float = 0.0,
    threshold: float | None = None,
    min_duration_s: float = 0.2,
) -> list[Movement]:
    """Movements of both hands from motion capture, at the EEG rate.

    Parameters
    ----------
    t : ndarray, shape (m,)
        Mocap timestamps (s), any rate (e.g. 100 Hz).
    left, right : ndarray, shape (m, d)
        Positions of the left and right hand.
    sfreq, n_samples, t0 : float, int, float
        The EEG grid: rate, length and time of its first sample.
    threshold : float, optional
        Speed threshold (units/s). Default: 20% of the 99th percentile of the faster hand's
        speed, which adapts to the unit (m or mm) and to the subject's pace.
    min_duration_s : float
        Shorter excursions are ignored.

    Returns
    -------
    list of Movement
        Sorted by onset.
    """
    speeds = {
        lab: speed(resample_positions(t, p, sfreq, n_samples, t0), sfreq)
        for lab, p in (("left", left), ("right", right))
    }
    if threshold is None:
        threshold = 0.2 * max(float(np.percentile(s, 99)) for s in speeds.values())
    moves = [
        Movement(a, b, lab)
        for lab, s in speeds.items()
        for a, b in movement_segments(s, sfreq, threshold, min_duration_s)
    ]
    return sorted(moves, key=lambda m: m.onset)


def mocap_labels(
    n_samples: int, movements: Sequence[Movement], sfreq: float, pre_s: float = 1.0, post_s: float = 0.0,
    rest_settle_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Label each movement from ``pre_s`` before its onset to ``post_s`` after its end.

    ``rest_settle_s`` (optional) also labels rest: from this long after the previous movement's
    end (or the recording's start) to ``pre_s`` before the next onset.

    Returns
    -------
    labels, trials : ndarray, shape (n_samples,)
        As :func:`cue_labels`; one trial per movement (with rest: trials and rest periods
        numbered together in time order).
    """
    labels = np.full(n_samples, NONE, dtype=np.int8)
    trials = np.full(n_samples, -1, dtype=np.int64)
    for k, m in enumerate(movements):
        a = max(0, m.onset - int(round(pre_s * sfreq)))
        b = min(n_samples, m.end + int(round(post_s * sfreq)))
        labels[a:b] = CLASSES.index(m.label)
        trials[a:b] = k
    if rest_settle_s is None:
        return labels, trials
    settle = int(round(rest_settle_s * sfreq))
    ends = [0] + [m.end + settle for m in movements]
    starts = [m.onset - int(round(pre_s * sfreq)) for m in movements] + [n_samples]
    for a, b in zip(ends, starts, strict=True):
        seg = slice(max(0, a), min(n_samples, b))
        labels[seg] = np.where(labels[seg] == NONE, REST, labels[seg])
    return labels, _number_in_time(labels)
