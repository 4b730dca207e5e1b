"""The monitor's parts without a browser: the signal-quality math, its picture of the bus
(every key, malformed input, bounds, hand-overs) and the page server (WebSocket, token, origin)."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest
from aiohttp import ClientSession, CookieJar, WSServerHandshakeError

from daemon.config import ConfigError, parse_config
from daemon.config.monitor import MonitorConfig
from daemon.monitor.quality import ChannelState, Thresholds, channel_quality
from daemon.monitor.server import MonitorServer
from daemon.monitor.state import MonitorState
from daemon.wire import encode_chunk
from daemon.wire.describe import describe_stream
from tests.conftest import free_port

FS = 160.0
CHANNELS = ["C3", "C4", "Cz", "Fp1", "O1", "Pz"]


def eeg(n: int = 320, seed: int = 0, n_channels: int = len(CHANNELS)) -> np.ndarray:
    """Clean-looking EEG: a 10 Hz rhythm plus white noise, ~10 uV on every channel."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    return 10 * rng.standard_normal((n, n_channels)) + 5 * np.sin(2 * np.pi * 10 * t)[:, None]


def test_clean_channels_are_ok_and_each_fault_is_named():
    x = eeg(n_channels=12)  # most channels good, as on a cap: the median is theirs
    assert [str(s) for s in channel_quality(x, FS).states] == ["ok"] * 12
    x[:, 0] = 3.0  # flat (a constant offset)
    x[100:110, 1] = np.nan  # lost samples
    x[:, 2] = np.clip(x[:, 2] * 30, -200, 200)  # clipped at the amplifier's range
    x[:, 3] += 40 * np.sin(2 * np.pi * 50 * np.arange(320) / FS)  # mains
    x[:, 4] *= 20  # 400x the variance of the others
    q = channel_quality(x, FS)
    assert q.states == [ChannelState.FLAT, ChannelState.NAN, ChannelState.RAILED, ChannelState.LINE,
                        ChannelState.DEVIANT] + [ChannelState.OK] * 7
    assert q.bad.tolist() == [True] * 5 + [False] * 7
    assert q.line_ratio[3] > 1.0 > q.line_ratio[5]


def test_a_channel_far_from_its_own_median_is_deviant_and_60_hz_counts():
    x = eeg()
    own = (x.std(0) ** 2) / 50  # each channel was 50x quieter until now
    own[1:] = np.nan  # unknown for the others
    assert channel_quality(x, FS, own_variance=own).states[0] is ChannelState.DEVIANT
    assert channel_quality(x, FS).states[0] is ChannelState.OK
    x[:, 5] += 40 * np.sin(2 * np.pi * 60 * np.arange(320) / FS)
    assert channel_quality(x, FS).states[5] is ChannelState.LINE
    # Railed: one sample at the rail is enough; thresholds are the config's.
    x[7, 4] = 6000.0
    assert channel_quality(x, FS, Thresholds(rail_uv=5000.0)).states[4] is ChannelState.RAILED


def info_payload(stream: str = "s1") -> tuple[bytes, int]:
    info = describe_stream(stream, CHANNELS, FS)
    return info.encode(), info.desc_id


def decision(stream: str, t: float, p_right: float | None, reason: str = "ok", daemon: str = "d1") -> bytes:
    return json.dumps({"version": 1, "type": "decision", "stream": stream, "label": "none",
                       "p_left": None if p_right is None else 1 - p_right, "p_right": p_right, "reason": reason,
                       "votes_left": 0, "votes_right": 0, "seq": 1, "t_source": t, "t_published": t,
                       "daemon": daemon, "p_rest": None if p_right is None else 0.3}).encode()


def directive(stream: str, t: float, ident: str) -> bytes:
    return json.dumps({"version": 1, "type": "directive", "id": ident, "stream": stream, "side": "right",
                       "probability": 0.8, "evidence": 2.0, "rise_s": 0.5, "mode": "cued", "seq": 5,
                       "t_source": t, "t_published": t, "cue": "go", "t_cue": t - 1.5}).encode()


def streams_msg(daemon: str, streams: list[str]) -> bytes:
    return json.dumps({"version": 1, "type": "daemon_streams", "daemon": daemon, "members": [daemon],
                       "streams": streams, "t": 1.0}).encode()


