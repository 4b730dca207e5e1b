"""Filter bank / window ensemble: the live path equals an exact batch reference, the artifact
keeps the branches, and configurations the bank cannot run are refused."""

from __future__ import annotations

import numpy as np
import pytest
from pyriemann.estimation import Covariances
from pyriemann.tangentspace import TangentSpace as PyriemannTangentSpace
from threadpoolctl import threadpool_limits

from daemon.config import ConfigError, parse_config
from daemon.config.adaptation import AdaptationConfig
from daemon.core.dsp import SignalChain
from daemon.core.engine import StreamEngine, batch_covariances, degenerate, features
from daemon.core.features import regularize
from daemon.core.model import ArtifactError, Model, load_model, save_model, with_id
from daemon.offline.fitting import LabelledData, fit_model
from daemon.offline.regions import CHANNEL_SETS, select
from tests.engine_fixtures import labelled, recording

BANK = [[5.0, 8.0], [8.0, 12.0], [16.0, 24.0]]
ENSEMBLE = [160, 320]


def bank_engine(**classifier):
    return parse_config({"engine": {
        "dsp": {"bank": BANK}, "features": {"ensemble": ENSEMBLE, "train_stride": 16},
        "classifier": {"kind": "logreg", **classifier},
    }}, {}).engine


def test_branches_are_bands_times_windows_and_default_is_one_branch():
    e = bank_engine()
    assert e.branches == tuple((tuple(b), w) for b in BANK for w in ENSEMBLE)
    assert parse_config({}, {}).engine.branches == (((5.0, 15.0), 320),)


@pytest.mark.parametrize(("engine", "words"), [
    ({"dsp": {"bank": BANK}, "classifier": {"kind": "mdm"}}, "vector classifier"),
    ({"dsp": {"bank": BANK}, "features": {"kind": "covariance"}}, "tangent-space"),
    ({"features": {"kind": "covariance"}, "adaptation": {"enabled": True}},
     r"engine\.adaptation\.enabled needs engine\.features\.kind: tangent"),
    ({"dsp": {"bank": [[5.0, 90.0]]}}, "sfreq/2"),
])
def test_configurations_a_bank_cannot_run_are_refused(engine, words):
    with pytest.raises(ConfigError, match=words):
        parse_config({"engine": engine}, {})


def test_bank_stacks_equal_single_branch_runs_and_degenerate_flags_any_branch():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((1500, 5)) * 4
    e = bank_engine()
    covs, idx = batch_covariances(x, 160.0, e, stride=4)
    assert covs.shape[1:] == (len(e.branches), 5, 5)
    for k, (band, window) in enumerate(e.branches):
        one = parse_config({"engine": {"dsp": {"band": list(band)}, "features": {"window": window}}}, {}).engine
        c1, i1 = batch_covariances(x, 160.0, one, stride=4)
        np.testing.assert_array_equal(covs[:, k], c1[np.isin(i1, idx)])
    bad = covs[:3].copy()
    bad[1, 2, 0, 0] = np.nan  # one branch of one stack
    assert degenerate(bad).tolist() == [False, True, False]


@pytest.mark.realdata
def test_streaming_bank_features_equal_exact_reference_on_real_recording(shared_data):
    """S001R03, sensorimotor channels, streamed in chunks of 16: every branch's tangent vector
    vs direct window covariances of the causal chain's output and pyriemann's TangentSpace, to
    1e-8 relative at every 25th window."""
    rec = select(recording(shared_data, 1, 3), CHANNEL_SETS["sensorimotor"])
    e = bank_engine()
    f, n = e.features, rec.n_channels
    with threadpool_limits(1):
        res = fit_model([labelled(rec)], e)
        covs, idx = batch_covariances(rec.data, rec.sfreq, e, stride=1, chunk=16)
        picks = np.arange(0, len(idx), 25)
        eng = StreamEngine(res.model, rec.sfreq)
        ours, valid = features(covs[picks], "tangent", eng.tangent)
        assert valid.all() and ours.shape[1] == len(e.branches) * n * (n + 1) // 2
        expected = []
        for k, (band, window) in enumerate(e.branches):
            y = SignalChain(n, rec.sfreq, 160.0, band, e.dsp.order, e.dsp.derivative).process(rec.data)
            win = np.stack([y[idx[j] - window + 1 : idx[j] + 1].T for j in picks])
            exact = regularize(Covariances("scm").transform(win), f.regularization, f.eps, f.shrinkage)
            pts = PyriemannTangentSpace(metric="riemann").fit(res.model.reference[k][None])
            expected.append(pts.transform(exact))
        expected = np.concatenate(expected, axis=1)
    err = np.linalg.norm(ours - expected, axis=1) / np.linalg.norm(expected, axis=1)
    assert err.max() < 1e-8


@pytest.mark.realdata
def test_live_bank_probabilities_equal_the_fitted_estimator(shared_data, tmp_path):
    """A bank model trained on S001R03, saved and loaded, streamed on S001R07 in chunks of 13:
    live probabilities equal the scikit-learn estimator's predict_proba to 1e-9."""
    chans = CHANNEL_SETS["sensorimotor"]
    train, test = (select(recording(shared_data, 1, r), chans) for r in (3, 7))
    with threadpool_limits(1):
        res = fit_model([labelled(train)], bank_engine(C=0.1))
        save_model(res.model, tmp_path / "bank.npz")
        model = load_model(tmp_path / "bank.npz")
        assert model.engine.branches == res.model.engine.branches
        eng = StreamEngine(model, test.sfreq)
        n = 2500
        proba = np.concatenate([eng.process(test.data[i : min(n, i + 13)]).proba for i in range(0, n, 13)])
        covs, idx = batch_covariances(test.data[:n], test.sfreq, model.engine, stride=1)
        x, _ = features(covs, "tangent", eng.tangent)
        expected = res.trained.estimator.predict_proba(x)
    assert idx[0] == max(ENSEMBLE) - 1 and np.isnan(proba[: idx[0]]).all()
    np.testing.assert_allclose(proba[idx], expected, rtol=0, atol=1e-9)
    assert 0.05 < expected[:, 1].mean() < 0.95  # not a constant predictor


def test_artifact_checks_one_reference_per_branch(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.standard_normal((3000, 4)) * 3
    labels = (np.arange(3000) // 300) % 2
    item = LabelledData(x, 160.0, ["C3", "Cz", "C4", "Pz"], labels, np.arange(3000) // 300)
    e = bank_engine()
    m = fit_model([item], e).model
    assert m.reference.shape == (len(e.branches), 4, 4)
    save_model(m, tmp_path / "m.npz")
    np.testing.assert_array_equal(load_model(tmp_path / "m.npz").reference, m.reference)
    one = with_id(Model(m.channels, m.engine, m.reference[0], m.classifier, m.params, m.provenance))
    with pytest.raises(ArtifactError, match="branches"):
        save_model(one, tmp_path / "bad.npz")
    # re-centring keeps one session reference per branch, starting at that branch's reference
    live = StreamEngine(m, 160.0, adaptation=AdaptationConfig(enabled=True)).live
    assert len(live.recenterings) == len(e.branches)
    for rc, ref in zip(live.recenterings, m.reference, strict=True):
        np.testing.assert_array_equal(rc.mean, (ref + ref.T) / 2)
