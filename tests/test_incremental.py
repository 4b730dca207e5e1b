"""The incremental tangent projection (rank-two eigen-updates) against the batch projection."""

import dataclasses

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from daemon.config import parse_config
from daemon.core.engine import (
    StreamEngine,
    batch_covariances,
    features,
    make_chain,
    make_covariance,
)
from daemon.core.features import (
    IncrementalTangent,
    SlidingCovariance,
    TangentSpace,
    regularize,
    ridge,
)
from daemon.core.features.eigupdate import rank_one_update
from tests.engine_fixtures import recording, trained


def stream_features(y, window, reference, chunk, eps=1e-6, method="eps", shrinkage=0.0, refresh_every=64):
    """Every complete window's tangent vector, streamed in chunks as the live path does; and the
    batch projection of the same covariances."""
    n = y.shape[1]
    sc = SlidingCovariance(n, window)
    sc.record_factors = True
    ts = TangentSpace(reference)
    inc = IncrementalTangent(ts, window, ridge(np.eye(n)[None], method, eps, shrinkage)[0], refresh_every)
    got, want = [], []
    for s in range(0, len(y), chunk):
        c, complete = sc.update(y[s : s + chunk])
        st = sc.steps
        if not complete.any():
            continue
        reg = regularize(c[complete], method, eps, shrinkage)
        _, shift = ridge(c[complete], method, eps, shrinkage)
        t, valid = inc.transform(reg, shift, st.centred[complete], st.full[complete], st.serial[complete],
                                 (id(sc), sc.resets))
        assert valid.all()
        got.append(t)
        want.append(features(reg, "tangent", ts)[0])
    return np.concatenate(got), np.concatenate(want), inc


def rel_err(a, b):
    return np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)


def test_rank_one_update_equals_eigh_including_deflation():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((12, 30))
    m = a @ a.T / 30
    w, v = np.linalg.eigh(m)
    for rho in (0.7, -0.05):
        y = rng.standard_normal(12)
        w2, v2, ok = rank_one_update(w, v, y, rho)
        assert ok
        np.testing.assert_allclose(w2, np.linalg.eigvalsh(m + rho * np.outer(y, y)), rtol=0, atol=1e-13)
        np.testing.assert_allclose((v2 * w2) @ v2.T, m + rho * np.outer(y, y), rtol=0, atol=1e-13)
    # Repeated eigenvalues and a zero z component: deflation paths.
    d = np.array([1.0, 1.0, 1.0, 2.0, 3.0, 3.0])
    y = np.array([0.5, -0.2, 0.3, 0.0, 1.0, 0.4])
    w2, v2, ok = rank_one_update(d, np.eye(6), y, 0.8)
    assert ok
    m = np.diag(d) + 0.8 * np.outer(y, y)
    np.testing.assert_allclose(w2, np.linalg.eigvalsh(m), atol=1e-14)
    np.testing.assert_allclose(v2.T @ v2, np.eye(6), atol=1e-14)
    np.testing.assert_allclose((v2 * w2) @ v2.T, m, atol=1e-14)  # the vectors, not only the values


def test_incremental_equals_batch_without_ridge_and_bounded_with_it():
    """Synthetic 16 channels with a DC offset and a variance step. Without a ridge the rank-two
    updates are exact (1e-8 relative, every window); with ``eps`` the ridge moves with the trace
    (and with shrinkage) the ridge moves with the trace and its first-order term leaves a small
    error."""
    rng = np.random.default_rng(3)
    n, w = 16, 96
    x = rng.standard_normal((2400, n)) @ rng.standard_normal((n, n)) + 4.0
    x[1200:] *= 3.0
    ref = regularize(np.cov(x[:400].T, bias=True)[None], "eps", 1e-6, 0.0)[0]
    got, want, inc = stream_features(x, w, ref, 16, 0.0, "none")
    assert rel_err(got, want).max() < 1e-8
    assert inc.refreshes <= len(got) / 64 + 2  # only the periodic refreshes
    got, want, inc = stream_features(x, w, ref, 16, 1e-6, "eps")
    assert rel_err(got, want).max() < 1e-6
    assert inc.refreshes < len(got) / 8
    got, want, inc = stream_features(x, w, ref, 16, 0.0, "shrinkage", 0.05)
    assert rel_err(got, want).max() < 1e-4


@pytest.mark.realdata
def test_incremental_bound_on_real_recording(shared_data):
    """EEGMMIDB S001R03, 64 channels, 3,600 samples in chunks of 16, every window: without a
    ridge the incremental projection equals the batch one to 1e-8; with the default ridge
    (eps = 1e-6) to the measured fast-mode bound, 1e-5 relative (docs/performance.md)."""
    rec = recording(shared_data, 1, 3)
    engine = parse_config({}, {}).engine
    with threadpool_limits(1):
        y = make_chain(engine, 64, rec.sfreq).process(rec.data)[:3600]
        covs, _ = batch_covariances(rec.data, rec.sfreq, engine, stride=160)
        ref = covs.mean(axis=0)
        got, want, inc = stream_features(y, engine.features.window, ref, 16, 0.0, "none")
        assert rel_err(got, want).max() < 1e-8
        got, want, inc = stream_features(y, engine.features.window, ref, 16)
    assert len(got) == len(y) - engine.features.window + 1
    assert rel_err(got, want).max() < 1e-5
    assert inc.refreshes < len(got) / 8


