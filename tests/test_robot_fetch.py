"""A full fetch per side in MuJoCo: reach within 1 cm, grasp, hand over, return home, within limits."""

from __future__ import annotations

import numpy as np
import pytest

from tests.robot_fixtures import fetch, live_sim


@pytest.fixture(scope="module", params=["left", "right"])
def fetched(request):
    sim = live_sim()
    side = request.param
    others = {s: sim.object_pos(s) for s in ("left", "right")}
    heights: list[float] = []
    # Record the object heights while it is held (shows *which* object travelled).
    orig_tick = sim.tick

    def tick():
        orig_tick()
        if sim.task.phase in ("lift", "transport"):
            heights.append(sim.object_pos(side)[2] - others[side][2])

    sim.tick = tick
    result = fetch(sim, side)
    return side, sim, result, others, heights


def test_fetches_the_object_on_that_side(fetched):
    side, sim, result, others, heights = fetched
    assert result["side"] == side
    assert result["outcome"] == "delivered", result
    assert result["grasped"]
    assert result["grasp_error_m"] < 0.01  # gripper reached the object within 1 cm
    assert result["delivery_error_m"] < 0.02  # the object rests at the hand-over point
    assert max(heights) > 0.10  # that object was lifted off the table
    other = "left" if side == "right" else "right"
    assert np.linalg.norm(sim.object_pos(other) - others[other]) < 0.005  # the other one untouched


def test_returns_home(fetched):
    _, sim, _, _, _ = fetched
    assert sim.task.phase == "idle"
    assert np.linalg.norm(sim.tcp_pos() - sim.home_pos) < 0.01
    assert np.max(np.abs(sim.q() - sim.q_home)) < np.radians(5)
    assert np.max(np.abs(sim.qd())) < 0.05


def test_phases_in_order(fetched):
    _, sim, _, _, _ = fetched
    phases = [p for i, p in enumerate(sim.telemetry.phase) if i == 0 or p != sim.telemetry.phase[i - 1]]
    assert phases == [
        "reach", "descend", "grasp", "lift", "transport", "place",
        "release", "retreat", "return", "idle",
    ]


def test_never_exceeds_joint_limits(fetched):
    _, sim, _, _, _ = fetched
    a = sim.telemetry.arrays()
    lim, dt = sim.limits, sim.dt
    tol = 1 + 1e-6
    # What the servos are commanded, measured by finite differences of the commanded positions
    # (independent of what ruckig reports about itself).
    q_cmd = a["q_ref"]
    v = np.diff(q_cmd, axis=0) / dt
    acc = np.diff(v, axis=0) / dt
    jerk = np.diff(acc, axis=0) / dt
    assert np.all(np.abs(v) <= lim.v * tol + 1e-9)
    assert np.all(np.abs(acc) <= lim.a * tol + 1e-6)
    assert np.all(np.abs(jerk) <= lim.j * tol + 1e-3)
    # ruckig's own state too, and the commanded positions stay inside the margin.
    assert np.all(np.abs(a["qd_ref"]) <= lim.v * tol)
    assert np.all(np.abs(a["qdd_ref"]) <= lim.a * tol)
    assert np.all(np.abs(q_cmd) <= lim.q_max)
    assert sim.traj.limit_clamps == 0
    # The simulated joints (MuJoCo's joint velocities, differentiated) stay within the limits too.
    qd_meas = a["qd"]
    acc_meas = np.diff(qd_meas, axis=0) / dt
    jerk_meas = np.diff(acc_meas, axis=0) / dt
    assert np.all(np.abs(qd_meas) <= lim.v)
    assert np.all(np.abs(acc_meas) <= lim.a)
    assert np.all(np.abs(jerk_meas) <= lim.j)
    assert np.max(np.abs(a["q_ref"] - a["q"])) < 0.01
