import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from daemon.config import ClassifierConfig, parse_config
from daemon.core.classifier import fit_classifier, make_evaluator
from daemon.core.engine import StreamEngine, batch_covariances, features
from daemon.core.features import TangentSpace
from daemon.offline.fitting import LabelledData, fit_model, windows_of
from daemon.offline.regions import CHANNEL_SETS, resolve
from tests.engine_fixtures import labelled, recording, trained


def toy(n=400, d=12, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, d))
    y = (x[:, 0] - 0.7 * x[:, 1] + 0.8 * rng.standard_normal(n) > 0).astype(int)
    return x, y, np.arange(n) // 8


@pytest.mark.parametrize("kind", ["svm", "logreg", "mlp", "forest"])
def test_live_evaluators_equal_estimators(kind):
    x, y, g = toy()
    tr = fit_classifier(ClassifierConfig(kind=kind, trees=25), x, y, g)
    xt = np.random.default_rng(9).standard_normal((300, 12)) * 1.5
    ours = make_evaluator(kind, tr.params).predict_proba(xt)
    np.testing.assert_allclose(ours, tr.estimator.predict_proba(xt), rtol=0, atol=1e-12)
    assert np.mean(np.argmax(ours, 1) == (xt[:, 0] - 0.7 * xt[:, 1] > 0)) > 0.7  # it learned


def test_svm_fast_mode_error_bound():
    x, y, g = toy(d=300)
    tr = fit_classifier(ClassifierConfig(kind="svm"), x, y, g)
    xt = np.random.default_rng(3).standard_normal((500, 300))
    exact = make_evaluator("svm", tr.params).predict_proba(xt)
    fast = make_evaluator("svm", tr.params, fast=True).predict_proba(xt)
    assert np.abs(fast - exact).max() < 1e-6


@pytest.mark.realdata
@pytest.mark.parametrize("kind", ["svm", "mdm"])
def test_live_path_probabilities_equal_predict_proba_on_real_data(shared_data, kind):
    """Model trained on S001R03; S001R07 streamed chunk by chunk through the engine."""
    res = trained(shared_data, kind)
    rec = recording(shared_data, 1, 7)
    with threadpool_limits(1):
        eng = StreamEngine(res.model, rec.sfreq)
        n = 3000  # 2,680 windows compared
        proba = np.concatenate([eng.process(rec.data[i : min(n, i + 13)]).proba for i in range(0, n, 13)])
        covs, idx = batch_covariances(rec.data[:n], rec.sfreq, res.model.engine, stride=1)
        if kind == "mdm":
            expected = res.trained.estimator.predict_proba(covs)
        else:
            x, _ = features(covs, "tangent", eng.tangent)
            expected = res.trained.estimator.predict_proba(x)
    assert np.isnan(proba[: idx[0]]).all()
    np.testing.assert_allclose(proba[idx], expected, rtol=0, atol=1e-9)


@pytest.mark.realdata
def test_trained_svm_windows_and_parameters(shared_data):
    res = trained(shared_data, "svm")
    ws = res.windows
    assert ws.covs.shape[1:] == (64, 64)
    assert set(np.unique(ws.y)) == {0, 1}
    assert res.model.params["support_vectors"].shape[1] == 64 * 65 // 2
    lab = labelled(recording(shared_data, 1, 3))
    assert len(np.unique(ws.groups)) == len(np.unique(lab.trials[lab.trials >= 0]))


def _sensorimotor(lab: LabelledData) -> LabelledData:
    names = resolve(lab.channels, CHANNEL_SETS["sensorimotor"])
    idx = [list(lab.channels).index(c) for c in names]
    return LabelledData(lab.data[:, idx], lab.sfreq, names, lab.labels, lab.trials)


@pytest.mark.realdata
def test_trained_svm_is_better_than_chance_on_another_run(shared_data):
    """S001: trained on run 3, scored on every 16th window of run 7 (same task, minutes later),
    with the sensorimotor strip and the mu/beta band (8-30 Hz) fixed beforehand. Measured 0.74
    (615 windows); chance is 0.5. The 64-channel 5-15 Hz default stays near chance on this pair."""
    eng = parse_config({"engine": {"dsp": {"band": [8.0, 30.0]}, "features": {"train_stride": 16}}}, {}).engine
    with threadpool_limits(1):
        res = fit_model([_sensorimotor(labelled(recording(shared_data, 1, 3)))], eng)
        held_out = windows_of([_sensorimotor(labelled(recording(shared_data, 1, 7)))], eng)
        x, valid = features(held_out.covs, "tangent", TangentSpace(res.model.reference))
        predicted = make_evaluator("svm", res.model.params).predict_proba(x).argmax(axis=1)
    assert valid.all() and len(held_out.y) > 500
    assert np.mean(predicted == held_out.y) > 0.65


@pytest.mark.realdata
def test_fast_mode_bound_on_real_data(shared_data):
    """service.fast_mode (float32 kernel products): probabilities within 1e-6 of the exact path
    and identical decisions on >= 99.9% of real-data samples (S001R07)."""
    res = trained(shared_data, "svm")
    rec = recording(shared_data, 1, 7)
    n = 6000
    with threadpool_limits(1):
        exact, fast = StreamEngine(res.model, rec.sfreq), StreamEngine(res.model, rec.sfreq, fast=True)
        pe, pf, de, df = [], [], [], []
        for i in range(0, n, 16):
            a, b = exact.process(rec.data[i : i + 16]), fast.process(rec.data[i : i + 16])
            pe.append(a.proba)
            pf.append(b.proba)
            de += [d.label for d in a.decisions]
            df += [d.label for d in b.decisions]
    pe, pf = np.concatenate(pe), np.concatenate(pf)
    ok = ~np.isnan(pe[:, 0])
    assert np.abs(pe[ok] - pf[ok]).max() < 1e-6
    assert np.mean(np.array(de) == np.array(df)) >= 0.999
