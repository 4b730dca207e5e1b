"""Scale-out acceptance over real Zenoh, separate processes: benchmarks/scaleout.py (router
process, 3 daemon processes, this many streams, the robot adapter on a moved stream) in its CI
size. The 24-stream run is reported in docs/scaling.md."""

import json
import subprocess
import sys

import pytest

from tests.hardening_fixtures import ROOT


@pytest.mark.serial
@pytest.mark.slow
def test_three_daemons_share_streams_fail_over_and_rejoin():
    proc = subprocess.run([sys.executable, "benchmarks/scaleout.py", "--streams", "9", "--after-s", "5"],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0 and proc.stdout.strip(), proc.stderr[-3000:]
    r = json.loads(proc.stdout)
    print("SCALEOUT", json.dumps(r))
    # Exclusive assignment, as bounded-load hashing predicts, seen both in decisions and in status.
    assert r["exclusive"] and r["assignment_as_expected"]
    assert r["streams_per_daemon"] == r["assignment_expected"] == r["status_streams_per_daemon"]
    # Which streams each daemon holds: seen in its decisions, listed in its status, as predicted.
    assert r["streams_of_daemon"] == r["assignment_expected_streams"] == r["status_streams_of_daemon"]
    assert r["duplicate_decisions"] == 0
    # Failover: each moved stream is decided again (warm-up at once, full window after 2 s of data).
    assert r["victim_streams"] >= 1
    assert r["first_decision_s_max"] < 1.0
    assert r["failover_s_max"] <= 3.5
    assert r["missed_other_streams"] == 0 and r["exclusive_after_failover"]
    assert r["assignment_as_expected_after_failover"]
    assert r["streams_of_daemon_after_failover"] == r["assignment_expected_streams_after_failover"]
    assert r["handover_duplicates"] == 0  # no chunk decided by the dead daemon and a survivor
    assert r["others_moved_on_leave"] == r["others_moved_on_leave_expected"]
    assert r["missed_others_moved_on_leave"] == 0
    robot = r["robot"]
    assert robot["halt_reason"] == "liveliness_lost"
    # It brakes on the tick the token vanishes and is at rest within 200 ms, or a survivor's
    # decision has taken over by then (the hold ends; the arm resumes the fetch).
    assert robot["kill_to_halt_sim_s"] <= 0.2
    assert robot["reference_at_rest_or_taken_over_s"] <= 0.2 and robot["arm_at_rest_or_taken_over_s"] <= 0.2
    assert robot["following"] != r["victim"] and robot["accepts_survivor_after_s"] <= 3.5
    # Rejoin under the same id: exactly its old streams come back (and the others that moved on
    # the leave move back), no chunk left undecided.
    assert r["moved_on_join"] == r["moved_on_join_expected"]
    assert r["moved_on_join_to_joiner"] == r["victim_streams"]
    assert r["moved_back_are_its_old_streams"] and r["exclusive_after_rejoin"]
    assert r["assignment_as_expected_after_rejoin"]
    assert r["undecided_chunks_on_join"] == 0
    # Make before break: the joiner decides a stream before its old owner lets it go, so no
    # stream's decisions pause across the hand-over (0.15-0.38 s between two, at load 14: the
    # chunk period is 0.1 s); a pause of a second is a hand-over that waited.
    assert r["join_max_gap_s"] < 1.0
    assert r["streams_of_daemon_after_rejoin"] == r["assignment_expected_streams"]
    assert r["daemons_alive_at_end"] == 3
