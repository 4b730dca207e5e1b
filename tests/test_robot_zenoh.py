"""The adapter through real Zenoh on loopback, fed decisions as the daemon publishes them.

An in-process router listens on a free port; the robot adapter and a stand-in daemon connect to
it as clients. The stand-in publishes decision JSON per docs/wire.md at 10 Hz and holds a
liveliness token ``intentd/daemon/d1``. The adapter runs in real time (sim time follows the
wall clock); stop times are measured in simulated time from the adapter's telemetry.
"""

from __future__ import annotations

import asyncio
import time
import uuid

import numpy as np
import pytest

from adapters.robot.adapter import RobotAdapter
from daemon.bus import open_session
from daemon.config import BusConfig, IntentdConfig, RobotConfig
from daemon.wire import RobotState, WireError, decode_json
from tests.conftest import free_port
from tests.robot_fixtures import decision_json, directive_json, stop_time

DECISION_KEY = "intentd/subject01/decision"
DIRECTIVE_KEY = "intentd/subject01/directive"
TOKEN_KEY = "intentd/daemon/d1"


@pytest.fixture(scope="module")
def bus():
    port = free_port()
    router = open_session(BusConfig(mode="router", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    client = BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
    robot = open_session(client)
    daemon = open_session(client)
    states: list[bytes] = []
    # The callback only appends bytes: it never blocks a Zenoh thread.
    state_sub = daemon.declare_subscriber("intentd/robot/state", lambda s: states.append(s.payload.to_bytes()))
    try:
        yield client, robot, daemon, states
    finally:
        state_sub.undeclare()
        daemon.close()
        robot.close()
        router.close()


class FakeDaemonSide:
    """Publishes decisions and directives and holds the liveliness token (what the real daemon
    does on the bus): a left/right ``label`` commits once, one directive after its second decision."""

    def __init__(self, session) -> None:
        self.session = session
        self.pub = session.declare_publisher(DECISION_KEY)
        self.directive_pub = session.declare_publisher(DIRECTIVE_KEY)
        self.token = session.liveliness().declare_token(TOKEN_KEY)
        self.seq = 0

    async def publish(self, label: str, seconds: float, until=None, hz: float = 10.0) -> None:
        t_end = time.monotonic() + seconds
        n = 0
        while time.monotonic() < t_end:
            self.seq += 16
            self.pub.put(decision_json(label, time.time(), self.seq, daemon="d1"))
            # The directive follows the decisions (a real daemon decides >= 2 s before it commits):
            # the two travel on separate subscribers, so one sent with the first decision could
            # overtake it and meet a robot that has no decision yet (halted: no_decisions).
            if n == 1 and label != "none":
                self.directive_pub.put(directive_json(label, time.time(), uuid.uuid4().hex, daemon="d1"))
            n += 1
            await asyncio.sleep(1.0 / hz)
            if until is not None and until():
                return

    def vanish(self) -> None:
        if self.token is not None:
            self.token.undeclare()
            self.token = None

    def close(self) -> None:
        self.vanish()
        self.pub.undeclare()
        self.directive_pub.undeclare()


def _run(bus, script, **robot_overrides):
    client, robot_session, daemon_session, _ = bus
    config = IntentdConfig(bus=client, robot=RobotConfig(**robot_overrides))

    async def main():
        adapter = RobotAdapter(config, robot_session, telemetry=True)
        stop = asyncio.Event()
        runner = asyncio.create_task(adapter.run(stop))
        await asyncio.sleep(0.3)  # subscribers declared
        daemon = FakeDaemonSide(daemon_session)
        # As with a real daemon (token at start-up, first directive >= 2 s later), the robot
        # sees the token before the first directive: the two arrive on separate subscribers.
        deadline = time.monotonic() + 5.0
        while "d1" not in adapter.sim.safety.alive and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        try:
            await script(adapter, daemon)
        finally:
            daemon.close()
            stop.set()
            summary = await runner
        return adapter, summary

    return asyncio.run(main())


def _halt_index(adapter, prefix: str, last: bool = False) -> int:
    """The tick where a halt whose reason starts with ``prefix`` began: the first such onset, or
    with ``last`` the last one (a loaded machine can delay one decision past the stale limit
    mid-run, a short hold that is not the one under test)."""
    halts = adapter.sim.telemetry.halt
    hit = [h is not None and h.startswith(prefix) for h in halts]
    onsets = [i for i, x in enumerate(hit) if x and (i == 0 or not hit[i - 1])]
    return onsets[-1] if last else onsets[0]


def test_right_decision_fetches_the_right_object(bus):
    states = bus[3]
    states.clear()

    async def script(adapter, daemon):
        daemon.pub.put(b"{not json")  # refused and counted, does nothing
        await daemon.publish("right", 1.0)
        sim = adapter.sim
        await daemon.publish("none", 40.0, until=lambda: bool(sim.fetches) and sim.fetches[-1].t_done is not None)
        await asyncio.sleep(0.2)

    adapter, summary = _run(bus, script)
    assert [f["side"] for f in summary["fetches"]] == ["right"]
    f = summary["fetches"][0]
    assert f["outcome"] == "delivered" and f["grasp_error_m"] < 0.01
    assert summary["refused"].get("malformed") == 1
    assert summary["handler_errors"] == 0
    # Robot state went out on the bus, valid per wire v1, through the task's phases.
    decoded = []
    for raw in list(states):
        try:
            decoded.append(decode_json(raw, RobotState))
        except WireError as exc:  # pragma: no cover - would be a bug
            pytest.fail(f"invalid robot state: {exc}")
    tasks = {s.task for s in decoded}
    assert {"reach", "grasp", "transport", "release", "return", "idle"} <= tasks
    assert any(s.target == "right" and s.holding for s in decoded)
    assert len(decoded[-1].q) == 7 and not decoded[-1].stopped


def test_stale_decisions_stop_within_200ms(bus):
    async def script(adapter, daemon):
        await daemon.publish("left", 0.8)  # reaching for the left object ...
        await asyncio.sleep(0.8)  # ... and the daemon goes silent (token still there)

    adapter, _ = _run(bus, script, stale_after_s=0.25)
    sim = adapter.sim
    a = sim.telemetry.arrays()
    i0 = _halt_index(adapter, "stale", last=True)  # the daemon's silence, not a delayed decision
    assert a["t"][i0] - sim.safety.last_decision_t <= 0.25 + 2 * sim.dt
    assert np.max(np.abs(a["qd_ref"][i0])) > 0.1  # it was moving when it went stale
    assert stop_time(a["t"], a["qd_ref"], i0, 1e-6) <= 0.2
    assert stop_time(a["t"], a["qd"], i0, 1e-2) <= 0.2


def test_vanished_liveliness_token_stops_within_200ms(bus):
    async def script(adapter, daemon):
        await daemon.publish("right", 0.7)
        daemon.vanish()
        await daemon.publish("none", 0.6)  # decisions still arrive, their daemon is gone

    adapter, summary = _run(bus, script)
    sim = adapter.sim
    a = sim.telemetry.arrays()
    i0 = _halt_index(adapter, "liveliness_lost")
    assert all(h == "liveliness_lost" for h in a["halt"][i0:])
    assert np.max(np.abs(a["qd_ref"][i0])) > 0.1
    assert stop_time(a["t"], a["qd_ref"], i0, 1e-6) <= 0.2
    assert stop_time(a["t"], a["qd"], i0, 1e-2) <= 0.2
    assert summary["fetches"][0]["side"] == "right"


def test_estop_over_the_bus(bus):
    _, _, daemon_session, _ = bus

    async def script(adapter, daemon):
        await daemon.publish("right", 0.7)
        daemon_session.put("intentd/robot/estop", b'{"version": 1, "type": "estop", "engage": true, "reason": "test"}')
        await daemon.publish("right", 0.6)
        assert adapter.sim.halt == "estop: test"
        daemon_session.put("intentd/robot/estop", b'{"version": 1, "type": "estop", "engage": false}')
        await daemon.publish("none", 0.4)
        assert adapter.sim.halt is None

    adapter, _ = _run(bus, script)
    a = adapter.sim.telemetry.arrays()
    i0 = _halt_index(adapter, "estop")
    assert stop_time(a["t"][: i0 + 150], a["qd_ref"][: i0 + 150], i0, 1e-6) <= 0.2


def test_over_the_bus_only_a_new_directive_moves_the_arm(bus):
    """Confident decisions alone start nothing; a directive does, once, whatever its repeats."""

    async def script(adapter, daemon):
        sim = adapter.sim
        await daemon.publish("none", 0.3)
        for _ in range(10):  # 1 s of confident "left" decisions, no directive
            daemon.seq += 16
            daemon.pub.put(decision_json("left", time.time(), daemon.seq, daemon="d1"))
            await asyncio.sleep(0.1)
        assert not sim.fetches and sim.task.phase == "idle"
        once = directive_json("right", time.time(), "9e" * 16, daemon="d1")
        for _ in range(3):  # the same directive three times (a redelivery, a replay)
            daemon.directive_pub.put(once)
        await daemon.publish("none", 0.5)
        again = directive_json("left", time.time(), "9e" * 16, daemon="d1")  # same id, other side
        daemon.directive_pub.put(again)
        await daemon.publish("none", 0.5)

    adapter, summary = _run(bus, script)
    assert [f["side"] for f in summary["fetches"]] == ["right"]
    assert summary["fetches"][0]["retargeted_from"] == []
    assert summary["directives"] == {"started": 1, "refused:directive_repeated": 3}
    assert summary["refused"]["directive_repeated"] == 3
