"""Controller, trajectory and task behaviour on the real MuJoCo model and real ruckig."""

from __future__ import annotations

import numpy as np
import pytest

from adapters.robot.controller import joint_limits
from adapters.robot.kinematics import damped_pinv_solve, rotation_error
from adapters.robot.trajectory import JointTrajectory, limit_velocity
from tests.robot_fixtures import feed, live_sim, robot_config


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


@pytest.mark.parametrize("angle", [0.0, 1e-5, 0.3, 2.0, np.pi - 1e-4, np.pi])
def test_rotation_error_is_the_rotation_vector(angle):
    axis = np.array([0.3, -0.5, 0.8])
    r0 = _rot(np.array([1.0, 2.0, 0.5]), 0.7)
    target = _rot(axis, angle) @ r0
    e = rotation_error(target, r0)
    assert np.allclose(_rot(e, np.linalg.norm(e)) if np.linalg.norm(e) > 0 else np.eye(3), target @ r0.T, atol=1e-6)


def test_dls_null_projector_is_exact():
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(6, 7))
    qd, null = damped_pinv_solve(jac, rng.normal(size=6), 0.05)
    assert np.allclose(jac @ null, 0.0, atol=1e-10)  # posture motion never moves the TCP
    assert np.allclose(null @ null, null, atol=1e-10)
    assert qd.shape == (7,)


def _max_steps(a: np.ndarray, i0: int, i1: int) -> tuple[float, float]:
    qd, qdd = a["qd_ref"][i0:i1], a["qdd_ref"][i0:i1]
    return float(np.max(np.abs(np.diff(qd, axis=0)))), float(np.max(np.abs(np.diff(qdd, axis=0))))


def test_retarget_mid_motion_is_continuous_and_fetches_the_new_side():
    sim = live_sim()
    feed(sim, "right", 1.0)  # reaching right, at speed
    i_switch = len(sim.telemetry.t)
    qd_before = np.abs(sim.traj.qd).max()
    assert sim.task.phase == "reach" and qd_before > 0.05
    feed(sim, "left", 0.5)
    assert sim.task.side == "left"
    feed(sim, "none", 40.0, stop=lambda s: bool(s.fetches) and s.fetches[-1].t_done is not None)
    f = sim.fetches[-1]
    assert f.side == "left" and f.retargeted_from == ["right"] and f.outcome == "delivered"
    a = sim.telemetry.arrays()
    lim, dt = sim.limits, sim.dt
    dv, da = _max_steps(a, i_switch - 50, i_switch + 250)
    # Continuous: velocity changes by at most a_max dt and acceleration by at most j_max dt per tick.
    assert dv <= float(np.max(lim.a)) * dt * (1 + 1e-6)
    assert da <= float(np.max(lim.j)) * dt * (1 + 1e-6)
    # and per joint against its own limits
    step_v = np.abs(np.diff(a["qd_ref"][i_switch - 50 : i_switch + 250], axis=0))
    step_a = np.abs(np.diff(a["qdd_ref"][i_switch - 50 : i_switch + 250], axis=0))
    assert np.all(step_v <= lim.a * dt * (1 + 1e-6))
    assert np.all(step_a <= lim.j * dt * (1 + 1e-6))
    # The simulated joints too, over the whole re-targeted fetch.
    acc = np.diff(a["qd"], axis=0) / dt
    assert np.all(np.abs(a["qd"]) <= lim.v) and np.all(np.abs(acc) <= lim.a)
    assert np.all(np.abs(np.diff(acc, axis=0) / dt) <= lim.j)


def test_ignore_policy_keeps_the_first_side():
    sim = live_sim(retarget_policy="ignore")
    feed(sim, "right", 1.0)
    feed(sim, "left", 0.5)
    assert sim.task.side == "right"
    assert sim.directives["ignored_busy"] > 0
    feed(sim, "none", 40.0, stop=lambda s: bool(s.fetches) and s.fetches[-1].t_done is not None)
    assert sim.fetches[-1].side == "right" and sim.fetches[-1].outcome == "delivered"


def test_no_retarget_after_grasp():
    sim = live_sim()
    feed(sim, "right", 1.0)
    feed(sim, "none", 20.0, stop=lambda s: s.task.phase == "lift")
    feed(sim, "left", 0.3)
    assert sim.task.side == "right" and sim.directives["ignored_busy"] > 0