def fed_state(base: float = 0.0, **cfg) -> MonitorState:
    """A stream s1 with 3 s of EEG (Fp1 flat, one gap), decisions, a directive, daemon d1 and a robot;
    received at ``base`` + 0-10.5 s."""
    state = MonitorState(MonitorConfig(**cfg))
    payload, desc = info_payload()
    assert state.ingest("intentd/s1/info", payload, received=base + 0.0) == "ok"
    x = eeg(480)
    x[:, CHANNELS.index("Fp1")] = 0.0
    for seq in range(0, 480, 16):
        if seq == 64:
            continue  # a lost chunk
        assert state.ingest("intentd/s1/eeg", encode_chunk(x[seq:seq + 16], seq, seq / FS, desc), received=base + 1.0) == "ok"
    for k in range(5):
        state.ingest("intentd/s1/decision", decision("s1", 10.0 + k * 0.1, 0.2 + 0.1 * k), received=base + 10.0 + k * 0.1)
    state.ingest("intentd/s1/directive", directive("s1", 10.3, "ab" * 16), received=base + 10.35)
    state.ingest("intentd/s1/directive", directive("s1", 10.3, "ab" * 16), received=base + 10.36)  # a repeat
    state.ingest("intentd/daemon/d1", b"", kind="put", received=base + 9.0)
    state.ingest("intentd/daemon/d1/streams", streams_msg("d1", ["s1"]), received=base + 9.5)
    robot = {"version": 1, "type": "robot_state", "t": 3.0, "task": "reach", "target": "right", "ee_pos": [0, 0, 0],
             "q": [0.0] * 7, "qd": [0.0] * 7, "stopped": False,
             "fetch": {"n": 1, "side": "right", "outcome": "running", "t_start": 10.4}}
    state.ingest("intentd/robot/state", json.dumps(robot).encode(), received=base + 10.5)
    return state


def test_the_view_of_a_stream():
    state = fed_state()
    state.tick(11.0)
    view = state.snapshot(11.0)
    json.dumps(view, allow_nan=False)  # what the page parses
    s = view["streams"]["s1"]
    assert s["eeg"]["gaps"] == 1 and s["eeg"]["lost_samples"] == 16 and s["served_by"] == ["d1"]
    states = dict(zip(CHANNELS, s["quality"]["states"], strict=True))
    assert states["Fp1"] == "flat" and states["C3"] == "ok"
    assert [p[2] for p in s["trace"]] == pytest.approx([0.2, 0.3, 0.4, 0.5, 0.6])
    assert s["trace"][0][3] == 0.3  # p(rest)
    directives = [e for e in s["events"] if e["kind"] == "directive"]
    assert len(directives) == 1 and directives[0]["latency_ms"] == pytest.approx(50.0)
    assert directives[0]["answer_s"] == 1.5
    assert view["robot"]["task"] == "reach" and view["fetches"] == [
        {"n": 1, "side": "right", "outcome": "running", "t_start": 10.4}]
    # Only what came after a cursor is sent again.
    cursor = view["cursor"]
    state.ingest("intentd/s1/decision", decision("s1", 10.6, 0.9), received=10.6)
    again = state.snapshot(11.1, since=cursor)["streams"]["s1"]
    assert [p[2] for p in again["trace"]] == [0.9] and again["events"] == []


def test_a_gap_inside_the_window_marks_every_channel():
    state = fed_state(quality_window_s=3.0)  # the window (samples 0-480) holds the lost chunk
    state.tick(11.0)
    assert set(state.snapshot(11.0)["streams"]["s1"]["quality"]["states"]) == {"nan"}


def test_a_signalling_nan_in_a_chunk_marks_its_channel_and_warns_nothing():
    """A float32 signalling NaN (as a broken amplifier driver may send) is a NaN sample for the
    quality check; casting it must not raise numpy's invalid-value warning (an error here)."""
    state = MonitorState(MonitorConfig(quality_window_s=1.0))
    payload, desc = info_payload()
    state.ingest("intentd/s1/info", payload, received=0.0)
    x = eeg(160).astype(np.float32)
    x.view(np.uint32)[40, CHANNELS.index("C4")] = 0x7F800001  # exponent all ones, quiet bit clear
    assert np.isnan(x[40, CHANNELS.index("C4")])
    assert state.ingest("intentd/s1/eeg", encode_chunk(x, 0, 0.0, desc), received=1.0) == "ok"
    state.tick(1.5)
    states = dict(zip(CHANNELS, state.snapshot(1.5)["streams"]["s1"]["quality"]["states"], strict=True))
    assert states["C4"] == "nan" and states["C3"] == "ok"


