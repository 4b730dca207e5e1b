"""A real EEGMMIDB run published chunk by chunk over Zenoh; the daemon's decisions, received
over Zenoh, equal the batch path's computed offline for the same samples and model."""

import asyncio
import struct

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.core.engine import StreamEngine
from daemon.core.model import save_model
from tests.engine_fixtures import recording, trained
from tests.service_fixtures import Collector, running_system

CHUNK = 16


def offline_decisions(model, data, decision_cfg):
    with threadpool_limits(1):
        eng = StreamEngine(model, 160.0, decision_cfg)
        return [eng.process(data[i : i + CHUNK]).decisions[-1] for i in range(0, len(data), CHUNK)]


@pytest.mark.realdata
def test_decisions_over_zenoh_equal_batch_path(shared_data, tmp_path):
    res = trained(shared_data, "svm")
    save_model(res.model, tmp_path / "s001.npz")
    rec = recording(shared_data, 1, 7)
    n = 3200  # 20 s
    data = rec.data[:n].astype(np.float32)  # as published on the wire

    async def main():
        async with running_system(tmp_path) as (svc, client, _):
            loop = asyncio.get_running_loop()
            decisions = Collector(client, "intentd/s001/decision", loop)
            info = make_stream_info("s001", rec.channels, rec.sfreq, source="test")
            pub = StreamPublisher(client, "intentd", info)
            await asyncio.sleep(0.3)
            for k, i in enumerate(range(0, n, CHUNK)):
                pub.publish(data[i : i + CHUNK], t0=1000.0 + i / rec.sfreq)
                if k % 20 == 19:
                    await asyncio.sleep(0.05)  # let the daemon keep up (no overflow by design)
            got = await decisions.wait_for(n // CHUNK, timeout=60)
            status = svc.streams["s001"].session.status(0.0)
            decisions.close()
            pub.close()
            return got, status

    got, status = asyncio.run(main())
    expected = offline_decisions(res.model, data.astype(np.float64), parse_decision())
    assert len(got) == len(expected)
    assert status.samples_dropped == {} and status.chunks_rejected == {}
    labels = [g["label"] for g in got]
    assert labels == [e.label for e in expected]
    assert [g["reason"] for g in got] == [e.reason for e in expected]
    for g, e in zip(got, expected, strict=True):
        if e.p_left is None:
            assert g["p_left"] is None
        else:
            assert abs(g["p_left"] - e.p_left) < 1e-9 and abs(g["p_right"] - e.p_right) < 1e-9
    assert any(g["label"] != "none" for g in got) and any(g["p_left"] is not None for g in got)
    assert got[-1]["seq"] == n - 1 and abs(got[-1]["t_source"] - (1000.0 + (n - 1) / 160.0)) < 1e-9
    assert got[-1]["model_id"] == res.model.model_id


def parse_decision():
    from daemon.config import parse_config

    return parse_config({"engine": {"decision": {"threshold": 0.55, "queue": 8}}}, {}).engine.decision


@pytest.mark.realdata
def test_hand_built_bytes_following_wire_md(shared_data, tmp_path):
    """A publisher that uses only struct/numpy/json and docs/wire.md, not our encoder."""
    import json

    res = trained(shared_data, "svm")
    save_model(res.model, tmp_path / "raw.npz")
    rec = recording(shared_data, 1, 7)
    # Reversed channel order and two extra channels: the daemon matches by name.
    chans = list(reversed(rec.channels)) + ["EXTRA1", "EXTRA2"]
    data = np.concatenate([rec.data[:1600, ::-1], np.zeros((1600, 2))], axis=1)

    async def main():
        async with running_system(tmp_path) as (svc, client, _):
            loop = asyncio.get_running_loop()
            decisions = Collector(client, "intentd/raw/decision", loop)
            desc = {"version": 1, "type": "stream_info", "stream": "raw", "channels": chans,
                    "sfreq": 160.0, "dtype": "float64", "units": "uV", "scale": 1.0, "desc_id": 42}
            client.put("intentd/raw/info", json.dumps(desc).encode())
            await asyncio.sleep(0.2)
            for seq in range(0, 1600, 32):
                block = data[seq : seq + 32]
                header = struct.pack("<4sBBHIIQd", b"IEEG", 1, 2, block.shape[1], block.shape[0], 42, seq,
                                     5.0 + seq / 160.0)
                client.put("intentd/raw/eeg", header + block.astype("<f8").tobytes())
                await asyncio.sleep(0.005)
            got = await decisions.wait_for(50)
            decisions.close()
            return got

    got = asyncio.run(main())
    expected = offline_decisions(res.model, rec.data[:1600], parse_decision())
    # Chunks of 32 here: compare the decision of every second 16-sample chunk.
    exp = expected[1::2]
    assert [g["label"] for g in got] == [e.label for e in exp]
    for g, e in zip(got, exp, strict=True):
        if e.p_left is not None:
            assert abs(g["p_left"] - e.p_left) < 1e-9
