"""Per-sample cost of the live path vs a straightforward implementation, side by side.

For n = 30 and 64 channels: a model with a realistic number of support vectors is trained on
synthetic EEG-like data (mixed coloured noise), or ``--model PATH`` times a real artifact.
Then, interleaved in one loop (same machine state for all), for each chunk of ``--chunk``
samples:

- ``live``: exact mode (``StreamEngine.process``) on the whole chunk: the chunk's time
  (``live_chunk_us_*``) and that divided by the chunk size (``live_us_*``, the amortised cost
  that sets throughput);
- ``live_sample``: exact mode fed the same samples one call each: every sample's own time
  (``live_sample_us_*``, the honest per-sample tail);
- ``fast``: ``service.fast_mode`` (float32 kernel; with ``--eig-refresh-every N`` > 1 also the
  incremental tangent projection) on the chunk;
- ``floor``: only the two steps exact mode cannot skip, bare, on the chunk's windows: one
  ``eigh`` per whitened covariance and the float64 product of the tangent vectors with the
  support vectors (``floor_us_*`` per sample). No exact implementation on this machine and
  thread count can be cheaper than it;
- ``baseline``: for every sample, the covariance of the whole window from scratch, pyriemann's
  ``TangentSpace.transform`` and ``predict_proba`` on a batch of one (scikit-learn's estimator, or
  the artifact's evaluator with ``--model``): each sample's own time (``baseline_us_*``) and, on
  every 4th chunk, the chunk's total (``baseline_chunk_us_*``).

Prints JSON (one row per channel count) with a per-stage breakdown of exact mode and of fast mode.

    python benchmarks/tick.py [--seconds 6] [--chunk 16] [--support-vectors 2000] [--model PATH]
                              [--eig-refresh-every 64]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from pyriemann.estimation import Covariances
from pyriemann.geometry.base import invsqrtm
from pyriemann.tangentspace import TangentSpace as PyriemannTangentSpace
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's daemon package

from daemon.config import parse_config  # noqa: E402
from daemon.core.engine import StreamEngine, batch_covariances, features, regularized  # noqa: E402
from daemon.core.model import load_model  # noqa: E402
from daemon.offline.fitting import WindowSet, fit_windows  # noqa: E402


def synthetic_eeg(n: int, seconds: float, seed: int, mixing_seed: int | None = None) -> np.ndarray:
    """Mixed coloured noise; ``mixing_seed`` fixes the mixing (the same head) across recordings."""
    rng = np.random.default_rng(seed)
    t = int(seconds * 160)
    sources = np.cumsum(rng.standard_normal((t, n)), axis=0) * 0.1 + rng.standard_normal((t, n)) * 5
    mixing = np.eye(n) + 0.3 * rng.standard_normal((n, n))
    if mixing_seed is not None:
        mixing = np.eye(n) + 0.3 * np.random.default_rng(mixing_seed).standard_normal((n, n))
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


def stats(prefix: str, values: list[float]) -> dict[str, float]:
    return {f"{prefix}_p50": pct(values, 50), f"{prefix}_p99": pct(values, 99)}


def staged(eng: StreamEngine, x: np.ndarray, engine, stages: dict[str, list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """The work of ``eng.process(x)`` (no abstentions) stage by stage, per sample of the chunk;
    returns the chunk's regularised covariances and tangent vectors."""
    s = time.perf_counter()
    yy = eng.chain.process(x)
    a = time.perf_counter()
    raw, _ = eng.cov.update(yy)
    b = time.perf_counter()
    covs = regularized(raw, engine)
    if eng.incremental is not None:
        tv, _ = eng._incremental_features(raw, covs, np.ones(len(raw), dtype=bool))
    else:
        tv, _ = features(covs, "tangent", eng.tangent)
    c = time.perf_counter()
    p = eng.evaluator.predict_proba(tv)
    d = time.perf_counter()
    for row in p:
        eng.stage.step(row)
    e = time.perf_counter()
    for k, v in zip(stages, (a - s, b - a, c - b, d - c, e - d), strict=True):
        stages[k].append(v / len(x))
    return covs, tv


def support_vectors(model) -> np.ndarray:
    """Every support vector the live path scores a window against: the left/right stage's and,
    in a two-stage model, the rest stage's (when it reads the same features)."""
    sv = [np.asarray(model.params["support_vectors"], dtype=np.float64)]
    if model.rest is not None and "support_vectors" in model.rest.params:
        rest = np.asarray(model.rest.params["support_vectors"], dtype=np.float64)
        if rest.shape[1] == sv[0].shape[1]:
            sv.append(rest)
    return np.concatenate(sv)


