"""Router restarts seen from a source: how long until decisions resume, per source reconnect setting.

    python benchmarks/router_restart.py [--trials 2] [--outage-s 3]

A real router process (``intentd router``), a real daemon process (``intentd run``, client
mode, its own reconnect settings) and a source process written from docs/wire.md alone: a plain
Zenoh client session (``zenoh.Config`` with mode, endpoint and scouting set, nothing of intentd's
bus layer) that puts the description, answers description queries and puts EEG chunks in real
time. The router is SIGKILLed for ``--outage-s`` seconds and restarted on the same port, with
the source's ``connect/retry`` left at Zenoh's default (``zenoh_default``) or set to the daemon's
values (``daemon_settings``, the recommendation in docs/wire.md). This process watches the
decisions through its own session (with the daemon's settings).

Prints one JSON object: per setting, per trial, the seconds from the router's return to the first
decision (``resume_s``) and to the first full-window one (``full_s``), and the medians; and whether
the daemon survived every outage with the same pid.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daemon.bus import free_port, open_session  # noqa: E402
from daemon.bus.session import RECONNECT_RETRY  # noqa: E402
from daemon.config import BusConfig  # noqa: E402
from daemon.core.model import save_model  # noqa: E402
from tests.hardening_fixtures import start_router, stop_router  # noqa: E402
from tests.tiny_model import tiny_model  # noqa: E402

CHANNELS = ("C3", "C4", "CZ", "PZ")
SFREQ, CHUNK = 160.0, 16


def log(msg: str) -> None:
    print(f"[router_restart {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def run_source(port: int, retry: str, stream: str) -> int:
    """The source process: only zenoh and the wire layout of docs/wire.md."""
    import zenoh

    from daemon.wire import encode_chunk  # the byte layout of docs/wire.md, "EEG chunk"

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if retry == "daemon_settings":
        conf.insert_json5("connect/retry", json.dumps(RECONNECT_RETRY))
    z = zenoh.open(conf)
    info = json.dumps({"version": 1, "type": "stream_info", "stream": stream, "channels": list(CHANNELS),
                       "sfreq": SFREQ, "dtype": "float32", "desc_id": 7}).encode()
    info_key = f"intentd/{stream}/info"
    queryable = z.declare_queryable(info_key, lambda q: q.reply(info_key, info))
    z.put(info_key, info)
    eeg = z.declare_publisher(f"intentd/{stream}/eeg")
    stop = False

    def on_term(*_):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    data = (np.random.default_rng(3).standard_normal((int(SFREQ * 20), len(CHANNELS))) * 10).astype(np.float32)
    start, k = time.monotonic(), 0
    print("source up", file=sys.stderr, flush=True)
    while not stop:
        i = (k * CHUNK) % (len(data) - CHUNK)
        eeg.put(encode_chunk(data[i : i + CHUNK], k * CHUNK, 1000.0 + k * CHUNK / SFREQ, 7))
        k += 1
        time.sleep(max(0.0, start + k * CHUNK / SFREQ - time.monotonic()))
    eeg.undeclare()
    queryable.undeclare()
    z.close()
    return 0


async def trial(port: int, router: subprocess.Popen, outage: float, decisions: list) -> tuple[subprocess.Popen, dict]:
    """Kill the router, wait ``outage`` s, restart it; the seconds until decisions resume."""
    deadline = time.monotonic() + 30
    while not any(r != "warmup" and t > time.time() - 0.5 for t, r in decisions):
        if time.monotonic() > deadline:
            raise RuntimeError("no steady decisions before the outage")
        await asyncio.sleep(0.05)
    router.kill()
    router.wait()
    stop_router(router)
    await asyncio.sleep(outage)
    router = start_router(port)
    t_up = time.time()
    n = len(decisions)
    deadline = time.monotonic() + 30
    resume = full = None
    while full is None and time.monotonic() < deadline:
        for t, r in decisions[n:]:
            if t >= t_up:
                resume = resume if resume is not None else t - t_up
                if r != "warmup":
                    full = t - t_up
                    break
        await asyncio.sleep(0.02)
    return router, {"resume_s": None if resume is None else round(resume, 3),
                    "full_s": None if full is None else round(full, 3)}


async def bench(args, port: int, cfg_path: Path) -> dict:
    loop = asyncio.get_running_loop()
    router = start_router(port)
    daemon = subprocess.Popen([sys.executable, "-m", "daemon", "run", "--config", str(cfg_path)], cwd=ROOT,
                              env={**os.environ, "INTENTD__SERVICE__DAEMON_ID": "rr-daemon"},
                              stderr=subprocess.DEVNULL)
    pid = daemon.pid
    watcher = open_session(BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    decisions: list[tuple[float, str]] = []
    sub = watcher.declare_subscriber("intentd/*/decision", lambda s: loop.call_soon_threadsafe(
        decisions.append, (time.time(), json.loads(s.payload.to_bytes())["reason"])))
    out: dict = {"outage_s": args.outage_s, "trials": args.trials, "daemon_retry": RECONNECT_RETRY,
                 "zenoh_default_retry": {"period_init_ms": 1000, "period_max_ms": 4000, "period_increase_factor": 2}}
    try:
        for setting in ("zenoh_default", "daemon_settings"):
            # A stream of its own per setting (a new source restarts its sequence numbers).
            source = subprocess.Popen([sys.executable, __file__, "--role", "source", "--port", str(port),
                                       "--retry", setting, "--stream", f"rr-{setting}"], cwd=ROOT,
                                      stderr=subprocess.DEVNULL)
            rows = []
            try:
                for k in range(args.trials):
                    router, row = await trial(port, router, args.outage_s, decisions)
                    log(f"{setting} trial {k}: {row}")
                    rows.append(row)
            finally:
                source.terminate()
                source.wait(timeout=10)
            out[setting] = {
                "trials": rows,
                "resume_s_median": _median([r["resume_s"] for r in rows]),
                "full_s_median": _median([r["full_s"] for r in rows]),
            }
            await asyncio.sleep(1.0)
        out["daemon_survived_same_pid"] = daemon.poll() is None and daemon.pid == pid
    finally:
        sub.undeclare()
        watcher.close()
        if daemon.poll() is None:
            daemon.terminate()
        out["daemon_exit"] = daemon.wait(timeout=10)
        stop_router(router)
    return out


def _median(values: list) -> float | None:
    vals = [v for v in values if v is not None]
    return round(float(np.median(vals)), 3) if len(vals) == len(values) and vals else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=2, help="outages per source setting")
    ap.add_argument("--outage-s", type=float, default=3.0, help="seconds the router stays dead")
    ap.add_argument("--role", choices=["bench", "source"], default="bench", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--retry", default="zenoh_default", help=argparse.SUPPRESS)
    ap.add_argument("--stream", default="rr", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "source":
        return run_source(args.port, args.retry, args.stream)
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        save_model(tiny_model(channels=CHANNELS), tmp_path / "tiny.npz")
        cfg = {"bus": {"mode": "client", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False},
               "service": {"model_dir": str(tmp_path), "default_model": str(tmp_path / "tiny.npz"),
                           "log_level": "warning"},
               "engine": {"decision": {"threshold": 0.55, "queue": 8}}}
        (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
        out = asyncio.run(bench(args, port, tmp_path / "config.yaml"))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
