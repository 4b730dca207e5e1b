"""Soak: N streams x 64 channels at 160 Hz in real time through a daemon process for a duration.

    python benchmarks/soak.py --seconds 3600 --streams 8          # the 1-hour target
    python benchmarks/soak.py --seconds 120 --streams 8           # the CI version

A real router process (``intentd router``) and a real daemon (``intentd run`` with
``service.workers`` worker processes) on loopback; this process publishes every stream in real
time (chunks of ``--chunk`` samples, Zenoh congestion control BLOCK as the shipped sources do)
and receives every decision. Prints one JSON object: samples published / taken in by the daemon,
drops (every sample the daemon counted as dropped plus any it never saw), decisions received vs
chunks published, latency percentiles from publishing a chunk to receiving its decision here
(stamped in the subscriber callback, same host clock), and the resident
memory (RSS, daemon supervisor + workers) after the warm-up and at the end.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adapters.sources.publisher import StreamPublisher, make_stream_info  # noqa: E402
from daemon.bus import free_port, open_session  # noqa: E402
from daemon.config import BusConfig  # noqa: E402

SFREQ = 160.0


def rss_kb(pid: int) -> int:
    """VmRSS of ``pid`` and all its descendants, kB (0 for processes that are gone)."""
    total = 0
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                total += int(line.split()[1])
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return total
    return total + sum(rss_kb(int(c)) for c in children)


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p95": None, "p99": None, "max": None}
    a = np.asarray(values) * 1e3
    return {"p50": round(float(np.percentile(a, 50)), 2), "p95": round(float(np.percentile(a, 95)), 2),
            "p99": round(float(np.percentile(a, 99)), 2), "max": round(float(a.max()), 2)}


async def soak(args, port: int, channels: list[str], daemon: subprocess.Popen) -> dict:
    loop = asyncio.get_running_loop()
    client = open_session(BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    names = [f"soak{i:02d}" for i in range(args.streams)]
    sent: dict[tuple[str, int], float] = {}
    latencies: list[float] = []
    decisions = dict.fromkeys(names, 0)
    status: dict[str, dict] = {}
    tokens: set[str] = set()

    def on_decision(t_received: float, payload: bytes) -> None:
        d = json.loads(payload)
        decisions[d["stream"]] = decisions.get(d["stream"], 0) + 1
        t = sent.pop((d["stream"], d["seq"]), None)
        if t is not None:  # send -> receipt here (t_published would leave out the way back)
            latencies.append(t_received - t)

    def on_status(payload: bytes) -> None:
        s = json.loads(payload)
        status[s["stream"]] = s

    subs = [
        client.declare_subscriber("intentd/*/decision", lambda s: loop.call_soon_threadsafe(
            on_decision, time.time(), s.payload.to_bytes())),
        client.declare_subscriber("intentd/*/status", lambda s: loop.call_soon_threadsafe(
            on_status, s.payload.to_bytes())),
        client.liveliness().declare_subscriber("intentd/daemon/*", lambda s: loop.call_soon_threadsafe(
            tokens.add, str(s.key_expr)), history=True),
    ]
    try:
        deadline = time.monotonic() + 60
        while len(tokens) < args.workers:
            if time.monotonic() > deadline or daemon.poll() is not None:
                raise RuntimeError(f"daemon not ready ({len(tokens)} of {args.workers} workers)")
            await asyncio.sleep(0.05)
        rss_launch = rss_kb(daemon.pid)
        rng = np.random.default_rng(1)
        data = (rng.standard_normal((int(SFREQ * 20), len(channels))) * 20).astype(np.float32)
        pubs = [StreamPublisher(client, "intentd", make_stream_info(n, channels, SFREQ, source="soak")) for n in names]
        await asyncio.sleep(1.0)  # descriptions reach the daemon
        chunk, n_chunks = args.chunk, int(args.seconds * SFREQ / args.chunk)
        t_start = time.monotonic()
        rss_start = None
        period = chunk / SFREQ
        for k in range(n_chunks):
            i = (k * chunk) % (len(data) - chunk)
            for name, pub in zip(names, pubs, strict=True):
                seq = pub.seq
                sent[(name, seq + chunk - 1)] = time.time()
                pub.publish(data[i : i + chunk], 1000.0 + seq / SFREQ)
            if rss_start is None and time.monotonic() - t_start >= args.warmup:
                rss_start = rss_kb(daemon.pid)
            delay = t_start + (k + 1) * period - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            else:
                await asyncio.sleep(0)
        elapsed = time.monotonic() - t_start
        rss_end = rss_kb(daemon.pid)
        # Drain: every decision in flight arrives, then one more status round.
        t_drain = time.monotonic()
        while sum(decisions.values()) < n_chunks * len(names) and time.monotonic() - t_drain < 10:
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.5)
        for p in pubs:
            p.close()
    finally:
        for s in subs:
            s.undeclare()
        client.close()
    published = n_chunks * chunk * len(names)
    taken = sum(s.get("samples_in", 0) for s in status.values())
    dropped = {}
    for s in status.values():
        for k, v in s.get("samples_dropped", {}).items():
            dropped[k] = dropped.get(k, 0) + v
    rejected = {}
    for s in status.values():
        for k, v in s.get("chunks_rejected", {}).items():
            rejected[k] = rejected.get(k, 0) + v
    unseen = published - taken - sum(v for k, v in dropped.items() if k != "nonfinite")
    rss_start = rss_start or rss_launch
    return {
        "streams": len(names), "channels": len(channels), "sfreq": SFREQ, "chunk": chunk, "workers": args.workers,
        "seconds": round(elapsed, 1), "realtime_factor": round(args.seconds / elapsed, 3),
        "samples_in": published, "samples_out": taken,
        "drops": sum(dropped.values()) + max(0, unseen), "dropped_by_reason": dropped, "unseen": unseen,
        "chunks_rejected": rejected,
        "decisions": sum(decisions.values()), "decisions_expected": n_chunks * len(names),
        "latency_ms": percentiles(latencies),
        "rss_mb": {"launch": round(rss_launch / 1024, 1), "start": round(rss_start / 1024, 1),
                   "end": round(rss_end / 1024, 1)},
        "rss_growth_pct": round(100.0 * (rss_end - rss_start) / rss_start, 2),
        "warmup_s": args.warmup,
    }


def synthetic_model(path: Path) -> Path:
    """A 64-channel SVM on synthetic EEG (24 trials, stride 32: ~100 support vectors)."""
    from benchmarks.tick import synthetic_eeg
    from daemon.config import parse_config
    from daemon.core.model import save_model
    from daemon.offline.fitting import LabelledData, fit_model

    engine = parse_config({"engine": {"features": {"train_stride": 32}}}, {}).engine
    rng = np.random.default_rng(0)
    n = 24
    data = synthetic_eeg(64, n, 0)
    labels = np.repeat(rng.integers(0, 2, n), 160).astype(np.int8)
    item = LabelledData(data, SFREQ, [f"ch{i}" for i in range(64)], labels, np.repeat(np.arange(n), 160))
    save_model(fit_model([item], engine, {"dataset": "synthetic (benchmarks/soak.py)"}).model, path)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--streams", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2, help="service.workers of the daemon (default 2)")
    ap.add_argument("--chunk", type=int, default=16, help="samples per chunk (default 16 = 10 chunks/s)")
    ap.add_argument("--model", help="model artifact to serve (default: a small synthetic 64-channel SVM, "
                    "trained here in ~10 s; pass a real subject's model for realistic support vectors)")
    ap.add_argument("--warmup", type=float, default=None,
                    help="seconds before the start RSS is taken (default: 10%% of the run, 5..60 s)")
    args = ap.parse_args()
    # stdout carries the JSON only: native libraries (zenoh's Rust log) here and in the child
    # processes, which inherit fd 1, write to stderr instead.
    json_out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    if args.warmup is None:
        args.warmup = min(60.0, max(5.0, 0.1 * args.seconds))
    from daemon.core.model import load_model

    port = free_port()
    procs: list[subprocess.Popen] = []
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmpd = Path(tmp)
            model_path = Path(args.model) if args.model else synthetic_model(tmpd / "model.npz")
            model = load_model(model_path)
            channels = list(model.channels)
            router = subprocess.Popen([sys.executable, "-m", "daemon", "router", "--no-multicast",
                                       "--listen", f"tcp/127.0.0.1:{port}"], cwd=ROOT, env=env,
                                      stderr=subprocess.PIPE, text=True)
            procs.append(router)
            assert router.stderr is not None and "listening" in router.stderr.readline()
            # Keep draining the router's stderr: a full pipe would block it mid-run.
            threading.Thread(target=shutil.copyfileobj, args=(router.stderr, sys.stderr), daemon=True).start()
            cfg = {"bus": {"mode": "client", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False},
                   "service": {"model_dir": str(tmpd), "default_model": str(model_path.resolve()),
                               "workers": args.workers, "log_level": "warning",
                               # A fixed id, so that the workers (soak-w0, -w1, ...) split the streams
                               # the same way in every run: 2/2 of 4 streams, 2/6 of 8
                               # (rendezvous hashing, docs/scaling.md).
                               "daemon_id": "soak"}}
            (tmpd / "config.yaml").write_text(yaml.safe_dump(cfg))
            daemon = subprocess.Popen([sys.executable, "-m", "daemon", "run", "--config", str(tmpd / "config.yaml")],
                                      cwd=ROOT, env=env)
            procs.append(daemon)
            result = asyncio.run(soak(args, port, channels, daemon))
            result["model"] = {"classifier": model.classifier, "channels": model.n_channels,
                               "support_vectors": int(model.params["support_vectors"].shape[0])
                               if "support_vectors" in model.params else None,
                               "source": model.provenance.get("dataset")}
            daemon.send_signal(signal.SIGTERM)
            result["daemon_exit"] = daemon.wait(timeout=20)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    print(json.dumps(result), file=json_out, flush=True)
    ok = result["drops"] == 0 and result["decisions"] == result["decisions_expected"] and result["daemon_exit"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
