"""The grouped CV never puts windows of one trial (or overlapping samples) on both sides."""

from __future__ import annotations

import numpy as np

from daemon.config import parse_config
from daemon.datasets import Event, Recording
from daemon.offline.search import SearchSpace, search
from daemon.offline.windows import (
    all_windows,
    grouped_folds,
    split_windows,
    window_labels,
    with_dsp,
)
from tests.tiny_model import SEARCH_CHANNELS, cued_run

FS = 160.0
CHANNELS = SEARCH_CHANNELS


def test_folds_hold_out_whole_trials_and_no_shared_samples() -> None:
    recs = [cued_run(seed=1), cued_run(seed=2)]
    engine = with_dsp(parse_config({}, {}).engine, 320, (8.0, 30.0))
    w = all_windows(recs, engine, stride=8)
    ys, gs = window_labels(recs, w, 0.0, 0.0)
    scored = np.flatnonzero(ys >= 0)
    folds = grouped_folds(ys[scored], gs[scored], 4)
    assert len(folds) == 4
    for shift in (0.0, 1.0):
        yt, gt = window_labels(recs, w, -shift, shift)
        splits = split_windows(yt, gt, gs, scored, folds)
        assert len(splits) == 4
        held_out_total = 0
        for tr, ev in splits:
            train_trials, test_trials = set(gt[tr]), set(gs[ev])
            assert train_trials.isdisjoint(test_trials)
            assert -1 not in train_trials and -1 not in test_trials
            # Every test trial is complete on the test side (all its scored windows).
            for trial in test_trials:
                assert set(np.flatnonzero(gs == trial)) <= set(ev)
            # No sample is inside a training window and a test window of the same recording.
            for r in range(len(recs)):
                covered = np.zeros(recs[r].n_samples, dtype=np.int8)
                for idx, bit in ((tr, 1), (ev, 2)):
                    for end in w.sample[idx][w.recording[idx] == r]:
                        covered[max(0, end - 319) : end + 1] |= bit
                assert not np.any(covered == 3)
            held_out_total += len(test_trials)
        assert held_out_total == len(np.unique(gs[scored]))


def test_search_finds_the_informative_band() -> None:
    recs = [cued_run(seed=3), cued_run(seed=4)]
    space = SearchSpace(channel_sets=("all",), windows=(320,), bands=((8.0, 30.0), (20.0, 40.0)),
                        shifts=(0.5,), Cs=(1.0,), gammas=(0.3,), study_point=False, folds=4, stride=16)
    result = search(recs, parse_config({}, {}).engine, space)
    assert result.best.band == (8.0, 30.0)
    assert result.best.score > 0.85
    worst = min(c.score for c in result.candidates)
    assert worst < 0.75  # 20-40 Hz holds no class information


def with_rest(rec: Recording) -> Recording:
    """The same run with a rest event in every gap before a trial (as EEGMMIDB's T0)."""
    rest = int(4 * FS)
    events = [Event(e.onset - rest, rest, "rest") for e in rec.events] + list(rec.events)
    return Recording(rec.data, rec.sfreq, rec.channels, sorted(events, key=lambda e: e.onset), rec.subject, rec.source)


def test_decision_search_holds_out_every_window_once_and_finds_working_levels() -> None:
    from daemon.offline.decision_search import PolicyGrid, out_of_fold, search_decision
    from daemon.offline.windows import all_windows

    recs = [with_rest(cued_run(n_trials=12, seed=5)), with_rest(cued_run(n_trials=12, seed=6))]
    engine = with_dsp(parse_config({}, {}).engine, 320, (8.0, 30.0))
    oof = out_of_fold(recs, engine, shift=0.5, folds=3, stride=8)
    # Only the given (training) recordings are seen, and each of their windows is held out once.
    held = sorted((k, int(s)) for k, samples, _ in oof.segments for s in samples)
    w = all_windows(recs, engine, 8)
    assert held == sorted(zip(w.recording.tolist(), w.sample.tolist(), strict=True))
    grid = PolicyGrid(commits=(0.5, 1.0), rest_gates=(10.0, 0.0), taus=(0.5,), dwells=(0.0,), folds=3, stride=8)
    found = search_decision(recs, engine, 0.5, grid, oof=oof)
    assert len(found.candidates) == 4 and len(found.curve()) == 2
    # An easy rhythm: the chosen levels make few false directives and catch most trials.
    assert found.best.false_per_min <= grid.max_false_per_min
    assert found.best.directive_accuracy > 0.7
    assert found.cue_spans[found.cue_span] > 0.8
    # The cued span and rule are chosen together; spans count from the live cue.
    assert set(found.cue_rules) == {"mean_log_odds", "vote"} and found.cue_rule in found.cue_rules
    assert found.cue_rules[found.cue_rule.value] == found.cue_spans[found.cue_span]
    # Counted from 6 s after each cue (4 s trials, 4 s rests in random order), every span's
    # windows hold the rest and the next trial, whose side is unrelated: no span is good.
    late = search_decision(recs, engine, 0.5, grid, oof=oof, cue_offset_s=6.0)
    assert max(late.cue_spans.values()) < 0.8


def test_the_study_threshold_is_chosen_by_its_per_trial_majority() -> None:
    """Out-of-fold probabilities built so that each trial's samples favour its side just above
    0.5 while a few name the other side at 0.65: a threshold of 0.6 or more keeps only the wrong
    votes, a lower one lets the majority answer. The scores are the study's per-trial majority in
    the labelled span, and ties go to the threshold nearest the configured one (0.6)."""
    from daemon.offline.decision_search import OutOfFold, PolicyGrid, search_decision

    rec = with_rest(cued_run(n_trials=8, seed=5))
    engine = with_dsp(parse_config({}, {}).engine, 320, (8.0, 30.0))
    stride = 8
    samples = np.arange(0, rec.n_samples, stride)
    p = np.full((len(samples), 3), np.nan)
    p[:, :2], p[:, 2] = 0.5, 0.9
    t = samples / rec.sfreq
    rng = np.random.default_rng(0)
    for e in rec.events:
        if e.label not in ("left", "right"):
            continue
        s = int(e.label == "right")
        m = np.flatnonzero((t >= e.onset / FS) & (t < (e.onset + e.duration) / FS))
        p[m, s], p[m, 1 - s] = 0.58, 0.42
        few = rng.choice(m, size=len(m) // 5, replace=False)
        p[few, 1 - s], p[few, s] = 0.65, 0.35
        after = np.flatnonzero((t >= (e.onset + e.duration) / FS) & (t < (e.onset + e.duration) / FS + 3.0))
        p[after, 1 - s], p[after, s] = 0.58, 0.42  # the 3 s after a trial favour the other side
    oof = OutOfFold([(0, samples, p)], FS / stride)
    grid = PolicyGrid(commits=(1.0,), rest_gates=(10.0,), taus=(0.5,), dwells=(0.0,), stride=stride)
    found = search_decision([rec], engine, 0.0, grid, oof=oof)
    assert found.thresholds == {0.5: 1.0, 0.55: 1.0, 0.6: 0.0, 0.65: 0.0, 0.7: 0.0, 0.8: 0.0}
    assert found.threshold == 0.55
    # Scored in the labelled span: shifted 2.5 s, most of it is the other side's 3 s after the trial.
    late = search_decision([rec], engine, 2.5, grid, oof=oof)
    assert late.thresholds[0.5] == late.thresholds[0.55] == 0.0
