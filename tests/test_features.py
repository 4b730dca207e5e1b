import numpy as np
import pytest
from pyriemann.estimation import Covariances
from pyriemann.geometry.mean import mean_riemann
from pyriemann.tangentspace import TangentSpace as PyriemannTangentSpace
from threadpoolctl import threadpool_limits

from daemon.config import parse_config
from daemon.core.engine import batch_covariances, degenerate, features, make_chain
from daemon.core.features import (
    SlidingCovariance,
    TangentSpace,
    regularize,
    unupper,
    upper,
    window_covariance,
)
from tests.engine_fixtures import recording


def test_incremental_covariance_equals_direct_any_chunking():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2000, 6)) * np.arange(1, 7)
    sc = SlidingCovariance(6, 100, refresh_every=333)
    covs, complete = [], []
    i = 0
    while i < len(x):
        n = int(rng.integers(1, 150))  # chunks longer than the window too
        c, ok = sc.update(x[i : i + n])
        covs.append(c)
        complete.append(ok)
        i += n
    covs, complete = np.concatenate(covs), np.concatenate(complete)
    assert not complete[:99].any() and complete[99:].all()
    for t in range(99, 2000, 13):
        np.testing.assert_allclose(covs[t], window_covariance(x[t - 99 : t + 1]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(covs[-1], Covariances("scm").transform(x[-100:].T[None])[0], atol=1e-12)


def test_selected_rows_equal_every_row_any_chunking():
    """``update(x, keep)`` (training's strided windows) gives the rows ``update(x)`` gives."""
    rng = np.random.default_rng(1)
    x = rng.standard_normal((3000, 5)) * np.arange(1, 6) + 3.0
    every, sparse = SlidingCovariance(5, 100, refresh_every=257), SlidingCovariance(5, 100, refresh_every=257)
    keep = rng.random(len(x)) < 0.1
    keep[[0, 99, 256, 257, len(x) - 1]] = True  # first row, first complete, around a refresh, last
    got, want, flags = [], [], []
    i = 0
    while i < len(x):
        n = int(rng.integers(1, 400))  # chunks longer than the window and the refresh period too
        c, ok = every.update(x[i : i + n])
        k = keep[i : i + n]
        want.append(c[k])
        flags.append(ok[k])
        c_sel, ok_sel = sparse.update(x[i : i + n], k)
        got.append(c_sel)
        np.testing.assert_array_equal(ok_sel, ok[k])
        i += n
    np.testing.assert_allclose(np.concatenate(got), np.concatenate(want), rtol=0, atol=1e-10)
    assert np.concatenate(flags).sum() > 250
    np.testing.assert_allclose(sparse.window_samples(), every.window_samples(), rtol=0, atol=0)


def test_incremental_covariance_drift_after_one_hour():
    """One hour at 160 Hz (576,000 samples) of data with a DC offset: drift stays below 1e-9."""
    rng = np.random.default_rng(5)
    n, w = 16, 320
    sc = SlidingCovariance(n, w, refresh_every=4096)
    last = None
    chunk = 1600
    for _ in range(576_000 // chunk):
        x = rng.standard_normal((chunk, n)) * 20.0 + 5.0
        c, _ = sc.update(x)
        last = x
    exact = window_covariance(last[-w:])
    rel = np.abs(c[-1] - exact).max() / np.abs(exact).max()
    assert rel < 1e-9


def test_drift_control_matters_without_refresh():
    """Sanity of the test above: the exact refresh is what bounds the error (it is not vacuous)."""
    rng = np.random.default_rng(6)
    sc = SlidingCovariance(4, 64, refresh_every=10**6)
    x = rng.standard_normal((200_000, 4)) * 1e3 + 1e4
    for i in range(0, len(x), 2000):
        c, _ = sc.update(x[i : i + 2000])
    drift = np.abs(c[-1] - window_covariance(x[-64:])).max()
    sc2 = SlidingCovariance(4, 64, refresh_every=2048)
    for i in range(0, len(x), 2000):
        c2, _ = sc2.update(x[i : i + 2000])
    assert np.abs(c2[-1] - window_covariance(x[-64:])).max() < drift


def test_upper_and_tangent_space_match_pyriemann():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((12, 5, 5))
    m = a @ a.transpose(0, 2, 1) + 5 * np.eye(5)
    from pyriemann.geometry.tangentspace import upper as pr_upper

    np.testing.assert_allclose(upper(m), pr_upper(m))
    np.testing.assert_allclose(unupper(upper(m), 5), m)
    # Our projection at pyriemann's reference gives pyriemann's tangent vectors.
    pts = PyriemannTangentSpace(metric="riemann").fit(m[:8])
    ours, valid = TangentSpace(pts.reference_).transform(m[8:])
    assert valid.all()
    np.testing.assert_allclose(ours, pts.transform(m[8:]), rtol=1e-10, atol=1e-12)


def test_regularization():
    c = np.diag([1.0, 2.0, 0.0])
    r = regularize(c[None], "eps", 1e-3, 0.0)[0]
    np.testing.assert_allclose(np.diag(r), [1.001, 2.001, 0.001])
    s = regularize(c[None], "shrinkage", 0.0, 0.5)[0]
    np.testing.assert_allclose(np.diag(s), [1.0, 1.5, 0.5])
    np.testing.assert_array_equal(regularize(c[None], "none", 1.0, 1.0)[0], c)  # untouched


def test_degenerate_windows_are_flagged_not_raised():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((320, 8))
    good = window_covariance(x)
    flat = x.copy()
    flat[:, 3] = 7.0  # dead electrode
    car = x - x.mean(axis=1, keepdims=True)  # common average reference: rank n-1
    nan = good.copy()
    nan[0, 0] = np.nan
    covs = np.stack([good, window_covariance(flat), window_covariance(car), nan, np.zeros((8, 8))])
    assert degenerate(covs).tolist() == [False, True, False, True, True]
    ts = TangentSpace(np.eye(8))
    _, valid = ts.transform(covs[2:3])  # CAR without regularisation: not SPD -> invalid, no raise
    assert not valid[0]
    _, valid = ts.transform(regularize(covs[2:3], "eps", 1e-6, 0))  # with eps: usable
    assert valid[0]


@pytest.mark.realdata
def test_streaming_features_equal_batch_features_on_real_recording(shared_data):
    """EEGMMIDB S001R03, 64 channels, every sample streamed in chunks of 16: the live path's
    tangent vectors vs an exact reference (direct window covariance + pyriemann TangentSpace)
    to 1e-8 relative, at every 25th window (the projection has no state across windows)."""
    rec = recording(shared_data, 1, 3)
    engine = parse_config({}, {}).engine
    f = engine.features
    with threadpool_limits(1):
        covs, idx = batch_covariances(rec.data, rec.sfreq, engine, stride=1, chunk=16)
        assert covs.shape[1:] == (64, 64) and len(idx) == rec.n_samples - f.window + 1
        assert not degenerate(covs).any()
        ref = mean_riemann(covs[::160])
        picks = np.arange(0, len(idx), 25)
        ours, valid = features(covs[picks], "tangent", TangentSpace(ref))
        assert valid.all()
        # Exact reference: signal from the same causal chain in one go, direct covariances.
        y = make_chain(engine, 64, rec.sfreq).process(rec.data)
        windows = np.stack([y[idx[k] - f.window + 1 : idx[k] + 1].T for k in picks])
        exact = regularize(Covariances("scm").transform(windows), f.regularization, f.eps, f.shrinkage)
        pts = PyriemannTangentSpace(metric="riemann").fit(covs[::160])
        np.testing.assert_allclose(pts.reference_, ref, rtol=1e-12)
        expected = pts.transform(exact)
    err = np.linalg.norm(ours - expected, axis=1) / np.linalg.norm(expected, axis=1)
    assert err.max() < 1e-8
