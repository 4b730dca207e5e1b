"""Per-sample cost of the live path vs a straightforward implementation, side by side.

For n = 30 and 64 channels: a model with a realistic number of support vectors is trained on
synthetic EEG-like data (mixed coloured noise); then, interleaved in one loop (same machine
state for both), the live path processes chunks of ``--chunk`` samples while the baseline
recomputes, for every sample, the covariance of the whole window, pyriemann's
``TangentSpace.transform`` and the estimator's ``predict_proba`` on a batch of one.
Prints JSON (one row per channel count) with a breakdown of where the live path's time goes.

    python benchmarks/tick.py [--seconds 6] [--chunk 16] [--support-vectors 2000]
    python benchmarks/tick.py --model s1.npz   # a real artifact on a 64-channel stream
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from pyriemann.estimation import Covariances
from pyriemann.tangentspace import TangentSpace as PyriemannTangentSpace
from threadpoolctl import threadpool_limits

from daemon.config import parse_config
from daemon.engine import StreamEngine, batch_covariances, features, regularized
from daemon.training import WindowSet, fit_windows


def synthetic_eeg(n: int, seconds: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = int(seconds * 160)
    sources = np.cumsum(rng.standard_normal((t, n)), axis=0) * 0.1 + rng.standard_normal((t, n)) * 5
    mixing = np.eye(n) + 0.3 * rng.standard_normal((n, n))
    return sources @ mixing.T


def build_model(n: int, n_sv: int, seed: int):
    engine = parse_config({"engine": {"features": {"train_stride": 4}, "classifier": {"C": 1.0}}}, {}).engine
    data = synthetic_eeg(n, (n_sv * 1.15 * 4 + 400) / 160, seed)
    covs, _ = batch_covariances(data, 160.0, engine, stride=engine.features.train_stride)
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, len(covs))  # random labels: nearly every window becomes a support vector
    groups = np.arange(len(covs)) // 10
    res = fit_windows(WindowSet(covs, y, groups), [f"ch{i}" for i in range(n)], engine)
    return res, engine


def pct(a: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(a) * 1e6, q))


def bench(n: int, n_sv: int, seconds: float, chunk: int, seed: int) -> dict:
    res, engine = build_model(n, n_sv, seed)
    model, est = res.model, res.trained.estimator
    w = engine.features.window
    data = synthetic_eeg(n, seconds + w / 160 + 1, seed + 1)
    live = StreamEngine(model, 160.0)
    fast = StreamEngine(model, 160.0, fast=True)
    probe = StreamEngine(model, 160.0)  # the same work, stage by stage, for the breakdown
    warm = w + 160
    for eng in (live, fast, probe):
        eng.process(data[:warm])
    # Baseline: pyriemann fitted at the same reference; covariance of the filtered window each sample.
    pts = PyriemannTangentSpace(metric="riemann").fit(model.reference[None])
    y = live.chain.__class__(n, 160.0, 160.0, tuple(engine.dsp.band), engine.dsp.order, engine.dsp.derivative)
    filtered = y.process(data)
    scm = Covariances("scm")

    live_t, fast_t, base_t = [], [], []
    stages = {"dsp": [], "covariance": [], "tangent": [], "classifier": [], "decision": []}
    pos = warm
    end = len(data) - chunk
    n_base = 0
    while pos < end:
        x = data[pos : pos + chunk]
        t0 = time.perf_counter()
        live.process(x)
        live_t.append((time.perf_counter() - t0) / chunk)
        t0 = time.perf_counter()
        fast.process(x)
        fast_t.append((time.perf_counter() - t0) / chunk)
        s = time.perf_counter()
        yy = probe.chain.process(x)
        a = time.perf_counter()
        covs, _ = probe.cov.update(yy)
        b = time.perf_counter()
        tv, _ = features(regularized(covs, engine), "tangent", probe.tangent)
        c = time.perf_counter()
        p = probe.evaluator.predict_proba(tv)
        d = time.perf_counter()
        for row in p:
            probe.stage.step(row)
        e = time.perf_counter()
        for k, v in zip(stages, (a - s, b - a, c - b, d - c, e - d), strict=True):
            stages[k].append(v / chunk)
        # Baseline on one sample of this chunk (the window ending at it), every chunk.
        for j in range(2):
            t = pos + j
            t0 = time.perf_counter()
            cov = scm.transform(filtered[t - w + 1 : t + 1].T[None])
            cov = regularized(cov, engine)
            est.predict_proba(pts.transform(cov))
            base_t.append(time.perf_counter() - t0)
            n_base += 1
        pos += chunk
    row = {
        "channels": n,
        "features": n * (n + 1) // 2,
        "support_vectors": int(model.params["support_vectors"].shape[0]),
        "chunk": chunk,
        "samples_live": len(live_t) * chunk,
        "samples_baseline": n_base,
        "live_us_p50": pct(live_t, 50),
        "live_us_p99": pct(live_t, 99),
        "fast_us_p50": pct(fast_t, 50),
        "fast_us_p99": pct(fast_t, 99),
        "baseline_us_p50": pct(base_t, 50),
        "baseline_us_p99": pct(base_t, 99),
        "breakdown_us_p50": {k: pct(v, 50) for k, v in stages.items()},
    }
    row["speedup_p50"] = row["baseline_us_p50"] / row["live_us_p50"]
    row["speedup_fast_p50"] = row["baseline_us_p50"] / row["fast_us_p50"]
    row["streams_per_core_live"] = 1e6 / (row["live_us_p50"] * 160)
    return row


def bench_model(path: str, seconds: float, chunk: int, seed: int, stream_channels: int = 64) -> dict:
    """Per-sample cost of a real artifact on a ``stream_channels``-channel synthetic stream: the
    model's channels are picked from the stream (as the daemon's channel map does) and fed to
    its StreamEngine chunk by chunk, exact and fast mode interleaved."""
    from daemon.model import load_model

    model = load_model(path)
    n = model.n_channels
    if n > stream_channels:
        raise SystemExit(f"{path}: the model needs {n} channels, the stream has {stream_channels}")
    cols = np.random.default_rng(seed).permutation(stream_channels)[:n]
    warm = max(w for _, w in model.engine.branches) + 160
    data = synthetic_eeg(stream_channels, seconds + warm / 160 + 1, seed + 1)
    live, fast = StreamEngine(model, 160.0), StreamEngine(model, 160.0, fast=True)
    for eng in (live, fast):
        eng.process(data[:warm, cols])
    live_t, fast_t = [], []
    for pos in range(warm, len(data) - chunk, chunk):
        for eng, out in ((live, live_t), (fast, fast_t)):
            t0 = time.perf_counter()
            eng.process(data[pos : pos + chunk][:, cols])
            out.append((time.perf_counter() - t0) / chunk)
    return {
        "model": str(path), "stream_channels": stream_channels, "model_channels": n,
        "branches": len(model.engine.branches), "classifier": model.classifier, "chunk": chunk,
        "samples": len(live_t) * chunk,
        "live_us_p50": pct(live_t, 50), "live_us_p99": pct(live_t, 99),
        "fast_us_p50": pct(fast_t, 50), "fast_us_p99": pct(fast_t, 99),
        "streams_per_core_live": 1e6 / (pct(live_t, 50) * 160),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="streamed seconds per channel count")
    ap.add_argument("--chunk", type=int, default=16, help="samples per chunk on the live path")
    ap.add_argument("--support-vectors", type=int, default=2000)
    ap.add_argument("--channels", type=int, nargs="+", default=[30, 64])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", metavar="PATH", help="time this model artifact on a 64-channel stream instead")
    args = ap.parse_args()
    if args.model:
        with threadpool_limits(1):
            row = bench_model(args.model, args.seconds, args.chunk, args.seed)
        print(json.dumps({"benchmark": "tick", "blas_threads": 1, "rows": [row]}, indent=2))
        return
    with threadpool_limits(1):
        rows = [bench(n, args.support_vectors, args.seconds, args.chunk, args.seed) for n in args.channels]
    print(json.dumps({"benchmark": "tick", "blas_threads": 1, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
