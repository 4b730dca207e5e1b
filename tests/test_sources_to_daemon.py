"""Real sources end to end: LSL outlet / BrainFlow synthetic board -> bridge -> Zenoh -> daemon
-> decisions, with the daemon resampling 250 Hz to the model's 160 Hz."""

import asyncio
import threading
import time
import uuid

import numpy as np
import pylsl

from adapters.sources.brainflow_source import board_layout, run_brainflow_bridge
from adapters.sources.lsl import resolve_stream, run_lsl_bridge
from daemon.bus import open_session
from daemon.core.model import save_model
from tests.conftest import start_bridge
from tests.service_fixtures import Collector, client_bus, running_system
from tests.tiny_model import CHANNELS, tiny_model


def lsl_outlet(uid: str, fs: float) -> pylsl.StreamOutlet:
    info = pylsl.StreamInfo(f"eeg-{uid}", "EEG", len(CHANNELS), fs, pylsl.cf_float32, f"src-{uid}")
    chans = info.desc().append_child("channels")
    for name in CHANNELS:
        ch = chans.append_child("channel")
        ch.append_child_value("label", name)
        ch.append_child_value("unit", "microvolts")
        ch.append_child_value("type", "EEG")
    return pylsl.StreamOutlet(info)


async def run_bridge_into_daemon(tmp_path, stream, bridge_fn, push=None, seconds=4.0):
    async with running_system(tmp_path) as (svc, client, port):
        decisions = Collector(client, f"intentd/{stream}/decision", asyncio.get_running_loop())
        src = open_session(client_bus(port))
        stop, ready = threading.Event(), threading.Event()
        thread, result = start_bridge(lambda: bridge_fn(src, stop, ready), ready)
        try:
            await asyncio.get_running_loop().run_in_executor(None, ready.wait, 20)
            assert "error" not in result, result.get("error")
            if push is not None:
                await asyncio.get_running_loop().run_in_executor(None, push, seconds)
            else:
                await asyncio.sleep(seconds)
            await asyncio.sleep(0.5)
        finally:
            stop.set()
            await asyncio.get_running_loop().run_in_executor(None, thread.join, 15)
            src.close()
        assert "error" not in result, result.get("error")
        sess = svc.streams[stream].session
        status = sess.status(time.time())
        decisions.close()
        return decisions.items, status, sess


def test_lsl_outlet_to_daemon_decisions(tmp_path):
    fs = 250.0
    save_model(tiny_model(), tmp_path / "lsl.npz")
    uid = uuid.uuid4().hex[:8]
    outlet = lsl_outlet(uid, fs)
    info = resolve_stream(source_id=f"src-{uid}")
    rng = np.random.default_rng(0)

    def bridge(session, stop, ready):
        run_lsl_bridge(session, "intentd", "lsl", info, chunk=25, stop=stop, ready=ready)

    def push(seconds):
        n = int(seconds * fs)
        x = (rng.standard_normal((n, len(CHANNELS))) * 10).astype(np.float32)
        t0 = pylsl.local_clock()
        for k in range(0, n, 25):
            while pylsl.local_clock() < t0 + (k + 25) / fs:
                time.sleep(0.002)
            outlet.push_chunk(x[k : k + 25], t0 + (k + 24) / fs)

    items, status, sess = asyncio.run(run_bridge_into_daemon(tmp_path, "lsl", bridge, push))
    assert status.state == "running" and status.samples_dropped == {} and status.chunks_rejected == {}
    assert sess.info.sfreq == fs and sess.info.channels == list(CHANNELS)
    assert status.samples_in >= 0.9 * 4 * fs
    # 250 Hz in, 160 predictions per second out (after the 2 s window filled).
    outputs = status.predictions + sum(status.abstained.values())
    assert abs(outputs - status.samples_in * 160 / fs) <= 2
    assert status.predictions > 0 and len(items) > 0 and any(d["p_left"] is not None for d in items)


def test_brainflow_synthetic_board_to_daemon_at_160hz(tmp_path):
    layout = board_layout(-1)
    names = tuple(layout.eeg_names)
    save_model(tiny_model("svm", names), tmp_path / "bf.npz")

    def bridge(session, stop, ready):
        run_brainflow_bridge(session, "intentd", "bf", layout.board_id, chunk=25, stop=stop, ready=ready)

    items, status, sess = asyncio.run(run_bridge_into_daemon(tmp_path, "bf", bridge, seconds=4.0))
    assert sess.info.sfreq == 250.0 and status.state == "running"
    assert status.samples_dropped == {} and status.chunks_rejected == {}
    outputs = status.predictions + sum(status.abstained.values())
    assert status.samples_in > 600 and abs(outputs - status.samples_in * 160 / 250) <= 2
    assert status.predictions > 0 and len(items) > 0
