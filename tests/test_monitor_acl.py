"""The monitor through the shipped access control (deploy/zenoh/router-acl-tls.json5): with the
operator's certificate it reads a stream's description, EEG, decisions, status, daemon tokens
and assignment, and calibration progress; a directive or decision it tried to publish would be
denied (it publishes none)."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np

from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.bus import open_session
from daemon.config import parse_config
from daemon.config.monitor import MonitorConfig
from daemon.core.model import save_model
from daemon.monitor.bus import MonitorBus
from daemon.monitor.state import MonitorState
from daemon.service.daemon import IntentService
from tests.test_hardening_security import SecureBus, certs  # noqa: F401 - the certificates fixture
from tests.tiny_model import CHANNELS, synthetic, tiny_model

DATA = synthetic(seed=2).data


def test_the_monitor_reads_everything_with_the_operator_certificate(certs, tmp_path):  # noqa: F811
    save_model(tiny_model(), tmp_path / "s1.npz")
    sb = SecureBus(certs, tmp_path)
    with sb.router():
        zd, zs, zo = (open_session(sb.bus(role)) for role in ("daemon", "source", "operator"))

        async def main() -> MonitorState:
            stop = asyncio.Event()
            svc = IntentService(parse_config({"bus": sb.bus("daemon").model_dump(),
                                              "service": {"model_dir": str(tmp_path), "daemon_id": "d",
                                                          "status_hz": 5.0}}, {}), session=zd)
            task = asyncio.create_task(svc.run(stop))
            state = MonitorState(MonitorConfig())
            bus = MonitorBus(state, zo, asyncio.get_running_loop())
            bus.start()
            await asyncio.wait_for(svc.ready.wait(), 10)
            await asyncio.sleep(0.5)
            pub = StreamPublisher(zs, "intentd", make_stream_info("s1", CHANNELS, 160.0))
            zo.put("intentd/s1/calibration", json.dumps({  # the operator's own: calibrate runs as it
                "version": 1, "type": "calibration", "stream": "s1", "state": "recording", "trials_done": 1,
                "trials": 40, "t": time.time()}).encode())
            deadline = time.monotonic() + 15
            i = 0
            while time.monotonic() < deadline:
                pub.publish(DATA[i:i + 32].astype(np.float32), time.time())
                i = (i + 32) % (len(DATA) - 32)
                state.tick(time.time())
                v = state.streams.get("s1")
                if v and v.quality and v.decision and v.status and v.served_by == ("d",) and v.calibration:
                    break
                await asyncio.sleep(0.05)
            bus.close()
            pub.close()
            stop.set()
            await task
            return state

        try:
            state = asyncio.run(main())
        finally:
            for z in (zd, zs, zo):
                z.close()
    v = state.streams["s1"]
    assert v.info is not None and v.chunks > 0 and v.quality is not None
    assert v.decision is not None and v.decision["daemon"] == "d" and v.status["state"] == "running"
    assert v.served_by == ("d",) and state.daemons["d"]["alive"]
    assert v.calibration["state"] == "recording"
    assert not state.malformed