def test_the_calibration_of_a_stream_is_shown():
    state = fed_state()
    msg = {"version": 1, "type": "calibration", "stream": "s1", "state": "done", "trials_done": 40, "trials": 40,
           "model_id": "sha256:abc", "cv_accuracy": 0.71, "settings": {"channels": "sensorimotor", "window": 320},
           "expected": {"cued_directive_accuracy": 0.6}, "t": 5.0}
    assert state.ingest("intentd/s1/calibration", json.dumps(msg).encode(), received=11.0) == "ok"
    shown = state.snapshot(11.0)["streams"]["s1"]["calibration"]
    assert shown["cv_accuracy"] == 0.71 and shown["settings"]["window"] == 320.0 and shown["state"] == "done"


def test_a_daemon_that_vanishes_leaves_its_streams_without_a_daemon():
    state = fed_state()
    state.tick(11.0)
    state.ingest("intentd/daemon/d1", b"", kind="delete", received=12.0)
    state.tick(12.0)
    s = state.snapshot(12.0)["streams"]["s1"]
    assert s["served_by"] == []
    assert [e["daemons"] for e in s["events"] if e["kind"] == "service"] == [["d1"], []]
    # A streams message of a daemon without a token does not bring it back; its token does.
    state.ingest("intentd/daemon/d1/streams", streams_msg("d1", ["s1"]), received=12.1)
    state.tick(12.2)
    assert state.snapshot(12.2)["streams"]["s1"]["served_by"] == []
    state.ingest("intentd/daemon/d1", b"", received=13.0)
    state.ingest("intentd/daemon/d1/streams", streams_msg("d1", ["s1"]), received=13.1)
    state.tick(13.2)
    assert state.snapshot(13.2)["streams"]["s1"]["served_by"] == ["d1"]


@pytest.mark.parametrize("key", ["intentd/s1/eeg", "intentd/s1/info", "intentd/s1/markers", "intentd/s1/decision",
                                 "intentd/s1/directive", "intentd/s1/status", "intentd/daemon/d1/streams",
                                 "intentd/robot/state", "intentd/robot/estop", "intentd/s1/calibration"])
@pytest.mark.parametrize("payload", [b"", b"\xff\xfe", b"[1, 2]", b'{"version": 1}', b"IEEG" + b"\0" * 40,
                                     b'{"version": 1, "type": "status", "stream": "s1", "state": "running", "t": NaN}'])
def test_malformed_messages_on_every_key_are_counted_and_dropped(key, payload):
    state = fed_state()
    before = state.snapshot(11.0)
    outcome = state.ingest(key, payload, received=11.0)
    state.tick(11.5)
    after = state.snapshot(11.5)
    json.dumps(after, allow_nan=False)
    if outcome == "ok":  # the one valid message here: a status whose t is NaN (sent to the page as null)
        assert key.endswith("status") and after["streams"]["s1"]["status"]["t"] is None
        return
    assert outcome.startswith("rejected:"), outcome
    kind = outcome.split(":", 1)[1]
    assert sum(after["counters"]["malformed"].values()) == 1 and any(k.endswith(kind) for k in after["counters"]["malformed"])
    assert after["streams"]["s1"]["trace"] == before["streams"]["s1"]["trace"]


def test_a_stream_that_disappears_goes_stale_then_is_forgotten():
    state = fed_state()  # its last chunk came at 1.0
    assert not state.snapshot(2.0)["streams"]["s1"]["eeg"]["stale"]
    state.tick(20.0)
    assert state.snapshot(20.0)["streams"]["s1"]["eeg"]["stale"]
    state.tick(10.5 + 301.0)  # 5 minutes without a message of it: its place is freed
    assert state.snapshot(311.5)["streams"] == {}
    state.ingest("intentd/s1/decision", decision("s1", 400.0, 0.5), received=400.0)
    assert list(state.snapshot(400.0)["streams"]) == ["s1"]


