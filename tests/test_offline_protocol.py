"""`intentd protocol`: balanced random cues published as markers over real Zenoh."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import pytest

from daemon.bus import open_session
from daemon.config import BusConfig
from daemon.offline.protocol import PRESETS, schedule
from daemon.wire import Marker, decode_json
from tests.conftest import free_port


def test_schedule_is_balanced_random_and_timed() -> None:
    cues = schedule(20, *PRESETS["study"], seed=3)
    actions = [c for c in cues if c.label != "rest"]
    assert [c.label for c in actions].count("left") == 10 == [c.label for c in actions].count("right")
    assert all(c.duration == 5.0 for c in cues)
    assert [c.at for c in cues] == [5.0 * i for i in range(40)]
    assert [c.label for c in schedule(20, 5, 5, seed=4)] != [c.label for c in cues]
    assert schedule(20, 5, 5, seed=3) == cues
    robot = schedule(4, *PRESETS["robot"], seed=0)
    assert robot[-1].at + robot[-1].duration == 16.0


def test_schedule_refuses_nonsense() -> None:
    with pytest.raises(ValueError):
        schedule(0, 5, 5)


def test_protocol_publishes_markers(tmp_path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(BusConfig(mode="router", listen=[ep], multicast_scouting=False))
    session = open_session(BusConfig(mode="client", connect=[ep], multicast_scouting=False))
    got: list[Marker] = []
    lock = threading.Lock()

    def on_marker(sample) -> None:
        with lock:
            got.append(decode_json(sample.payload.to_bytes(), Marker))

    sub = session.declare_subscriber("intentd/cues/markers", on_marker)
    try:
        # 1 s of rest first gives the protocol's session time to find the subscriber's route.
        proc = subprocess.run(
            [sys.executable, "-m", "daemon", "protocol", "--stream", "cues", "--trials", "4",
             "--rest", "1.0", "--action", "0.1", "--seed", "1", "--sound", "off",
             "--mode", "client", "--connect", ep],
            capture_output=True, text=True, timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
    finally:
        sub.undeclare()
        session.close()
        router.close()
    labels = [m.label for m in got]
    assert labels[-1] == "rest"  # end of the last action
    actions = [m for m in got if m.label != "rest"]
    assert sorted(m.label for m in actions) == ["left", "left", "right", "right"]
    assert all(m.duration == 0.1 for m in actions)
    assert "LEFT" in proc.stdout and "RIGHT" in proc.stdout
    assert json.loads(got[1].encode())["type"] == "marker"


def test_schedule_with_go_cues() -> None:
    plain = schedule(6, 2.0, 3.0, seed=2)
    cues = schedule(6, 2.0, 3.0, seed=2, go_after_s=1.0)
    sides = [c for c in cues if c.label in ("left", "right")]
    go = [c for c in cues if c.label == "go"]
    assert [c for c in cues if c.label != "go"] == plain  # the rest of the protocol is unchanged
    assert [g.at for g in go] == [c.at + 1.0 for c in sides] and all(g.duration == 0.0 for g in go)
    assert [c.at for c in cues] == sorted(c.at for c in cues)
    with pytest.raises(ValueError, match="go_after_s"):
        schedule(2, 2.0, 3.0, go_after_s=3.0)
