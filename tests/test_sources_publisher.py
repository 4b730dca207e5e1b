"""StreamPublisher over a real in-process Zenoh router: chunks, markers, late-joiner queryable."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from adapters.sources.publisher import (
    Rechunker,
    SourceError,
    StreamPublisher,
    chunk_bounds,
    make_stream_info,
)
from daemon.bus import open_session
from daemon.config import BusConfig
from daemon.wire import Marker, StreamInfo, decode_chunk, decode_json


@pytest.fixture
def client(endpoint: str) -> Iterator[zenoh.Session]:
    s = open_session(BusConfig(mode="client", connect=[endpoint], multicast_scouting=False))
    try:
        yield s
    finally:
        s.close()


def wait_for(pred, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_chunks_markers_and_late_joiner(endpoint: str, client: zenoh.Session) -> None:
    info = make_stream_info("cap-a", ["C3", "Cz", "C4"], 160.0, source="test", subject="S001")
    pub = StreamPublisher(client, "intentd", info)
    sub_session = open_session(BusConfig(mode="client", connect=[endpoint], multicast_scouting=False))
    got: list[zenoh.Sample] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)))

    subs = [sub_session.declare_subscriber("intentd/cap-a/*", on_sample)]
    try:
        assert wait_for(lambda: pub.eeg_publisher.matching_status.matching)
        # Late joiner: the description was put before anyone listened; the queryable answers.
        replies = list(sub_session.get("intentd/cap-a/info", timeout=5.0))
        assert len(replies) == 1 and replies[0].ok is not None
        late = decode_json(replies[0].ok.payload.to_bytes(), StreamInfo)
        assert late == info and late.channels == ["C3", "Cz", "C4"]
        assert str(replies[0].ok.encoding) == "application/json"

        rng = np.random.default_rng(0)
        data = rng.normal(size=(50, 3))
        seqs = [pub.publish(data[a:b], 100.0 + a / 160.0) for a, b in chunk_bounds(50, 16)]
        assert seqs == [0, 16, 32, 48] and pub.seq == 50
        pub.marker("left", 100.1, seq=16, duration=4.0)
        assert wait_for(lambda: len(got) >= 5)
        with lock:
            eeg = [(p, e) for k, p, e in got if k.endswith("/eeg")]
            marks = [p for k, p, e in got if k.endswith("/markers")]
        assert all(e == "application/octet-stream;intentd.eeg.v1" for _, e in eeg)
        chunks = [decode_chunk(p) for p, _ in eeg]
        assert [c.seq for c in chunks] == seqs
        assert all(c.desc_id == info.desc_id for c in chunks)
        np.testing.assert_array_equal(np.concatenate([c.data for c in chunks]), data.astype("<f4"))
        assert chunks[1].t0 == 100.0 + 16 / 160.0
        m = decode_json(marks[0], Marker)
        assert (m.label, m.t, m.seq, m.duration) == ("left", 100.1, 16, 4.0)

        # A changed description is announced and answered from then on.
        info2 = make_stream_info("cap-a", ["C3", "Cz", "C4"], 250.0)
        assert info2.desc_id != info.desc_id
        pub.update_info(info2)
        replies = list(sub_session.get("intentd/cap-a/info", timeout=5.0))
        assert decode_json(replies[0].ok.payload.to_bytes(), StreamInfo).sfreq == 250.0
    finally:
        pub.close()
        for s in subs:
            s.undeclare()
        sub_session.close()
    # After close, nobody answers and publishing is refused.
    with pytest.raises(SourceError):
        pub.publish(np.zeros((1, 3)), 0.0)
    assert list(client.get("intentd/cap-a/info", timeout=0.5)) == []


def test_bad_inputs_are_refused(client: zenoh.Session) -> None:
    with pytest.raises(SourceError, match="key chunk"):
        make_stream_info("a/b", ["C3"], 160.0)
    with pytest.raises(SourceError, match="unique"):
        make_stream_info("s", ["C3", "C3"], 160.0)
    with pytest.raises(SourceError, match="sfreq"):
        make_stream_info("s", ["C3"], -1.0)
    with StreamPublisher(client, "intentd", make_stream_info("s", ["C3", "C4"], 160.0)) as pub:
        with pytest.raises(SourceError, match="expected"):
            pub.publish(np.zeros((4, 3)), 0.0)
        with pytest.raises(SourceError, match="finite"):
            pub.publish(np.zeros((4, 2)), float("nan"))
        with pytest.raises(SourceError, match="marker"):
            pub.marker("", 0.0)
        assert pub.seq == 0


def test_rechunker_keeps_every_sample_and_first_timestamps() -> None:
    r = Rechunker(2, 5)
    data = np.arange(46.0).reshape(23, 2)
    times = np.arange(23) * 0.01
    out = []
    for a, b in [(0, 3), (3, 4), (4, 17), (17, 23)]:
        out += r.push(data[a:b], times[a:b])
    assert r.pending == 3
    np.testing.assert_array_equal(np.concatenate([c for c, _ in out]), data[:20])
    assert [t for _, t in out] == [times[0], times[5], times[10], times[15]]
    with pytest.raises(SourceError):
        r.push(np.zeros((2, 3)), np.zeros(2))