def floor_of(covs: np.ndarray, tv: np.ndarray, whiten: np.ndarray, sv_t: np.ndarray) -> tuple[float, float]:
    """The two steps exact mode cannot skip, bare, for one chunk (s each): one ``eigh`` of each
    whitened window covariance (the matrix log needs it) and the float64 product of the
    tangent vectors with every support vector (the RBF kernel needs it). No other work."""
    m = whiten @ covs @ whiten
    t0 = time.perf_counter()
    np.linalg.eigh(m)
    t1 = time.perf_counter()
    tv @ sv_t
    return t1 - t0, time.perf_counter() - t1


def with_refresh(model, every: int | None):
    """The model with ``features.eig_refresh_every`` set (fast mode's incremental projection)."""
    if every is None:
        return model
    f = model.engine.features.model_copy(update={"eig_refresh_every": every})
    return dataclasses.replace(model, engine=model.engine.model_copy(update={"features": f}))


def bench(n: int, n_sv: int, seconds: float, chunk: int, seed: int, model_path: str | None = None,
          eig_refresh_every: int | None = None) -> dict:
    if model_path:
        model = load_model(model_path)
        n, engine = model.n_channels, model.engine
        est = None
    else:
        res, engine = build_model(n, n_sv, seed)
        model, est = res.model, res.trained.estimator
    w = engine.features.window
    # New sources through the training data's mixing: the same person, a later stretch.
    data = synthetic_eeg(n, seconds + w / 160 + 1, seed + 1, mixing_seed=seed)
    live = StreamEngine(model, 160.0)
    single = StreamEngine(model, 160.0)
    fast_model = with_refresh(model, eig_refresh_every)
    fast = StreamEngine(fast_model, 160.0, fast=True)
    probe = StreamEngine(model, 160.0)  # the same work, stage by stage, for the breakdowns
    probe_fast = StreamEngine(fast_model, 160.0, fast=True)
    warm = w + 160
    for eng in (live, single, fast, probe, probe_fast):
        eng.process(data[:warm])
    # Baseline: pyriemann fitted at the same reference; covariance of the filtered window each sample.
    pts = PyriemannTangentSpace(metric="riemann").fit(model.reference[None])
    y = live.chain.__class__(n, 160.0, 160.0, tuple(engine.dsp.band), engine.dsp.order, engine.dsp.derivative)
    filtered = y.process(data)
    scm = Covariances("scm")
    predict = est.predict_proba if est is not None else live.evaluator.predict_proba

    chunk_t, sample_t, fast_t, base_t, base_chunk_t, floor_t, eigh_t, product_t = ([] for _ in range(8))
    whiten = invsqrtm(model.reference)
    sv_t = np.ascontiguousarray(support_vectors(model).T)
    names = ("dsp", "covariance", "tangent", "classifier", "decision")
    stages = {k: [] for k in names}
    stages_fast = {k: [] for k in names}
    pos, k = warm, 0
    end = len(data) - chunk
    while pos < end:
        x = data[pos : pos + chunk]
        t0 = time.perf_counter()
        live.process(x)
        chunk_t.append(time.perf_counter() - t0)
        for j in range(chunk):
            t0 = time.perf_counter()
            single.process(x[j : j + 1])
            sample_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fast.process(x)
        fast_t.append((time.perf_counter() - t0) / chunk)
        covs, tv = staged(probe, x, engine, stages)
        e, k_ = floor_of(covs, tv, whiten, sv_t)
        eigh_t.append(e / chunk)
        product_t.append(k_ / chunk)
        floor_t.append((e + k_) / chunk)
        staged(probe_fast, x, engine, stages_fast)
        # Baseline: every sample of every 4th chunk, two samples of the others.
        total = 0.0
        for j in range(chunk if k % 4 == 0 else 2):
            t = pos + j
            t0 = time.perf_counter()
            cov = scm.transform(filtered[t - w + 1 : t + 1].T[None])
            cov = regularized(cov, engine)
            predict(pts.transform(cov))
            dt = time.perf_counter() - t0
            base_t.append(dt)
            total += dt
        if k % 4 == 0:
            base_chunk_t.append(total)
        pos += chunk
        k += 1
    row = {
        "channels": n,
        "features": n * (n + 1) // 2,
        "support_vectors": int(model.params["support_vectors"].shape[0]),
        "support_vectors_all_stages": int(sv_t.shape[1]),
        "model": model_path or "synthetic",
        "chunk": chunk,
        "fast_eig_refresh_every": fast_model.engine.features.eig_refresh_every,
        "samples_live": len(chunk_t) * chunk,
        "samples_baseline": len(base_t),
        **stats("live_us", [t / chunk for t in chunk_t]),
        **stats("live_chunk_us", chunk_t),
        **stats("live_sample_us", sample_t),
        **stats("fast_us", fast_t),
        **stats("baseline_us", base_t),
        **stats("baseline_chunk_us", base_chunk_t),
        **stats("floor_us", floor_t),
        "floor_eigh_us_p50": pct(eigh_t, 50),
        "floor_product_us_p50": pct(product_t, 50),
        "breakdown_us_p50": {k: pct(v, 50) for k, v in stages.items()},
        "breakdown_fast_us_p50": {k: pct(v, 50) for k, v in stages_fast.items()},
        "fast_exact_refreshes_per_sample": probe_fast.incremental.refreshes / (len(chunk_t) * chunk + warm - w)
        if probe_fast.incremental is not None else None,
    }
    row["speedup_p50"] = row["baseline_us_p50"] / row["live_us_p50"]
    row["speedup_fast_p50"] = row["baseline_us_p50"] / row["fast_us_p50"]
    row["speedup_sample_p99"] = row["baseline_us_p99"] / row["live_sample_us_p99"]
    row["streams_per_core_live"] = 1e6 / (row["live_us_p50"] * 160)
    return row


