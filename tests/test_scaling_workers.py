"""``service.workers: 2`` on one machine: two worker processes join the membership under
``<daemon_id>-w0/-w1`` and split the streams as rendezvous hashing says, no shard arithmetic."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.bus import open_session
from daemon.core.model import save_model
from daemon.service.assignment import assign
from tests.conftest import free_port
from tests.service_fixtures import client_bus, router_bus
from tests.tiny_model import CHANNELS, synthetic, tiny_model

STREAMS = [f"w{i}" for i in range(6)]


@pytest.mark.serial
@pytest.mark.slow
def test_workers_join_the_membership_and_split_the_streams(tmp_path):
    save_model(tiny_model(), tmp_path / "tiny.npz")
    port = free_port()
    router = open_session(router_bus(port))
    client = open_session(client_bus(port))
    cfg = {"bus": client_bus(port).model_dump(),
           "service": {"model_dir": str(tmp_path), "default_model": str(tmp_path / "tiny.npz"), "workers": 2,
                       "daemon_id": "box", "status_hz": 5.0, "log_level": "warning"}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    views: dict[str, dict] = {}

    def on_view(sample) -> None:  # a Zenoh thread: a dict store, never blocks
        m = json.loads(sample.payload.to_bytes())
        views[m["daemon"]] = m

    sub = client.declare_subscriber("intentd/daemon/*/streams", on_view)
    proc = subprocess.Popen([sys.executable, "-m", "daemon", "run", "--config", str(tmp_path / "config.yaml")],
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, stderr=subprocess.DEVNULL)
    pubs = [StreamPublisher(client, "intentd", make_stream_info(s, list(CHANNELS), 160.0)) for s in STREAMS]
    data = synthetic(seed=7).data.astype(np.float32)
    ids = ["box-w0", "box-w1"]
    expected = assign(STREAMS, ids)
    want = {i: sorted(s for s in STREAMS if expected[s] == i) for i in ids}
    try:
        deadline = time.monotonic() + 60
        k = 0
        while time.monotonic() < deadline and not (
                set(views) == set(ids) and all(views[i]["streams"] == want[i] and views[i]["members"] == ids
                                               for i in ids)):
            for p in pubs:
                p.publish(data[k : k + 16], 1000.0 + k / 160.0)
            k = (k + 16) % (len(data) - 16)
            time.sleep(0.05)
        assert set(views) == set(ids), views
        for i in ids:
            assert views[i]["members"] == ids and views[i]["streams"] == want[i], (i, views[i], want)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in pubs:
            p.close()
        sub.undeclare()
        client.close()
        router.close()
