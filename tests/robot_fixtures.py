"""Shared helpers of the robot adapter tests (real MuJoCo, ruckig and Zenoh; nothing mocked)."""

from __future__ import annotations

import json

import numpy as np

from adapters.robot.demo import make_decision, make_directive
from adapters.robot.sim import RobotSim
from daemon.config import RobotConfig


def robot_config(**overrides) -> RobotConfig:
    return RobotConfig(**overrides)


def decision_json(label: str, t_published: float, seq: int = 0, daemon: str = "d1", **fields) -> bytes:
    """A decision exactly as docs/wire.md shows it, written by hand (not through our models)."""
    if label == "none":
        p_left, p_right, reason = 0.5, 0.5, "below_threshold"
    else:
        p_left = 0.12 if label == "right" else 0.88
        p_right, reason = round(1.0 - p_left, 10), "ok"
    msg = {
        "version": 1,
        "type": "decision",
        "stream": "subject01",
        "label": label,
        "p_left": p_left,
        "p_right": p_right,
        "reason": reason,
        "votes_left": 5 if label == "left" else 0,
        "votes_right": 5 if label == "right" else 0,
        "seq": seq,
        "t_source": t_published - 0.002,
        "t_published": t_published,
        "model_id": "sha256:test",
        "daemon": daemon,
    }
    msg.update(fields)
    return json.dumps(msg).encode()


def directive_json(side: str, t_published: float, directive_id: str = "ab" * 16, daemon: str = "d1",
                   **fields) -> bytes:
    """A self-paced directive exactly as docs/wire.md shows it, written by hand."""
    msg = {
        "version": 1, "type": "directive", "id": directive_id, "stream": "subject01", "side": side,
        "probability": 0.88, "evidence": 3.1, "rise_s": 0.6, "mode": "self_paced", "seq": 4800,
        "t_source": t_published - 0.002, "t_published": t_published, "cue": None, "t_cue": None,
        "model_id": "sha256:test", "daemon": daemon,
    }
    msg.update(fields)
    return json.dumps(msg).encode()


def feed(sim: RobotSim, label: str, seconds: float, hz: float = 10.0, stop=None) -> None:
    """Tick ``seconds`` of sim time while a daemon publishes ``label`` at ``hz``; a left/right
    ``label`` commits once: one directive (fresh id) after the first decision, as the daemon does."""
    period = max(1, round(1.0 / (hz * sim.dt)))
    for k in range(round(seconds / sim.dt)):
        if k % period == 0:
            sim.handle_decision(make_decision(label, sim.wall_clock(), k, daemon="d1").encode())
            if k == 0 and label != "none":
                sim.handle_directive(make_directive(label, sim.wall_clock(), k, daemon="d1").encode())
        sim.tick()
        if stop is not None and stop(sim):
            return


def live_sim(telemetry: bool = True, **overrides) -> RobotSim:
    """A sim whose daemon ``d1`` is alive."""
    sim = RobotSim(robot_config(**overrides), telemetry=telemetry)
    sim.handle_liveliness("intentd/daemon/d1", True)
    return sim


def fetch(sim: RobotSim, side: str, timeout: float = 40.0) -> dict:
    """Cue ``side`` for 1 s, then keep the daemon alive with ``none`` until the fetch ends."""
    n = len(sim.fetches)
    feed(sim, side, 1.0)
    feed(sim, "none", timeout, stop=lambda s: len(s.fetches) > n and s.fetches[-1].t_done is not None)
    assert len(sim.fetches) == n + 1, "no fetch started"
    return sim.fetches[-1].as_dict()


def stop_time(t: np.ndarray, qd: np.ndarray, i_event: int, eps: float) -> float:
    """Sim time from index ``i_event`` until every |qd| stays below ``eps``."""
    moving = np.max(np.abs(qd[i_event:]), axis=1) >= eps
    if not moving.any():
        return 0.0
    last = i_event + int(np.nonzero(moving)[0][-1])
    assert last + 1 < len(t), "still moving at the end of the record"
    return float(t[last + 1] - t[i_event])

