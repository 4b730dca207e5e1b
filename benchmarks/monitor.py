"""The monitor's CPU under load: ``intentd monitor`` (its own process, as deployed) reading N
streams of C channels at 160 Hz (chunks of 16 samples, a decision per chunk, a status a second)
and a robot state at 50 Hz, with one page connected over the WebSocket. Prints JSON: the
monitor's CPU time over the measured span as a fraction of one core, the pushes the page
received per second and their mean size. Exits non-zero when the page received nothing.

A router runs in this process, which also publishes everything (in real time) and is the page.

    python benchmarks/monitor.py [--streams 8] [--channels 64] [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import yaml

from daemon.bus import free_port, open_session
from daemon.config import BusConfig
from daemon.wire import encode_chunk
from daemon.wire.describe import describe_stream

ROOT = Path(__file__).resolve().parents[1]
FS, CHUNK = 160.0, 16


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def publish(session, names: list[str], channels: list[str], stop_at: float) -> int:
    """Real-time EEG, decisions, statuses and robot states until ``stop_at``; returns chunks sent."""
    rng = np.random.default_rng(0)
    infos = {n: describe_stream(n, channels, FS) for n in names}
    for n, info in infos.items():
        session.put(f"intentd/{n}/info", info.encode())
    block = (10 * rng.standard_normal((int(FS * 4), len(channels)))).astype(np.float32)
    seq, sent, t0 = 0, 0, time.time()
    robot = {"version": 1, "type": "robot_state", "task": "idle", "ee_pos": [0, 0, 0], "q": [0.0] * 7,
             "qd": [0.0] * 7}
    while time.time() < stop_at:
        t = t0 + seq / FS
        rows = block[seq % len(block): seq % len(block) + CHUNK]
        for n, info in infos.items():
            session.put(f"intentd/{n}/eeg", encode_chunk(rows, seq, t, info.desc_id))
            p = float(rng.uniform())
            session.put(f"intentd/{n}/decision", json.dumps({
                "version": 1, "type": "decision", "stream": n, "label": "none", "p_left": 1 - p, "p_right": p,
                "p_rest": 0.5, "reason": "no_majority", "votes_left": 0, "votes_right": 0, "seq": seq,
                "t_source": t, "t_published": time.time(), "daemon": "bench"}).encode())
            if seq % int(FS) == 0:
                session.put(f"intentd/{n}/status", json.dumps({
                    "version": 1, "type": "status", "stream": n, "state": "running", "samples_in": seq,
                    "latency_ms": {"p50": 1.0, "p99": 3.0}, "t": time.time()}).encode())
            sent += 1
        for _ in range(5):  # 50 Hz robot states (5 per 10 Hz chunk period)
            session.put("intentd/robot/state", json.dumps({**robot, "t": time.time() - t0}).encode())
        seq += CHUNK
        time.sleep(max(0.0, t0 + seq / FS - time.time()))
    return sent


async def page(url: str, seconds: float) -> tuple[int, int]:
    from aiohttp import ClientSession

    n = size = 0
    async with ClientSession() as http, http.ws_connect(url.replace("http", "ws", 1) + "ws") as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = await ws.receive(timeout=5)
            n += 1
            size += len(msg.data)
    return n, size


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--streams", type=int, default=8)
    ap.add_argument("--channels", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=20.0, help="measured span (after 5 s of warm-up)")
    args = ap.parse_args()
    port, web = free_port(), free_port()
    router = open_session(BusConfig(mode="router", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    bus = BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
    tmp = Path(tempfile.mkdtemp(prefix="intentd-bench-monitor-"))
    (tmp / "config.yaml").write_text(yaml.safe_dump({"bus": bus.model_dump(), "monitor": {"port": web}}))
    proc = subprocess.Popen([sys.executable, "-m", "daemon", "monitor", "--config", str(tmp / "config.yaml")],
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
    source = open_session(bus)
    try:
        line = proc.stderr.readline()
        if "intentd monitor: http" not in line:
            raise SystemExit(f"the monitor did not start: {line}{proc.stderr.read()[-2000:]}")
        url = line.split(": ", 1)[1].strip()
        names = [f"bench{k}" for k in range(args.streams)]
        channels = [f"E{k}" for k in range(args.channels)]
        warm = 5.0
        loop = asyncio.new_event_loop()
        result: dict = {}
        end = time.time() + warm + args.seconds + 0.5
        pub = threading.Thread(target=lambda: result.update(chunks=publish(source, names, channels, end)))
        pub.start()
        time.sleep(warm)
        cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
        pushes, size = loop.run_until_complete(page(url, args.seconds))
        cpu1, t1 = cpu_seconds(proc.pid), time.monotonic()
        pub.join()
        loop.close()
        with urllib.request.urlopen(url + "snapshot.json") as r:
            snap = json.loads(r.read())
        out = {
            "streams": args.streams, "channels": args.channels, "sfreq": FS, "chunk": CHUNK,
            "seconds": round(t1 - t0, 2),
            "monitor_cpu_fraction_of_one_core": round((cpu1 - cpu0) / (t1 - t0), 4),
            "pushes_per_s": round(pushes / (t1 - t0), 2), "mean_push_bytes": round(size / max(pushes, 1)),
            "streams_seen": len(snap["streams"]),
            "streams_with_quality": sum(1 for s in snap["streams"].values() if s["quality"]),
            "monitor_dropped": snap["counters"]["dropped"], "malformed": snap["counters"]["malformed"],
            "chunks_published": result.get("chunks"), "cpus": os.cpu_count(),
        }
        print(json.dumps(out, indent=2))
        return 0 if pushes and out["streams_with_quality"] == args.streams else 1
    finally:
        proc.terminate()
        proc.wait(10)
        source.close()
        router.close()


if __name__ == "__main__":
    sys.exit(main())
