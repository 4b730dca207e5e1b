"""In-process fetch demo: a scripted stand-in for the daemon drives :class:`RobotSim` in sim time.

It publishes what a daemon would, as wire bytes through the same validation path: one decision
every ``1 / decision_hz`` s, label ``left``/``right`` with reason ``ok`` for ``cue_s`` at the start
of each trial, ``none``/``below_threshold`` otherwise; one directive (the commit) at the start of
each trial; and a live daemon liveliness token. No Zenoh.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence

from adapters.robot.sim import RobotSim
from daemon.wire import Decision, Directive

DEMO_DAEMON = "demo-daemon"


def make_decision(label: str, wall: float, seq: int, daemon: str = DEMO_DAEMON) -> Decision:
    """A decision as the daemon publishes it (docs/wire.md)."""
    if label == "none":
        p_left, p_right, reason = 0.5, 0.5, "below_threshold"
    else:
        p_left = 0.9 if label == "left" else 0.1
        p_right, reason = 1.0 - p_left, "ok"
    return Decision(
        stream="demo",
        label=label,
        p_left=p_left,
        p_right=p_right,
        reason=reason,
        votes_left=5 if label == "left" else 0,
        votes_right=5 if label == "right" else 0,
        seq=seq,
        t_source=wall - 0.002,
        t_published=wall,
        model_id="demo",
        daemon=daemon,
    )


def make_directive(side: str, wall: float, seq: int = 0, daemon: str = DEMO_DAEMON, **fields) -> Directive:
    """A self-paced directive as the daemon publishes it (docs/wire.md), with a fresh id."""
    msg = dict(
        id=uuid.uuid4().hex, stream="demo", side=side, probability=0.9, evidence=3.0, rise_s=0.5,
        seq=seq, t_source=wall - 0.002, t_published=wall, model_id="demo", daemon=daemon,
    )
    msg.update(fields)
    return Directive(**msg)


def run_fetches(
    sim: RobotSim,
    sides: Sequence[str],
    *,
    decision_hz: float = 10.0,
    cue_s: float = 1.0,
    trial_timeout_s: float = 60.0,
    every: Callable[[RobotSim], None] | None = None,
) -> dict:
    """Run one trial per entry of ``sides`` and return :meth:`RobotSim.summary`."""
    sim.handle_liveliness(f"{sim.safety.token_prefix}{DEMO_DAEMON}", True)
    period = max(1, round(1.0 / (decision_hz * sim.dt)))
    seq = 0
    k = 0

    def step(label: str) -> None:
        nonlocal seq, k
        if k % period == 0:
            seq += 16
            sim.handle_decision(make_decision(label, sim.wall_clock(), seq).encode())
        sim.tick()
        k += 1
        if every is not None:
            every(sim)

    for side in sides:
        n_before = len(sim.fetches)
        t0 = sim.t
        # Wait out the cooldown of the previous trial (the daemon's "rest" period).
        while sim.t - t0 < sim.cfg.cooldown_s + 0.2:
            step("none")
        t_cue = sim.t
        sim.handle_directive(make_directive(side, sim.wall_clock(), seq).encode())
        while sim.t - t_cue < trial_timeout_s:
            step(side if sim.t - t_cue < cue_s else "none")
            done = len(sim.fetches) > n_before and sim.fetches[-1].t_done is not None
            if done:
                break
    # A short tail so the recording ends at rest.
    for _ in range(round(0.5 / sim.dt)):
        step("none")
    return sim.summary()
