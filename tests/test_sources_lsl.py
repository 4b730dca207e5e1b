"""LSL outlet on this machine -> LSL bridge -> Zenoh router -> subscriber decoding the wire."""

from __future__ import annotations

import threading
import time
import uuid

import numpy as np
import pylsl
import pytest
import zenoh

from adapters.sources.lsl import parse_channels, resolve_stream, run_lsl_bridge
from adapters.sources.publisher import SourceError, StreamPublisher
from daemon.bus import open_session
from daemon.config import BusConfig
from daemon.wire import Marker, StreamInfo, decode_chunk, decode_json
from tests.conftest import query_replies, start_bridge

FS = 250.0
EEG = ["C3", "Cz", "C4", "Pz"]


def eeg_outlet(uid: str, units: str = "microvolts") -> pylsl.StreamOutlet:
    """4 EEG channels plus a trigger channel the bridge must leave out."""
    info = pylsl.StreamInfo(f"test-eeg-{uid}", "EEG", 5, FS, pylsl.cf_float32, f"eeg-{uid}")
    chans = info.desc().append_child("channels")
    for name, kind in [*((n, "EEG") for n in EEG), ("TRG", "Trigger")]:
        ch = chans.append_child("channel")
        ch.append_child_value("label", name)
        ch.append_child_value("unit", units if kind == "EEG" else "")
        ch.append_child_value("type", kind)
    return pylsl.StreamOutlet(info)


def test_lsl_outlet_to_zenoh_delivers_every_sample_with_names_rate_and_markers(endpoint: str) -> None:
    uid = uuid.uuid4().hex[:8]
    outlet = eeg_outlet(uid, units="millivolts")
    marker_outlet = pylsl.StreamOutlet(
        pylsl.StreamInfo(f"test-mk-{uid}", "Markers", 1, pylsl.IRREGULAR_RATE, pylsl.cf_string, f"mk-{uid}")
    )
    eeg_info = resolve_stream(source_id=f"eeg-{uid}")
    mk_info = resolve_stream(name=f"test-mk-{uid}", type=None)
    bus = BusConfig(mode="client", connect=[endpoint], multicast_scouting=False)
    src, dst = open_session(bus), open_session(bus)
    lock = threading.Lock()
    got: dict[str, list[bytes]] = {"eeg": [], "markers": []}

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got[str(sample.key_expr).rsplit("/", 1)[1]].append(sample.payload.to_bytes())

    sub = dst.declare_subscriber("intentd/lsl1/*", on)
    stop, ready = threading.Event(), threading.Event()
    pubs: list[StreamPublisher] = []
    thread, result = start_bridge(lambda: run_lsl_bridge(
        src, "intentd", "lsl1", eeg_info, mk_info, chunk=10, stop=stop, ready=ready,
        marker_map={"L": "left"}, on_publisher=pubs.append,
    ), ready)
    try:
        assert ready.wait(15) and "error" not in result, result.get("error")
        deadline = time.monotonic() + 10
        while not pubs[0].eeg_publisher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        # The late-joining subscriber asks for the description.
        (reply,) = query_replies(dst, "intentd/lsl1/info")
        info = decode_json(reply, StreamInfo)
        assert info.channels == EEG and info.sfreq == FS and info.units == "uV"

        rng = np.random.default_rng(1)
        sent = rng.normal(size=(500, 5)).astype(np.float32)  # millivolts on LSL
        t_start = pylsl.local_clock()
        for k in range(0, 500, 25):  # 2 s in real time, explicit LSL timestamps
            while pylsl.local_clock() < t_start + (k + 25) / FS:
                time.sleep(0.002)
            outlet.push_chunk(sent[k : k + 25], t_start + (k + 24) / FS)
            if k == 250:
                marker_outlet.push_sample(["L"], t_start + 260 / FS)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with lock:
                if sum(decode_chunk(p).n_samples for p in got["eeg"]) >= 500 and got["markers"]:
                    break
            time.sleep(0.02)
    finally:
        stop.set()
        thread.join(15)
        sub.undeclare()
        dst.close()
        src.close()
    assert "error" not in result, result.get("error")
    with lock:
        chunks = [decode_chunk(p) for p in got["eeg"]]
        markers = [decode_json(p, Marker) for p in got["markers"]]
    assert [c.seq for c in chunks] == list(range(0, 500, 10))
    assert all(c.desc_id == info.desc_id for c in chunks)
    # All 500 samples, trigger column dropped, millivolts converted to microvolts.
    received = np.concatenate([c.data for c in chunks])
    np.testing.assert_allclose(received, sent[:, :4].astype(np.float64) * 1e3, rtol=1e-6)
    # Timestamps: Unix time, 1/250 s apart (dejittered), consistent with the LSL ones.
    t0 = np.array([c.t0 for c in chunks])
    assert abs(t0[0] - time.time()) < 30
    np.testing.assert_allclose(np.diff(t0), 10 / FS, atol=2e-3)
    # The marker lands on the EEG sample it was stamped at, on the same clock.
    (m,) = markers
    assert m.label == "left" and m.seq is not None and abs(m.seq - 260) <= 2
    assert abs(m.t - (t0[0] + 260 / FS)) < 0.01
    assert result["stats"].samples == 500 and result["stats"].markers == 1
    del outlet, marker_outlet


def test_lsl_descriptions_are_checked() -> None:
    uid = uuid.uuid4().hex[:8]
    irregular = pylsl.StreamOutlet(pylsl.StreamInfo(f"irr-{uid}", "EEG", 2, 0.0, pylsl.cf_float32, f"irr-{uid}"))
    with pytest.raises(SourceError, match="irregular rate"):
        parse_channels(resolve_stream(source_id=f"irr-{uid}"))
    unlabelled = pylsl.StreamOutlet(pylsl.StreamInfo(f"nl-{uid}", "EEG", 3, 100.0, pylsl.cf_int16, f"nl-{uid}"))
    ch = parse_channels(resolve_stream(source_id=f"nl-{uid}"))
    assert ch.names == ["Ch1", "Ch2", "Ch3"] and ch.sfreq == 100.0 and list(ch.to_uv) == [1.0] * 3
    with pytest.raises(SourceError, match="no LSL stream"):
        resolve_stream(source_id=f"absent-{uid}", timeout=0.5)
    del irregular, unlabelled
