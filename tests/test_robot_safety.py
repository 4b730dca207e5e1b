"""Safety gate: refused decisions are counted, and every stop condition stops the arm smoothly
within 200 ms of simulated time."""

from __future__ import annotations

import json

import numpy as np
import pytest

from adapters.robot.demo import make_decision
from adapters.robot.safety import SafetyMonitor
from tests.robot_fixtures import (
    decision_json,
    directive_json,
    feed,
    live_sim,
    robot_config,
    stop_time,
)

NOW = 1_765_590_302.0


@pytest.mark.parametrize(
    ("payload", "kind"),
    [
        (b"\xff\xfe not json", "malformed"),
        (b"[1, 2]", "malformed"),
        (json.dumps({"version": 2, "type": "decision"}).encode(), "version"),
        (json.dumps({"version": 1, "type": "status"}).encode(), "type"),
        (decision_json("right", NOW, p_left=0.5, p_right=0.7), "value"),
        (decision_json("right", NOW).replace(b'"label": "right"', b'"label": "up"'), "value"),
        (decision_json("right", NOW, t_source=float("nan")), "value"),
        (decision_json("right", NOW)[:-10], "malformed"),
        (decision_json("right", NOW - 5.0), "too_old"),
        (decision_json("right", NOW + 5.0), "future"),
    ],
)
def test_refused_decisions_are_counted(payload, kind, caplog):
    mon = SafetyMonitor(robot_config())
    assert mon.on_decision(payload, now=0.0, wall=NOW) is None
    assert mon.refused[kind] == 1
    assert mon.accepted == 0
    assert mon.last_decision_t is None  # a refused decision does not keep the robot alive
    assert any("refused decision" in r.message for r in caplog.records)


def test_confidence_rules():
    mon = SafetyMonitor(robot_config(min_probability=0.8))
    mon.on_liveliness("intentd/daemon/d1", True)
    d = mon.on_directive(directive_json("right", NOW, "01" * 16), wall=NOW)
    assert d is not None and mon.actionable(d) == "right"
    d = mon.on_directive(directive_json("right", NOW, "02" * 16, probability=0.7), wall=NOW)
    assert mon.actionable(d) is None and mon.refused["low_probability"] == 1
    d = mon.on_directive(directive_json("none", NOW, "03" * 16, mode="cued", cue="go", t_cue=NOW - 1), wall=NOW)
    assert d is not None and mon.actionable(d) is None
    d = mon.on_decision(decision_json("none", NOW), now=0.0, wall=NOW)
    assert d is not None and mon.last_decision_t == 0.0


@pytest.mark.parametrize(
    ("payload", "kind"),
    [
        (b"{nope", "directive_malformed"),
        (directive_json("right", NOW, "xyz"), "directive_value"),  # not a uuid4 hex
        (directive_json("none", NOW), "directive_value"),  # self-paced directives name a side
        (directive_json("left", NOW, mode="cued"), "directive_value"),  # cued ones name their cue
        (directive_json("left", NOW, probability=1.2), "directive_value"),
        (directive_json("left", NOW, rise_s=-0.1), "directive_value"),
        (directive_json("right", NOW - 5.0), "directive_too_old"),
        (directive_json("right", NOW + 5.0), "directive_future"),
        (directive_json("right", NOW, daemon="gone"), "directive_not_alive"),
    ],
)
def test_refused_directives_are_counted(payload, kind):
    mon = SafetyMonitor(robot_config())
    mon.on_liveliness("intentd/daemon/d1", True)
    assert mon.on_directive(payload, wall=NOW) is None
    assert mon.refused == {kind: 1} and mon.directives_accepted == 0


def test_a_repeated_directive_id_is_acted_on_once():
    sim = live_sim()
    sim.handle_decision(decision_json("none", sim.wall_clock()))
    once = directive_json("left", sim.wall_clock(), "cd" * 16)
    assert sim.handle_directive(once) == "started"
    feed(sim, "none", 0.5)
    assert sim.task.phase == "reach"  # a new right directive would retarget here
    # The same id again (redelivered, replayed): ignored, even naming the other side.
    again = directive_json("right", sim.wall_clock(), "cd" * 16)
    assert sim.handle_directive(again) == "refused:directive_repeated"
    assert sim.handle_directive(once) == "refused:directive_repeated"
    feed(sim, "none", 40.0, stop=lambda s: s.fetches[-1].t_done is not None)
    assert [(f.side, f.outcome, f.retargeted_from) for f in sim.fetches] == [("left", "delivered", [])]
    feed(sim, "none", 2.0)  # past the cooldown: still nothing
    assert len(sim.fetches) == 1 and sim.safety.refused["directive_repeated"] == 2