def bench_model(path: str, seconds: float, chunk: int, seed: int, stream_channels: int = 64) -> dict:
    """Per-sample cost of a real artifact on a ``stream_channels``-channel synthetic stream: the
    model's channels are picked from the stream (as the daemon's channel map does) and fed to
    its StreamEngine chunk by chunk, exact and fast mode interleaved."""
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
        "predictions_live": live.counters.predictions,
        "predictions_fast": fast.counters.predictions,
    }


def failures(rows: list[dict]) -> list[str]:
    """Why a run measured nothing: a model that predicted nothing (every window abstained) or a
    timing that is not a number."""
    out = []
    for r in rows:
        out += [f"{r['model']}: {k} = {r[k]}" for k in ("predictions_live", "predictions_fast") if r.get(k) == 0]
        out += [f"{r.get('model')}: {k} = {v}" for k, v in r.items()
                if k.endswith(("_p50", "_p99")) and not np.isfinite(v)]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="streamed seconds per channel count")
    ap.add_argument("--chunk", type=int, default=16, help="samples per chunk on the live path")
    ap.add_argument("--support-vectors", type=int, default=2000)
    ap.add_argument("--channels", type=int, nargs="+", default=[30, 64])
    ap.add_argument("--model", help="time this model artifact (its channels) instead of synthetic models")
    ap.add_argument("--eig-refresh-every", type=int, default=None,
                    help="fast mode's features.eig_refresh_every (default: the model's; > 1 = incremental projection)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.model and len(load_model(args.model).engine.branches) > 1:
        # A filter-bank artifact: its stages and the pyriemann baseline are per branch, so only the
        # live and fast paths are timed, on its channels picked from a 64-channel stream.
        with threadpool_limits(1):
            row = bench_model(args.model, args.seconds, args.chunk, args.seed)
        rows = [row]
        print(json.dumps({"benchmark": "tick", "blas_threads": 1, "workers": 1, "rows": rows}, indent=2))
        return report(rows)
    with threadpool_limits(1):
        if args.model:
            rows = [bench(0, 0, args.seconds, args.chunk, args.seed, args.model, args.eig_refresh_every)]
        else:
            rows = [bench(n, args.support_vectors, args.seconds, args.chunk, args.seed, None, args.eig_refresh_every)
                    for n in args.channels]
    print(json.dumps({"benchmark": "tick", "blas_threads": 1, "workers": 1, "rows": rows}, indent=2))
    return report(rows)


def report(rows: list[dict]) -> int:
    for msg in failures(rows):
        print(f"tick: {msg}", file=sys.stderr)
    return 1 if failures(rows) else 0


if __name__ == "__main__":
    sys.exit(main())
