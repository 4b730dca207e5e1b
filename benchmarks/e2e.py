"""End-to-end over loopback Zenoh: publish -> decision latency, and how many 160 Hz streams
(64 channels, or the channels of ``--model``) one daemon sustains with zero dropped samples,
for intentd's engine and for the straightforward per-sample implementation, side by side in
one run. A run in which nothing is decided exits non-zero.

A router runs in this process; the daemon runs in a child process (``--role daemon``) as it
would in production; this process publishes N streams in real time (chunks of 16 samples,
10 per second each) and receives the decisions. A level is sustained when no sample was
dropped and every chunk's decision arrived, with decision latency p99 below
``--max-latency-ms`` (i.e. the daemon keeps up in real time rather than queueing).

Defaults: the throughput sweep runs ``--workers`` daemon processes (default: one per core) on
a subject-1 model trained on every ``--train-stride``-th window (4: 996 support vectors;
``--model`` serves another artifact); the latency of one stream with chunks of ``--latency-chunk`` (4) samples is measured
with 1 worker and with ``--workers`` workers, and the JSON says which is which.

    python benchmarks/e2e.py [--seconds 6] [--levels 1 4 8 12 16 20 24] [--model PATH] [--fast-mode]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from daemon.bus import open_session
from daemon.config import BusConfig, parse_config
from daemon.core.engine import StreamEngine, regularized
from daemon.core.features import TangentSpace, window_covariance
from daemon.core.model import Model, load_model, save_model
from daemon.wire import encode_chunk

CHUNK = 16
SFREQ = 160.0
ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


class BaselineEngine(StreamEngine):
    """The straightforward live path: per sample, the covariance of each branch's whole window
    from scratch, a fresh tangent projection per branch (P^-1/2 recomputed, as pyriemann's
    transform does) and the classifier (both stages of a model with a rest stage) on a batch of
    one. Same DSP and decision policy, same outputs."""

    def process(self, x, t0=None):  # noqa: ARG002 - same signature as the live engine
        from daemon.core.engine import ChunkResult, Reason, is_bank
        from daemon.core.features.filterbank import branch_sources

        x = np.asarray(x, dtype=np.float64)
        y = self.chain.process(x)  # (m, n) or, with a filter bank, (m, n_bands, n)
        bank = is_bank(self.engine)
        windows = [w for _, w in self.engine.branches]
        sources = branch_sources(self.engine.dsp.bands, self.engine.branches) if bank else [None]
        refs = self.model.reference if bank else [self.model.reference]
        ring = getattr(self, "_ring", np.zeros((0, *y.shape[1:])))
        proba, decisions = [], []
        for i, row in enumerate(y):
            ring = np.concatenate([ring, row[None]])[-max(windows):]
            if len(ring) < max(windows):
                decisions.append(self.policy.step(None, 0.0, Reason.WARMUP, i, 0.0)[0])
                proba.append([np.nan, np.nan])
                continue
            parts = []
            for w, src, ref in zip(windows, sources, refs, strict=True):
                r = ring[-w:] if src is None else ring[-w:, src]
                cov = regularized(window_covariance(r)[None], self.engine)
                parts.append(TangentSpace(ref).transform(cov)[0])
            p = self.evaluator.predict_proba(np.concatenate(parts, axis=1))[0]
            p_rest = float(p[2]) if self.has_rest else 0.0
            decisions.append(self.policy.step(p[:2], p_rest, None, i, 0.0)[0])
            proba.append(p[:2])
        self._ring = ring
        return ChunkResult(np.asarray(proba).reshape(-1, 2), decisions, np.arange(len(x)))


def make_model(path: Path, stride: int = 4) -> Model:
    """A 64-channel model: subject 1 of EEGMMIDB when present (realistic support vectors)."""
    from daemon.datasets import load_eegmmidb
    from daemon.offline.fitting import LabelledData, fit_model
    from daemon.offline.labelling import cue_labels

    engine = parse_config({"engine": {"features": {"train_stride": stride}}}, {}).engine
    if (SHARED / "MNE-eegbci-data").is_dir():
        recs = load_eegmmidb(1, [3, 7], SHARED)
        items = []
        for r in recs:
            lab, tri = cue_labels(r.n_samples, r.events, r.sfreq)
            items.append(LabelledData(r.data, r.sfreq, r.channels, lab, tri))
        source = "eegmmidb S001 runs 3,7"
    else:
        sys.path.insert(0, str(ROOT))
        from benchmarks.tick import synthetic_eeg

        rng = np.random.default_rng(0)
        data = synthetic_eeg(64, 240, 0)
        lab = np.repeat(rng.integers(0, 2, 240), 160).astype(np.int8)
        items = [LabelledData(data, SFREQ, [f"ch{i}" for i in range(64)], lab, np.repeat(np.arange(240), 160))]
        source = "synthetic"
    res = fit_model(items, engine, {"dataset": source})
    save_model(res.model, path)
    return res.model


def daemon_main(args) -> int:
    """Child process: run the daemon (optionally with the baseline engine)."""
    from daemon.config import load_config
    from daemon.service.daemon import IntentService

    cfg = load_config(args.config)
    factory = BaselineEngine if args.baseline else StreamEngine
    svc = IntentService(cfg, args.config, engine_factory=factory)
    return asyncio.run(svc.run(install_signals=True))


async def run_level(client, n_streams: int, seconds: float, data: np.ndarray, channels, chunk: int,
                    warm_s: float) -> dict:
    """Stream ``warm_s`` (the window filling: ``warmup`` decisions) plus ``seconds`` measured."""
    loop = asyncio.get_running_loop()
    recv: dict[str, list[tuple[float, dict]]] = {}
    status: dict[str, dict] = {}

    def on_decision(sample):
        t = time.time()
        d = json.loads(sample.payload.to_bytes())
        loop.call_soon_threadsafe(lambda: recv.setdefault(d["stream"], []).append((t, d)))

    def on_status(sample):
        s = json.loads(sample.payload.to_bytes())
        loop.call_soon_threadsafe(status.__setitem__, s["stream"], s)

    sub = client.declare_subscriber("intentd/*/decision", on_decision)
    sub2 = client.declare_subscriber("intentd/*/status", on_status)
    names = [f"bench{n_streams}x{i}" for i in range(n_streams)]
    for name in names:
        desc = {"version": 1, "type": "stream_info", "stream": name, "channels": channels, "sfreq": SFREQ,
                "dtype": "float32", "desc_id": 1}
        client.put(f"intentd/{name}/info", json.dumps(desc).encode())
    pubs = {name: client.declare_publisher(f"intentd/{name}/eeg") for name in names}
    await asyncio.sleep(0.5)
    n_chunks = int((warm_s + seconds) * SFREQ / chunk)
    sent_at: dict[tuple[str, int], float] = {}
    start = time.monotonic() + 0.1
    for k in range(n_chunks):
        deadline = start + (k + 1) * chunk / SFREQ
        await asyncio.sleep(max(0.0, deadline - time.monotonic()))
        seq = k * chunk
        block = data[(seq % (len(data) - chunk)) :][:chunk]
        for name in names:
            t_now = time.time()
            payload = encode_chunk(block, seq, t_now - (chunk - 1) / SFREQ, 1)
            sent_at[(name, seq + chunk - 1)] = t_now
            pubs[name].put(payload)
    await asyncio.sleep(1.5)  # drain
    # Latency of full-window decisions only: a warmup decision skips the classifier.
    lat = [t - sent_at[(name, d["seq"])] for name in names for t, d in recv.get(name, [])
           if (name, d["seq"]) in sent_at and d["reason"] != "warmup"]
    got = sum(len(recv.get(name, [])) for name in names)
    reasons: dict[str, int] = {}
    for name in names:
        for k, v in status.get(name, {}).get("samples_dropped", {}).items():
            reasons[k] = reasons.get(k, 0) + v
    dropped = sum(reasons.values())
    rejected = sum(sum(status.get(name, {}).get("chunks_rejected", {}).values()) for name in names)
    for p in pubs.values():
        p.undeclare()
    sub.undeclare()
    sub2.undeclare()
    arr = np.asarray(lat) * 1e3 if lat else np.asarray([np.inf])
    return {
        "streams": n_streams,
        "chunks_expected": n_chunks * n_streams,
        "decisions": got,
        "decisions_full_window": len(lat),
        "samples_dropped": dropped + rejected * chunk,
        "dropped_by_reason": reasons,
        "errors": sorted({e for name in names if (e := status.get(name, {}).get("error"))}),
        "latency_ms_p50": float(np.percentile(arr, 50)),
        "latency_ms_p99": float(np.percentile(arr, 99)),
    }


async def sweep(port, cfg_path, baseline, levels, seconds, data, channels, max_latency_ms, workers,
                chunk=CHUNK, fast=False, warm_s=3.0):
    cmd = [sys.executable, __file__, "--role", "daemon", "--config", str(cfg_path)]
    if baseline:
        cmd.append("--baseline")
    # One daemon process per worker, as `intentd run` does with service.workers > 1; they share
    # the streams by membership (docs/scaling.md).
    procs = [
        subprocess.Popen(cmd, stderr=subprocess.DEVNULL, env={
            **os.environ, "PYTHONPATH": str(ROOT), "INTENTD__SERVICE__WORKERS": "1",
            "INTENTD__SERVICE__DAEMON_ID": f"bench-w{k}",
            "INTENTD__SERVICE__FAST_MODE": "true" if fast else "false"})
        for k in range(workers)
    ]
    client = open_session(BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    rows, best = [], 0
    tokens: set[str] = set()
    loop = asyncio.get_running_loop()
    live = client.liveliness().declare_subscriber(
        "intentd/daemon/*", lambda s: loop.call_soon_threadsafe(tokens.add, str(s.key_expr)), history=True)
    try:
        # Every worker is up and subscribed (a fixed sleep lost the descriptions on a loaded machine).
        deadline = time.monotonic() + 90
        while len(tokens) < workers:
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                raise RuntimeError(f"daemon not ready ({len(tokens)} of {workers} workers)")
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.5)
        for n in levels:
            row = await run_level(client, n, seconds, data, channels, chunk, warm_s)
            row["sustained"] = (row["samples_dropped"] == 0 and row["decisions"] == row["chunks_expected"]
                                and row["decisions_full_window"] > 0 and row["latency_ms_p99"] <= max_latency_ms)
            rows.append(row)
            print(json.dumps({"engine": "baseline" if baseline else "intentd", **row}), file=sys.stderr)
            if not row["sustained"]:
                break
            best = n
            await asyncio.sleep(1.0)
    finally:
        live.undeclare()
        for proc in procs:
            proc.terminate()
            proc.wait(timeout=10)
        client.close()
    return best, rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", default="bench", choices=["bench", "daemon"])
    ap.add_argument("--config")
    ap.add_argument("--baseline", action="store_true")
    ap.add_argument("--seconds", type=float, default=6.0, help="seconds streamed per level")
    ap.add_argument("--levels", type=int, nargs="+", default=[1, 4, 8, 12, 16, 20, 24, 28, 32])
    ap.add_argument("--baseline-levels", type=int, nargs="+", default=[1, 2, 3, 4, 6, 8])
    ap.add_argument("--max-latency-ms", type=float, default=250.0)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="daemon worker processes")
    ap.add_argument("--latency-chunk", type=int, default=4, help="chunk size of the latency run")
    ap.add_argument("--train-stride", type=int, default=4,
                    help="train on every N-th window (subject 1: 4 gives 996 SVs, 8 gives 897)")
    ap.add_argument("--model", help="serve this artifact instead of training one (the streams carry its channels)")
    ap.add_argument("--fast-mode", action="store_true", help="run intentd with service.fast_mode")
    args = ap.parse_args()
    if args.role == "daemon":
        return daemon_main(args)

    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    router = open_session(BusConfig(mode="router", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        if args.model:
            model_path = Path(args.model).resolve()
        else:
            model_path = tmpd / "model.npz"
            make_model(model_path, args.train_stride)
        model = load_model(model_path)
        cfg = {"bus": {"mode": "client", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False},
               "service": {"model_dir": str(tmpd), "default_model": str(model_path),
                           "log_level": "warning", "stale_after_s": 5.0, "close_after_s": 3.0}}
        (tmpd / "config.yaml").write_text(yaml.safe_dump(cfg))
        # The stream carries exactly the model's channels, by the model's names (an artifact of
        # `intentd train` keeps a region of the montage, e.g. 21 EEGMMIDB channels).
        channels = list(model.channels)
        rng = np.random.default_rng(1)
        data = (rng.standard_normal((1600, len(channels))) * 20).astype(np.float32)
        cfg_path = tmpd / "config.yaml"
        # Every level first fills the longest window (warmup decisions, not timed).
        warm = max(w for _, w in model.engine.branches) / model.engine.dsp.sfreq + 0.25
        lat_best, rows = asyncio.run(sweep(port, cfg_path, False, args.levels, args.seconds, data,
                                           channels, args.max_latency_ms, args.workers, fast=args.fast_mode,
                                           warm_s=warm))
        base_best, base_rows = asyncio.run(sweep(port, cfg_path, True, args.baseline_levels,
                                                 args.seconds, data, channels, args.max_latency_ms, args.workers,
                                                 warm_s=warm))
        # Latency of one stream with small chunks (what a low-latency publisher would send),
        # with 1 worker and with --workers workers.
        latency = []
        for workers in sorted({1, args.workers}):
            _, small = asyncio.run(sweep(port, cfg_path, False, [1], args.seconds, data, channels,
                                         args.max_latency_ms, workers, args.latency_chunk, args.fast_mode, warm))
            _, small_base = asyncio.run(sweep(port, cfg_path, True, [1], args.seconds, data, channels,
                                              args.max_latency_ms, workers, args.latency_chunk, warm_s=warm))
            latency.append({"workers": workers, "latency_ms_p50": small[0]["latency_ms_p50"],
                            "latency_ms_p99": small[0]["latency_ms_p99"],
                            "baseline_latency_ms_p50": small_base[0]["latency_ms_p50"],
                            "baseline_latency_ms_p99": small_base[0]["latency_ms_p99"]})
        main_lat = next(r for r in latency if r["workers"] == args.workers)
    router.close()
    print(json.dumps({
        "benchmark": "e2e",
        "channels": model.n_channels,
        "model": str(args.model) if args.model else "trained here",
        "branches": len(model.engine.branches),
        "rest_stage": model.rest is not None,
        "support_vectors": int(model.params["support_vectors"].shape[0]),
        "support_vectors_rest_stage": int(model.rest.params["support_vectors"].shape[0])
        if model.rest is not None and "support_vectors" in model.rest.params else 0,
        "workers": args.workers,
        "fast_mode": args.fast_mode,
        "latency_chunk": args.latency_chunk,
        "warmup_s_per_level": round(warm, 3),
        "measured_s_per_level": args.seconds,
        "latency_ms_p50": main_lat["latency_ms_p50"],
        "latency_ms_p99": main_lat["latency_ms_p99"],
        "baseline_latency_ms_p50": main_lat["baseline_latency_ms_p50"],
        "baseline_latency_ms_p99": main_lat["baseline_latency_ms_p99"],
        "latency_by_workers": latency,
        "throughput_chunk": CHUNK,
        "max_streams": lat_best,
        "baseline_max_streams": base_best,
        "latency_ms_p50_chunk16_1stream": rows[0]["latency_ms_p50"],
        "latency_ms_p99_chunk16_1stream": rows[0]["latency_ms_p99"],
        "levels": rows,
        "baseline_levels": base_rows,
    }, indent=2))
    # A run that decided nothing (no level sustained, or a latency run without a decision) is a
    # failure, not a figure: say why and exit non-zero.
    failed = [f"no level sustained (first: {rows[0]})"] if lat_best == 0 else []
    failed += [f"{r['workers']} worker(s): no latency measured" for r in latency
               if not np.isfinite([r["latency_ms_p50"], r["latency_ms_p99"]]).all()]
    for msg in failed:
        print(f"e2e: {msg}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