def test_continuous_decisions_never_move_the_arm():
    """Confident left/right decisions (reason ok) for 10 s, no directive: the arm stays home."""
    sim = live_sim()
    period = round(0.1 / sim.dt)
    for k in range(round(10.0 / sim.dt)):
        if k % period == 0:
            label = ("left", "right")[(k // (20 * period)) % 2]  # a change of mind every 2 s
            sim.handle_decision(make_decision(label, sim.wall_clock(), k, daemon="d1").encode())
        sim.tick()
    assert sim.halt is None and sim.task.phase == "idle" and not sim.fetches
    assert sim.decisions == {"accepted": 100} and not sim.directives
    assert np.max(np.abs(sim.q() - sim.q_home)) < 1e-3


def test_no_side_flip_while_reaching_without_a_new_directive():
    """Decisions for the other side while reaching do not retarget; a new directive does."""
    sim = live_sim()
    sim.handle_decision(decision_json("none", sim.wall_clock()))
    assert sim.handle_directive(directive_json("left", sim.wall_clock(), "0a" * 16)) == "started"
    period = round(0.1 / sim.dt)
    for k in range(round(1.5 / sim.dt)):
        if k % period == 0:
            sim.handle_decision(make_decision("right", sim.wall_clock(), k, daemon="d1").encode())
        sim.tick()
    assert sim.task.phase == "reach" and sim.task.side == "left"
    assert sim.handle_directive(directive_json("right", sim.wall_clock(), "0b" * 16)) == "retargeted"
    feed(sim, "none", 0.1)
    assert sim.task.side == "right" and sim.fetches[-1].retargeted_from == ["left"]


def test_halt_reasons_in_priority_order():
    mon = SafetyMonitor(robot_config(stale_after_s=0.5))
    assert mon.halt_reason(0.0) == "no_daemon"
    mon.on_liveliness("intentd/daemon/d1", True)
    assert mon.halt_reason(0.0) == "no_decisions"
    mon.on_decision(decision_json("none", NOW, daemon="d1"), now=1.0, wall=NOW)
    assert mon.halt_reason(1.4) is None
    assert mon.halt_reason(1.6) == "stale"
    mon.on_liveliness("intentd/daemon/d2", True)
    mon.on_liveliness("intentd/daemon/d1", False)
    assert mon.halt_reason(1.1) == "liveliness_lost"  # d2 alive does not help: d1 decided
    mon.on_estop(b'{"version": 1, "type": "estop", "engage": true, "reason": "operator"}')
    assert mon.halt_reason(1.1) == "estop: operator"
    mon.on_estop(b'{"version": 1, "type": "estop", "engage": false}')
    mon.on_estop(b"garbage")  # a garbled e-stop engages: stopping is the safe reading
    assert mon.halt_reason(1.1) == "estop: malformed estop message"


def _moving_sim(seconds: float = 0.7, **overrides):
    """A sim whose arm is near its top speed (reaching for the right object)."""
    sim = live_sim(**overrides)
    feed(sim, "right", seconds)
    assert sim.task.phase == "reach" and np.max(np.abs(sim.traj.qd)) > 0.3
    return sim


def _assert_stops_within(sim, reason_prefix: str, seconds: float = 1.0, limit: float = 0.2) -> tuple[float, float]:
    """Index of the first halted tick -> times until the reference and the joints are at rest."""
    a = sim.telemetry.arrays()
    halted = [h is not None and h.startswith(reason_prefix) for h in a["halt"]]
    i0 = int(np.nonzero(halted)[0][0])
    assert all(halted[i0:])
    t_ref = stop_time(a["t"], a["qd_ref"], i0, 1e-6)
    t_arm = stop_time(a["t"], a["qd"], i0, 1e-2)
    assert t_ref <= limit and t_arm <= limit, (t_ref, t_arm)
    # smooth: per-tick changes within the acceleration limits all the way down
    dv = np.abs(np.diff(a["qd_ref"][i0 - 1 :], axis=0))
    assert np.all(dv <= sim.limits.a * sim.dt * (1 + 1e-6))
    return t_ref, t_arm


def test_stale_decisions_stop_the_arm():
    sim = _moving_sim(0.5, stale_after_s=0.2)
    t_last = sim.safety.last_decision_t
    sim.run(1.0)  # the daemon goes silent
    a = sim.telemetry.arrays()
    i0 = int(np.nonzero([h == "stale" for h in a["halt"]])[0][0])
    assert a["t"][i0] - t_last <= sim.cfg.stale_after_s + 2 * sim.dt  # detected on time
    _assert_stops_within(sim, "stale")
    phase = sim.task.phase
    assert phase in ("reach", "descend")
    feed(sim, "none", 0.3)  # decisions return: the task resumes where it was
    assert sim.halt is None and sim.task.phase in ("reach", "descend") and sim.task.side == "right"
    assert np.max(np.abs(sim.traj.qd)) > 0.01


def test_liveliness_loss_stops_the_arm():
    sim = _moving_sim()
    sim.handle_liveliness("intentd/daemon/d1", False)
    feed(sim, "none", 1.0)  # decisions keep coming, but their daemon is gone
    _assert_stops_within(sim, "liveliness_lost")
    assert sim.state().stopped and sim.state().reason == "liveliness_lost"


def test_estop_stops_and_holds_until_released():
    sim = _moving_sim()
    sim.handle_estop(b'{"version": 1, "type": "estop", "engage": true, "reason": "operator"}')
    feed(sim, "none", 2.0)
    _assert_stops_within(sim, "estop")
    q = sim.q()
    feed(sim, "right", 1.0)  # a directive does not move an e-stopped arm
    assert np.max(np.abs(sim.q() - q)) < 1e-3 and sim.directives["ignored_halted"] == 1
    sim.handle_estop(b'{"version": 1, "type": "estop", "engage": false}')
    feed(sim, "none", 40.0, stop=lambda s: s.fetches[-1].t_done is not None)
    assert sim.fetches[-1].outcome == "delivered"


def test_malformed_decisions_do_not_move_the_robot():
    sim = live_sim()
    for k in range(500):
        if k % 50 == 0:
            sim.handle_decision(decision_json("right", sim.wall_clock(), daemon="d1", p_right=1.5))
            sim.handle_decision(decision_json("right", sim.wall_clock() - 10, daemon="d1"))
        sim.tick()
    assert sim.task.phase == "idle" and not sim.fetches
    assert sim.safety.refused["value"] == 10 and sim.safety.refused["too_old"] == 10
    assert np.max(np.abs(sim.q() - sim.q_home)) < 1e-3
