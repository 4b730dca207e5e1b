"""Labelling from cues and from motion capture (synthetic trace with known onsets)."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.datasets import Event
from daemon.offline.labelling import LEFT, NONE, RIGHT, cue_labels, mocap_labels, mocap_segments

FS_EEG, FS_MOCAP = 160.0, 100.0


def reach(t: np.ndarray, onset: float, duration: float, distance: float = 0.3) -> np.ndarray:
    """Minimum-jerk reach and return: 0 before onset, out and back within ``duration``."""
    half = duration / 2
    x = np.zeros_like(t)
    for start, sign in ((onset, 1.0), (onset + half, -1.0)):
        tau = np.clip((t - start) / half, 0.0, 1.0)
        x += sign * distance * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    return x


def synthetic_mocap(moves: list[tuple[str, float, float]], total: float, seed: int = 0):
    t = np.arange(0.0, total, 1.0 / FS_MOCAP) + 0.0037  # mocap clock offset from the EEG grid
    rng = np.random.default_rng(seed)
    hands = {"left": np.zeros((len(t), 3)), "right": np.zeros((len(t), 3))}
    for side, onset, dur in moves:
        hands[side][:, 0] += reach(t, onset, dur)
    for h in hands.values():
        h += rng.normal(0, 2e-4, h.shape)  # 0.2 mm marker jitter
    return t, hands["left"], hands["right"]


def true_bounds(onset: float, duration: float, threshold: float) -> tuple[float, float]:
    """First and last time the analytic speed of a reach-and-return exceeds ``threshold``."""
    t = np.arange(0, duration, 1e-5)
    x = reach(t + onset, onset, duration)
    v = np.abs(np.gradient(x, 1e-5))
    above = np.flatnonzero(v > threshold)
    return onset + t[above[0]], onset + t[above[-1]]


def test_mocap_onsets_within_20_ms() -> None:
    moves = [("left", 2.0, 1.6), ("right", 6.3, 1.2), ("left", 10.05, 2.0), ("right", 14.4, 1.5)]
    total = 18.0
    t, left, right = synthetic_mocap(moves, total)
    n = int(total * FS_EEG)
    threshold = 0.05  # m/s
    found = mocap_segments(t, left, right, FS_EEG, n, t0=0.0, threshold=threshold)
    assert [m.label for m in found] == [m[0] for m in moves]
    for m, (side, onset, dur) in zip(found, moves, strict=True):
        a, b = true_bounds(onset, dur, threshold)
        assert abs(m.onset / FS_EEG - a) <= 0.020, (side, m.onset / FS_EEG, a)
        assert abs(m.end / FS_EEG - b) <= 0.020, (side, m.end / FS_EEG, b)


def test_mocap_labels_start_one_second_before_onset() -> None:
    t, left, right = synthetic_mocap([("right", 3.0, 1.0)], 8.0)
    n = int(8.0 * FS_EEG)
    moves = mocap_segments(t, left, right, FS_EEG, n)
    labels, trials = mocap_labels(n, moves, FS_EEG, pre_s=1.0)
    span = np.flatnonzero(labels == RIGHT)
    assert span[0] == moves[0].onset - 160 and span[-1] == moves[0].end - 1
    assert np.all(labels[: span[0]] == NONE) and np.all(trials[span] == 0)


def test_no_movement_no_labels() -> None:
    t = np.arange(0, 5, 0.01)
    still = np.zeros((len(t), 3))
    assert mocap_segments(t, still, still, FS_EEG, 800, threshold=0.05) == []


def test_unsorted_mocap_time_is_refused() -> None:
    t = np.array([0.0, 0.02, 0.01])
    with pytest.raises(ValueError, match="increasing"):
        mocap_segments(t, np.zeros((3, 3)), np.zeros((3, 3)), FS_EEG, 10)


def test_cue_labels_shift_and_trials() -> None:
    events = [Event(100, 50, "left"), Event(200, 20, "rest"), Event(300, 50, "right")]
    labels, trials = cue_labels(500, events, 100.0, pre_s=-0.1, post_s=0.1)
    assert np.all(labels[110:160] == LEFT) and labels[109] == NONE and labels[160] == NONE
    assert np.all(labels[310:360] == RIGHT) and np.all(trials[310:360] == 1)
    assert np.all(labels[200:220] == NONE)
