"""The demo's fetch bookkeeping: fetches are matched to trials by the wall clock, not sim time."""

from adapters.robot.demo import make_decision, make_directive
from daemon.apps.demo_app import Observed, summarise
from tests.robot_fixtures import live_sim


def test_a_fetch_carries_the_wall_clock_of_its_start():
    """Sim time and the wall clock part when the real-time loop skips ahead; the fetch keeps both."""
    clock = [5_000.0]
    sim = live_sim(telemetry=False)
    sim.wall_clock = lambda: clock[0]
    clock[0] += 30.0  # the machine stalled: the wall clock ran on, sim time did not
    sim.handle_decision(make_decision("none", clock[0], 0, daemon="d1").encode())
    assert sim.handle_directive(make_directive("left", clock[0], 1, daemon="d1").encode()) == "started"
    for _ in range(5):
        sim.tick()
    (fetch,) = sim.fetches
    assert fetch.t_start < 1.0 and fetch.t_start_wall == 5_030.0
    assert sim.summary()["fetches"][0]["t_start_wall"] == 5_030.0


def test_fetches_are_matched_to_the_trial_their_wall_clock_start_falls_in():
    obs = Observed(markers=[
        {"label": "left", "t": 100.0, "duration": 4.0},
        {"label": "rest", "t": 104.0, "duration": 6.0},
        {"label": "right", "t": 110.0, "duration": 4.0},
    ])
    # Sim times that lag the wall clock by 9 s: matched on them, the right fetch would fall in
    # the left trial and the left one in the rest before it.
    fetches = [
        {"side": "left", "outcome": "delivered", "grasp_error_m": 0.003, "t_start": 93.0, "t_start_wall": 102.0},
        {"side": "right", "outcome": "delivered", "grasp_error_m": 0.003, "t_start": 103.0, "t_start_wall": 112.0},
        {"side": "left", "outcome": "delivered", "grasp_error_m": 0.003, "t_start": 97.5, "t_start_wall": 106.5},
    ]
    summary = summarise(obs, fetches, t_end=120.0)
    assert [f["cue"] for f in summary["fetch_detail"]] == ["left", "right", None]
    assert summary["fetches"] == 3 and summary["fetched_correctly"] == 2 and summary["false_fetches"] == 1