def test_a_stream_handed_over_to_the_survivor():
    state = fed_state()  # d1 serves s1
    state.ingest("intentd/daemon/d2", b"", received=9.0)
    state.ingest("intentd/daemon/d2/streams", streams_msg("d2", []), received=9.5)
    state.tick(11.0)
    state.ingest("intentd/daemon/d1", b"", kind="delete", received=12.0)  # d1 SIGKILLed
    state.tick(12.0)
    assert state.snapshot(12.0)["streams"]["s1"]["served_by"] == []
    state.ingest("intentd/daemon/d2/streams", streams_msg("d2", ["s1"]), received=12.5)
    state.tick(12.6)
    view = state.snapshot(12.6)
    assert view["streams"]["s1"]["served_by"] == ["d2"]
    assert [e["daemons"] for e in view["streams"]["s1"]["events"] if e["kind"] == "service"] == [["d1"], [], ["d2"]]
    assert not view["daemons"]["d1"]["alive"] and view["daemons"]["d2"]["streams"] == ["s1"]


def test_streams_are_bounded():
    state = MonitorState(MonitorConfig(max_streams=3))
    for k in range(10):
        state.ingest(f"intentd/s{k}/decision", decision(f"s{k}", 1.0, 0.5), received=1.0)
    assert sorted(state.streams) == ["s0", "s1", "s2"] and state.refused_streams == 7
    # A message that names another stream than its key's is refused, not filed under either.
    assert state.ingest("intentd/s0/decision", decision("s9", 1.0, 0.5)) == "rejected:value"
    assert state.ingest("intentd/robot/whatever", b"{}") == "ignored"


def test_binding_off_loopback_needs_a_token():
    with pytest.raises(ConfigError, match="monitor.token"):
        parse_config({"monitor": {"host": "0.0.0.0"}}, {})
    assert parse_config({"monitor": {"host": "0.0.0.0", "token": "x" * 16}}, {}).monitor.token == "x" * 16
    assert parse_config({"monitor": {"host": "::1"}}, {}).monitor.token is None


async def _serve(state: MonitorState, **cfg):
    server = MonitorServer(MonitorConfig(port=free_port(), **cfg), state)
    await server.start()
    return server


def test_the_page_gets_the_whole_view_then_updates():
    async def body():
        state = fed_state(base=time.time() - 11.0)  # the server's clock is the wall clock
        server = await _serve(state, push_hz=20)
        try:
            async with ClientSession() as http:
                async with http.get(server.url) as r:
                    assert r.status == 200 and "monitor.js" in await r.text()
                async with http.get(server.url + "monitor.js") as r:
                    assert r.status == 200 and "WebSocket" in await r.text()
                async with http.ws_connect(server.url + "ws") as ws:
                    first = json.loads((await ws.receive()).data)
                    assert first["full"] and len(first["streams"]["s1"]["trace"]) == 5
                    state.ingest("intentd/s1/decision", decision("s1", 10.6, 0.9), received=time.time())
                    for _ in range(40):
                        msg = json.loads((await ws.receive(timeout=2)).data)
                        if msg["streams"]["s1"]["trace"]:
                            break
                    assert not msg["full"] and [p[2] for p in msg["streams"]["s1"]["trace"]] == [0.9]
                # Another site's page cannot open the WebSocket.
                with pytest.raises(WSServerHandshakeError) as exc:
                    await http.ws_connect(server.url + "ws", headers={"Origin": "http://evil.example"})
                assert exc.value.status == 403
        finally:
            await server.close()

    asyncio.run(body())


def test_a_token_guards_every_request():
    async def body():
        token = "s3cret-s3cret-s3cret"
        server = await _serve(fed_state(base=time.time() - 11.0), token=token)
        try:
            async with ClientSession(cookie_jar=CookieJar(unsafe=True)) as http:  # unsafe: keep cookies of an IP
                for path in ("", "snapshot.json", "ws", "monitor.js"):
                    async with http.get(server.url + path) as r:
                        assert r.status == 401, path
                async with http.get(server.url + "?token=wrong-wrong-wrong") as r:
                    assert r.status == 401
                async with http.get(server.url + f"?token={token}") as r:  # then the cookie carries it
                    assert r.status == 200
                async with http.get(server.url + "snapshot.json") as r:
                    assert r.status == 200 and "s1" in (await r.json())["streams"]
            async with ClientSession(headers={"Authorization": f"Bearer {token}"}) as http, \
                    http.ws_connect(server.url + "ws") as ws:
                assert json.loads((await ws.receive()).data)["full"]
        finally:
            await server.close()

    asyncio.run(body())