@pytest.mark.parametrize("joint", [0, 3, 6])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_position_limits_are_enforced_by_us(joint, direction):
    cfg = robot_config()
    lim = joint_limits(cfg)
    margin = np.radians(cfg.joint_limit_margin_deg)
    q0 = np.zeros(7)
    traj = JointTrajectory(1 / cfg.control_hz, lim, q0)
    want = np.zeros(7)
    want[joint] = direction * lim.v[joint]  # full speed straight at the limit
    qs = []
    for _ in range(int(6.0 * cfg.control_hz)):
        traj.track(limit_velocity(traj.q, traj.qd, traj.qdd, want, lim, margin))
        qs.append(traj.q[joint])
    qs = np.asarray(qs)
    hard = lim.q_max[joint]
    assert np.max(np.abs(qs)) <= hard - 0.5 * margin  # stopped inside the margin, never at the limit
    assert np.max(np.abs(qs)) >= hard - 2 * margin  # and it did get close (the clamp is not timid)
    assert traj.limit_clamps == 0
    assert abs(traj.qd[joint]) < 1e-3


def test_windup_guard_and_fault_stop_on_a_blocked_arm():
    """Push the forearm hard against the motion: the reference must not run away, and past the
    hard tracking error the arm stops smoothly and reports the fault."""
    sim = live_sim()
    feed(sim, "right", 0.6)
    body = sim.model.body("link4").id
    # More than the joint torque limits can hold: the arm is pushed back and cannot follow.
    sim.data.xfrc_applied[body, :3] = [-600.0, 0.0, 600.0]
    feed(sim, "right", 1.5)
    a = sim.telemetry.arrays()
    lead = np.max(np.abs(a["q_ref"] - a["q"]), axis=1)
    assert sim.safety.fault is not None and "tracking error" in sim.safety.fault
    assert sim.halt.startswith("fault:")
    i_fault = int(np.nonzero([h is not None and h.startswith("fault") for h in a["halt"]])[0][0])
    hard = sim.cfg.tracking_error_hard_rad
    # The anti-wind-up throttled the reference as the lag grew past the soft bound...
    soft_idx = int(np.nonzero(lead > sim.cfg.tracking_error_soft_rad)[0][0])
    assert i_fault - soft_idx > 5
    assert np.max(lead[:i_fault]) <= hard * 1.05
    # ...and after the fault the reference only travels its braking distance.
    travel = np.max(np.abs(a["q_ref"][-1] - a["q_ref"][i_fault]))
    assert travel < 0.05
    # After the fault the reference brakes within the kinematic limits (smooth stop).
    step_v = np.abs(np.diff(a["qd_ref"][i_fault - 2 :], axis=0))
    assert np.all(step_v <= sim.limits.a * sim.dt * (1 + 1e-6))
    assert np.max(np.abs(sim.traj.qd)) < 1e-6
    assert sim.summary()["fault"] == sim.safety.fault
    # Releasing the e-stop is the operator's fault reset; with the push gone the task resumes.
    sim.data.xfrc_applied[body] = 0.0
    sim.handle_estop(b'{"version": 1, "type": "estop", "engage": false}')
    feed(sim, "none", 30.0, stop=lambda s: bool(s.fetches) and s.fetches[-1].t_done is not None)
    assert sim.safety.fault is None
    assert sim.fetches[-1].t_done is not None


def test_deterministic():
    def run():
        sim = live_sim()
        feed(sim, "left", 1.0)
        feed(sim, "none", 3.0)  # through reach, descend and into the grasp
        return sim.telemetry.arrays(), sim.task.phase

    (a1, p1), (a2, p2) = run(), run()
    assert p1 == p2 and p1 in ("grasp", "lift")
    for key in ("q_ref", "q", "tcp"):
        assert np.array_equal(a1[key], a2[key])


def test_missed_grasp_aborts_and_returns_home():
    sim = live_sim()
    feed(sim, "right", 1.0)
    feed(sim, "none", 20.0, stop=lambda s: s.task.phase == "descend")
    # Someone takes the object away while the gripper descends: the fingers close on nothing.
    a = sim.info.object_qpos["right"]
    sim.data.qpos[a : a + 3] = [0.3, 0.5, 0.725]
    feed(sim, "none", 30.0, stop=lambda s: s.fetches[-1].t_done is not None)
    f = sim.fetches[-1]
    assert f.outcome == "grasp_failed" and not f.grasped and not f.delivered
    assert sim.task.phase == "idle"
    assert np.linalg.norm(sim.tcp_pos() - sim.home_pos) < 0.01
    assert [e.kind for e in sim.task.events][-2:] == ["grasp_failed", "aborted_home"]
