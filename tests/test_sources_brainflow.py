"""BrainFlow SYNTHETIC board (250 Hz) -> bridge -> Zenoh router -> subscriber decoding the wire."""

from __future__ import annotations

import gc
import threading
import time

import numpy as np
import pytest
import zenoh
from brainflow.board_shim import BoardIds, BoardShim, BrainFlowInputParams

from adapters.sources.brainflow_source import (
    OwnedBoard,
    board_id_from_text,
    board_layout,
    marker_label,
    run_brainflow_bridge,
)
from adapters.sources.publisher import SourceError, StreamPublisher
from daemon.bus import open_session
from daemon.config import BusConfig
from daemon.wire import Marker, StreamInfo, decode_chunk, decode_json
from tests.conftest import free_port, query_replies, start_bridge

SYNTH = int(BoardIds.SYNTHETIC_BOARD.value)



def test_synthetic_board_to_zenoh_at_250_hz_with_names_seq_and_markers() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(BusConfig(mode="router", listen=[ep], multicast_scouting=False))
    bus = BusConfig(mode="client", connect=[ep], multicast_scouting=False)
    src, dst = open_session(bus), open_session(bus)
    lock = threading.Lock()
    got: dict[str, list] = {"eeg": [], "markers": []}

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got.setdefault(str(sample.key_expr).rsplit("/", 1)[1], []).append((time.time(), sample.payload.to_bytes()))

    sub = dst.declare_subscriber("intentd/bf/*", on)
    stop, ready = threading.Event(), threading.Event()
    boards: list[BoardShim] = []
    pubs: list[StreamPublisher] = []
    thread, result = start_bridge(lambda: run_brainflow_bridge(
        src, "intentd", "bf", SYNTH, chunk=25, stop=stop, ready=ready,
        on_board=boards.append, on_publisher=pubs.append,
    ), ready)
    try:
        assert ready.wait(20) and "error" not in result, result.get("error")
        (reply,) = query_replies(dst, "intentd/bf/info")
        info = decode_json(reply, StreamInfo)
        time.sleep(0.5)
        boards[0].insert_marker(2.0)  # "right"
        time.sleep(1.5)
    finally:
        stop.set()
        thread.join(20)
        # The last chunk leaves as the bridge returns: let it arrive before unsubscribing
        # (seen in CI: 500 of 501 samples).
        deadline = time.monotonic() + 5.0
        while "stats" in result and time.monotonic() < deadline:
            with lock:
                delivered = sum(decode_chunk(p).n_samples for _, p in got["eeg"])
            if delivered >= result["stats"].samples:
                break
            time.sleep(0.02)
        sub.undeclare()
        dst.close()
        src.close()
        router.close()
    assert "error" not in result, result.get("error")
    assert info.sfreq == 250.0 and info.units == "uV"
    assert info.channels == BoardShim.get_eeg_names(SYNTH)
    assert info.channels[:4] == ["Fz", "C3", "Cz", "C4"] and len(info.channels) == 16
    with lock:
        chunks = [decode_chunk(p) for _, p in got["eeg"]]
        markers = [decode_json(p, Marker) for _, p in got["markers"]]
    assert len(chunks) >= 10
    # Contiguous sequence numbers from 0: no sample lost or repeated.
    seqs = [c.seq for c in chunks]
    assert seqs[0] == 0 and all(b.seq == a.seq + a.n_samples for a, b in zip(chunks, chunks[1:], strict=False))
    assert all(c.n_samples == 25 for c in chunks[:-1]) and all(c.n_channels == 16 for c in chunks)
    assert result["stats"].samples == sum(c.n_samples for c in chunks)
    # ~250 Hz: the board's own timestamps advance by 1/250 s per sample.
    rate = (chunks[-1].seq - chunks[0].seq) / (chunks[-1].t0 - chunks[0].t0)
    print(f"BrainFlow synthetic board: {rate:.1f} Hz over {len(chunks)} chunks")
    assert 225.0 < rate < 275.0
    assert abs(chunks[0].t0 - time.time()) < 60
    data = np.concatenate([c.data for c in chunks])
    assert np.isfinite(data).all() and data.std() > 0
    (m,) = markers
    assert m.label == "right" and 0 <= m.seq < chunks[-1].seq + chunks[-1].n_samples
    k = m.seq // 25
    assert abs(m.t - (chunks[k].t0 + (m.seq - chunks[k].seq) / 250.0)) < 0.1


def test_a_second_bridge_to_a_streaming_board_fails_and_leaves_it_streaming() -> None:
    # BrainFlow has one session per board and parameters in a process: a second bridge, or a
    # stale board object collected late, must not release the running bridge's board.
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(BusConfig(mode="router", listen=[ep], multicast_scouting=False))
    src = open_session(BusConfig(mode="client", connect=[ep], multicast_scouting=False))
    stop, ready = threading.Event(), threading.Event()
    boards: list[BoardShim] = []
    thread, result = start_bridge(lambda: run_brainflow_bridge(
        src, "intentd", "bf1", SYNTH, stop=stop, ready=ready, on_board=boards.append
    ), ready)
    try:
        assert ready.wait(20) and "error" not in result, result.get("error")
        with pytest.raises(SourceError, match="already streaming in this process"):
            run_brainflow_bridge(src, "intentd", "bf2", SYNTH, duration=0.5)
        stale = OwnedBoard(SYNTH, BrainFlowInputParams())
        assert stale.is_prepared() and not stale.owns_session  # BrainFlow's shared session
        del stale
        gc.collect()
        assert boards[0].is_prepared() and boards[0].owns_session
        time.sleep(0.3)
    finally:
        stop.set()
        thread.join(20)
        src.close()
        router.close()
    assert "error" not in result, result.get("error")
    assert result["stats"].samples > 0
    assert not boards[0].is_prepared() and not boards[0].owns_session


def test_board_descriptions_and_bad_inputs() -> None:
    assert board_id_from_text("SYNTHETIC_BOARD") == SYNTH == board_id_from_text("synthetic")
    assert board_id_from_text("-1") == SYNTH
    with pytest.raises(SourceError, match="unknown BrainFlow board"):
        board_id_from_text("no-such-board")
    layout = board_layout(SYNTH)
    assert layout.sfreq == 250.0 and len(layout.eeg_rows) == 16 and layout.marker_row is not None
    cyton = board_layout(int(BoardIds.CYTON_BOARD.value))
    assert cyton.eeg_names == ["Fp1", "Fp2", "C3", "C4", "P7", "P8", "O1", "O2"]
    with pytest.raises(SourceError):
        board_layout(123456)
    assert marker_label(1.0, {"1": "left"}) == "left" and marker_label(7.0, {}) == "7"
