"""Outcome metrics on hand-made event sequences with known answers."""

import math

import pytest

from daemon.core.decision import Side
from daemon.datasets import Event as Ev
from daemon.datasets import Recording
from daemon.offline.outcomes import (
    Event,
    Trial,
    clean_rest_of,
    outcomes,
    recording_outcomes,
    wolpaw_bits,
)

L, R, N = Side.LEFT, Side.RIGHT, Side.NONE
TRIALS = [Trial(10, 14, L), Trial(20, 24, R), Trial(30, 34, L), Trial(40, 44, R)]
REST = [(2.0, 10.0), (16.0, 20.0)]  # 12 s = 0.2 min


def test_self_paced_first_directive_in_the_span_counts():
    ev = [Event(11.0, L), Event(12.0, R),   # trial 1: first is left -> correct (the second ignored)
          Event(19.0, R),                    # before trial 2: in clean rest -> false, not the trial's
          Event(21.5, L),                    # trial 2: wrong
          Event(5.0, L), Event(17.0, R),     # two more false directives in clean rest
          Event(44.5, R)]                    # after trial 4's end: not its directive; trial 3 none
    o = outcomes(ev, TRIALS, REST, duration_s=60.0)
    assert o["mode"] == "self-paced"
    assert o["directive_accuracy"] == 0.25 and o["directive_wrong_rate"] == 0.25
    assert o["directive_none_rate"] == 0.5
    assert o["directive_latency_s_median"] == pytest.approx(1.25)  # 1.0 and 1.5
    assert o["n_false_directives"] == 3 and o["false_directives_per_min"] == pytest.approx(15.0)
    # ITR: selections = 1 correct + 1 wrong + 3 false, P = 0.2 <= 1/2 -> 0 bits
    assert o["itr_bits_per_min"] == 0.0
    # a span that reaches 1 s past the trial's end picks up the late right of trial 4
    o2 = outcomes(ev, TRIALS, REST, 60.0, span=(0.0, 1.0))
    assert o2["directive_accuracy"] == 0.5


def test_cued_matches_directives_by_cue_time_and_none_is_no_side():
    ev = [Event(12.0, L, t_cue=10.0), Event(22.0, N, t_cue=20.0), Event(32.0, R, t_cue=30.0),
          Event(42.0, R, t_cue=40.0)]
    o = outcomes(ev, TRIALS, REST, 60.0, mode="cued")
    assert (o["directive_accuracy"], o["directive_wrong_rate"], o["directive_none_rate"]) == (0.5, 0.25, 0.25)
    assert o["directive_latency_s_median"] == 2.0 and o["false_directives_per_min"] == 0.0
    p = 2 / 3
    bits = 1 + p * math.log2(p) + (1 - p) * math.log2(1 - p)
    assert o["itr_bits_per_min"] == pytest.approx(bits * 3 / 1.0)  # 3 selections in 1 min


def test_wolpaw_bits():
    assert wolpaw_bits(1.0) == 1.0 and wolpaw_bits(0.5) == 0.0 and wolpaw_bits(0.3) == 0.0
    assert wolpaw_bits(0.9) == pytest.approx(1 + 0.9 * math.log2(0.9) + 0.1 * math.log2(0.1))


def test_clean_rest_runs_from_two_seconds_after_rest_onset_to_the_next_cue():
    fs = 100.0
    events = [Ev(0, 500, "rest"), Ev(500, 400, "left"), Ev(900, 150, "rest"), Ev(1050, 400, "right"),
              Ev(1450, 600, "rest")]
    rec = Recording(__import__("numpy").zeros((2050, 1)), fs, ["C3"], events, "S0", "test")
    assert clean_rest_of(rec) == [(2.0, 5.0), (16.5, 20.5)]  # the 1.5 s rest has no clean part
    o = recording_outcomes([Event(3.0, R), Event(10.0, R), Event(6.0, L)], rec)
    assert o["n_false_directives"] == 1 and o["clean_rest_min"] == pytest.approx(7.0 / 60)
    assert o["directive_accuracy"] == 0.5 and o["n_trials"] == 2
