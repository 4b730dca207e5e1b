"""`intentd record` over real Zenoh: a writer killed with SIGKILL mid-way leaves a readable file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.bus import open_session
from daemon.config import BusConfig
from daemon.offline.recorder import load_recording, to_mne

FS = 160.0
CHANNELS = ["C3", "Cz", "C4", "Pz"]


def rows(path: Path) -> int:
    f = path / "eeg.f32"
    return f.stat().st_size // (4 * len(CHANNELS)) if f.exists() else 0


def test_sigkill_keeps_everything_but_the_last_second(endpoint: str, tmp_path: Path) -> None:
    out = tmp_path / "rec"
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon", "record", "--stream", "killme", "--out", str(out),
         "--mode", "client", "--connect", endpoint],
        stderr=subprocess.PIPE, text=True,
    )
    session = open_session(BusConfig(mode="client", connect=[endpoint], multicast_scouting=False))
    data = (np.arange(40 * 160 * len(CHANNELS), dtype=np.float64).reshape(-1, len(CHANNELS)) % 10007) - 5000
    published_at: list[tuple[float, int]] = []
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # "recording ..." once subscribed
        assert "recording" in line
        info = make_stream_info("killme", CHANNELS, FS, dtype="float32", source="test")
        with StreamPublisher(session, "intentd", info) as pub:
            # Wait until the recorder's subscriber is matched (route through the router).
            deadline = time.monotonic() + 20
            while not pub.eeg_publisher.matching_status.matching:
                assert time.monotonic() < deadline, "recorder never subscribed"
                time.sleep(0.01)
            pub.marker("left", 0.0, seq=0, duration=1.0)
            chunk, k = 16, 0
            t_start = time.monotonic()
            # Publish in real time until the recorder has written 5 s, then keep going for 2 s.
            while rows(out) < 5 * FS or time.monotonic() - t_start < 7:
                due = t_start + (k + chunk) / FS
                time.sleep(max(0.0, due - time.monotonic()))
                pub.publish(data[k : k + chunk], k / FS)
                k += chunk
                published_at.append((time.monotonic(), k))
                if k == 3 * 160:
                    pub.marker("right", k / FS, seq=k, duration=1.0)
                assert k < len(data), "recorder does not write"
            t_kill = time.monotonic()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if proc.stderr is not None:
            proc.stderr.close()
        session.close()
    assert proc.returncode == -signal.SIGKILL
    rec = load_recording(out)
    # Everything published more than one second before the kill is on disk, sample-exact.
    safe = max(n for t, n in published_at if t <= t_kill - 1.0)
    assert rec.n_samples >= safe
    np.testing.assert_array_equal(rec.data, data[: rec.n_samples].astype(np.float32))
    assert rec.channels == CHANNELS and rec.sfreq == FS
    assert [(e.onset, e.label) for e in rec.events] == [(0, "left"), (480, "right")]
    raw = to_mne(rec)
    assert raw.n_times == rec.n_samples and list(raw.annotations.description) == ["left", "right"]


def test_mocap_through_the_recorder_gives_movement_events(endpoint: str, tmp_path: Path) -> None:
    from daemon.offline.recorder import Recorder, mocap_events
    from daemon.wire import encode_chunk
    from tests.test_offline_labelling import reach, true_bounds

    session = open_session(BusConfig(mode="client", connect=[endpoint], multicast_scouting=False))
    rec_session = open_session(BusConfig(mode="client", connect=[endpoint], multicast_scouting=False))
    moves = [("left", 2.0, 1.5), ("right", 6.0, 1.5)]
    total = 10.0
    recorder = Recorder(rec_session, "intentd", "mc", tmp_path / "mc")
    try:
        info = make_stream_info("mc", CHANNELS, FS, dtype="float32", source="test")
        with StreamPublisher(session, "intentd", info) as pub:
            mocap = session.declare_publisher("intentd/mc/mocap")
            deadline = time.monotonic() + 20
            while not (pub.eeg_publisher.matching_status.matching and mocap.matching_status.matching):
                assert time.monotonic() < deadline, "recorder never subscribed"
                time.sleep(0.01)
            t_base = 1000.0
            eeg = np.random.default_rng(0).standard_normal((int(total * FS), len(CHANNELS)))
            for k in range(0, len(eeg), 32):
                pub.publish(eeg[k : k + 32], t_base + k / FS)
            tm = np.arange(0, total, 0.01)
            hands = np.zeros((len(tm), 6))
            for side, onset, dur in moves:
                hands[:, 0 if side == "left" else 3] += reach(tm, onset, dur)
            for j in range(0, len(tm), 10):
                mocap.put(encode_chunk(hands[j : j + 10], j, t_base + tm[j], 0))
            mocap.undeclare()
        deadline = time.monotonic() + 20
        while recorder.samples < len(eeg) or not (tmp_path / "mc" / "mocap.jsonl").exists() \
                or len((tmp_path / "mc" / "mocap.jsonl").read_text().splitlines()) < len(tm) // 10:
            assert time.monotonic() < deadline, "recorder did not receive everything"
            time.sleep(0.02)
    finally:
        recorder.close()
        rec_session.close()
        session.close()
    rec = load_recording(tmp_path / "mc")
    events = mocap_events(tmp_path / "mc", rec)
    assert [e.label for e in events] == ["left", "right"]
    for e, (_, onset, dur) in zip(events, moves, strict=True):
        # Default threshold: 20% of the 99th-percentile speed, both moves alike here.
        peak = 1.875 * 0.3 / (dur / 2)  # peak speed of a minimum-jerk stroke
        a, b = true_bounds(onset, dur, 0.2 * peak * 0.995)
        assert abs((e.onset + 160) / FS - a) <= 0.02
        assert abs((e.onset + e.duration) / FS - b) <= 0.02


def test_chunks_and_markers_before_the_description_are_kept(endpoint: str, tmp_path: Path) -> None:
    """A source's first chunks can reach the recorder before its description (the reply to the
    recorder's query may be the late one): they are held and written once it comes, from row 0.
    A marker can overtake the chunk that holds its sample (seen in CI, sent after that chunk):
    it is placed once the first chunk fixes row 0, whichever arrives first."""
    from daemon.offline.recorder import Recorder
    from daemon.wire import Marker, encode_chunk
    from daemon.wire.keys import eeg_key, info_key, markers_key

    src = open_session(BusConfig(mode="client", connect=[endpoint], multicast_scouting=False))
    rec_session = open_session(BusConfig(mode="client", connect=[endpoint], multicast_scouting=False))
    recorder = Recorder(rec_session, "intentd", "early", tmp_path / "early")
    try:
        info = make_stream_info("early", CHANNELS, FS, dtype="float32", source="test")
        eeg_pub = src.declare_publisher(eeg_key("intentd", "early"))
        deadline = time.monotonic() + 20
        while not eeg_pub.matching_status.matching:
            assert time.monotonic() < deadline, "recorder never subscribed"
            time.sleep(0.01)
        eeg = np.random.default_rng(1).standard_normal((320, len(CHANNELS))).astype(np.float32)
        # No description anywhere yet (no publisher, no queryable), and the marker first.
        src.put(markers_key("intentd", "early"), Marker(label="left", t=10.4, seq=1000 + 64).encode())
        deadline = time.monotonic() + 20
        while recorder.held < 1:
            assert time.monotonic() < deadline, "the marker did not arrive"
            time.sleep(0.01)
        for k in range(0, len(eeg), 32):
            eeg_pub.put(encode_chunk(eeg[k : k + 32], 1000 + k, 10.0 + k / FS, info.desc_id, "float32"))
        deadline = time.monotonic() + 20
        while recorder.rejected + recorder.held < len(eeg) // 32 + 1:
            assert time.monotonic() < deadline, "the early messages did not arrive"
            time.sleep(0.01)
        assert recorder.samples == 0 and recorder.rejected == 0
        src.put(info_key("intentd", "early"), info.encode())
        while recorder.samples < len(eeg):
            assert time.monotonic() < deadline, "the held chunks were not written"
            time.sleep(0.01)
    finally:
        recorder.close()
        rec_session.close()
        src.close()
    assert recorder.rejected == 0
    rec = load_recording(tmp_path / "early")
    np.testing.assert_array_equal(rec.data, eeg.astype(np.float64))
    assert [(e.label, e.onset) for e in rec.events] == [("left", 64)]