@pytest.mark.slow
def test_incremental_drift_after_one_simulated_hour():
    """576,000 samples (one hour at 160 Hz) of 8-channel data with a DC offset and a slowly
    varying gain through the rank-two updates (no ridge), chunks of 1,600: windows sampled
    along the hour equal the batch projection to 1e-8 (the periodic refresh bounds the drift)."""
    rng = np.random.default_rng(7)
    n, w, chunk = 8, 320, 1600
    mixing = rng.standard_normal((n, n))
    sc = SlidingCovariance(n, w)
    sc.record_factors = True
    first = rng.standard_normal((w, n)) @ mixing + 5.0
    ts = TangentSpace(np.cov(first.T, bias=True))
    inc = IncrementalTangent(ts, w, 1.0, refresh_every=64)
    worst = 0.0
    for k in range(576_000 // chunk):
        x = rng.standard_normal((chunk, n)) @ mixing * (1.0 + 0.5 * np.sin(k / 40)) + 5.0
        c, complete = sc.update(x)
        st = sc.steps
        reg = c[complete]
        t, valid = inc.transform(reg, np.zeros(len(reg)), st.centred[complete], st.full[complete],
                                 st.serial[complete], (id(sc), sc.resets))
        assert valid.all()
        if k % 30 == 29:  # compare a sample of the windows (the batch eigh is the slow part)
            worst = max(worst, rel_err(t[-100:], features(reg[-100:], "tangent", ts)[0]).max())
    assert worst < 1e-8
    assert inc.refreshes < 576_000 / 60


@pytest.mark.realdata
def test_engine_fast_path_uses_the_incremental_projection(shared_data):
    """The engine in fast mode with ``eig_refresh_every = 64`` (incremental projection + float32
    kernel) against exact mode on S001R07, including a NaN gap and a dead electrode (the chain
    restarts: exact refresh, then updates again): the same abstentions, probabilities within
    the bound, decisions identical on >= 99.9% of samples. The default (1) keeps eigh in fast
    mode too."""
    res = trained(shared_data)
    assert StreamEngine(res.model, 160.0, fast=True).incremental is None
    f = res.model.engine.features.model_copy(update={"eig_refresh_every": 64})
    model = dataclasses.replace(res.model, engine=res.model.engine.model_copy(update={"features": f}))
    rec = recording(shared_data, 1, 7)
    data = rec.data[:4000].copy()
    data[1500:1510] = np.nan
    data[2600:3000, 5] = 0.0  # dead electrode: flat windows abstain and break the chain
    with threadpool_limits(1):
        fast, exact = StreamEngine(model, rec.sfreq, fast=True), StreamEngine(res.model, rec.sfreq)
        assert fast.incremental is not None and exact.incremental is None
        pa, pb, da, db = [], [], [], []
        for s in range(0, len(data), 16):
            a, b = fast.process(data[s : s + 16]), exact.process(data[s : s + 16])
            pa.append(a.proba)
            pb.append(b.proba)
            da += [(d.label, d.reason) for d in a.decisions]
            db += [(d.label, d.reason) for d in b.decisions]
    pa, pb = np.concatenate(pa), np.concatenate(pb)
    assert np.mean([x == y for x, y in zip(da, db, strict=True)]) >= 0.999
    np.testing.assert_array_equal(np.isnan(pa), np.isnan(pb))
    ok = ~np.isnan(pa[:, 0])
    assert ok.sum() > 2000
    assert np.abs(pa[ok] - pb[ok]).max() < 1e-5
    assert 3 <= fast.incremental.refreshes < ok.sum() / 8


def test_windows_not_shown_to_the_projection_break_the_chain():
    """Chunks whose windows were never projected (all flat, say) between two calls: the next
    call starts from an exact decomposition, not from the stale one (sample numbers differ)."""
    rng = np.random.default_rng(4)
    n, w = 6, 64
    x = rng.standard_normal((600, n)) @ rng.standard_normal((n, n))
    sc = SlidingCovariance(n, w)
    sc.record_factors = True
    ts = TangentSpace(np.cov(x[:w].T, bias=True))
    inc = IncrementalTangent(ts, w, 1.0, refresh_every=10**6)
    sc.update(x[:100])
    for s in range(100, 600, 20):
        c, _ = sc.update(x[s : s + 20])
        st = sc.steps
        if 200 <= s < 260:
            continue  # these windows are not projected
        t, _ = inc.transform(c, np.zeros(len(c)), st.centred, st.full, st.serial, (id(sc), sc.resets))
        assert rel_err(t, features(c, "tangent", ts)[0]).max() < 1e-10, s
    assert inc.refreshes == 2


def test_make_covariance_does_not_record_unless_asked():
    engine = parse_config({}, {}).engine
    sc = make_covariance(engine, 4)
    sc.update(np.ones((400, 4)))
    assert sc.steps is None
