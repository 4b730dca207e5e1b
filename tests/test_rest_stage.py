"""The rest class: labelling, the two-stage live evaluator against the fitted estimators, the artifact."""

from functools import lru_cache

import numpy as np
import pytest

from daemon.config import parse_config
from daemon.core.classifier import make_evaluator
from daemon.core.classifier.staged import TwoStageEvaluator
from daemon.core.engine import StreamEngine, features
from daemon.core.features import TangentSpace
from daemon.core.model import ArtifactError, RestStage, load_model, save_model, with_id
from daemon.datasets import Event
from daemon.offline.labelling import LEFT, NONE, REST, RIGHT, Movement, cue_labels, mocap_labels
from daemon.offline.training import LabelledData, fit_model
from tests.tiny_model import CHANNELS

FS = 160.0


def rest_recording(n_trials: int = 16, seed: int = 0) -> LabelledData:
    """3 s left/right trials (a 10 Hz rhythm on channel 1 or 0) after 4 s of rest (channels 2-3
    carry a rest rhythm), labelled with clean rest."""
    rng = np.random.default_rng(seed)
    trial, rest = int(3 * FS), int(4 * FS)
    total = n_trials * (trial + rest) + rest
    t = np.arange(total) / FS
    x = rng.standard_normal((total, len(CHANNELS))) * 5.0
    events = []
    for k in range(n_trials):
        r0 = k * (trial + rest)
        a = r0 + rest
        x[r0:a, 2] += 10 * np.sin(2 * np.pi * 11 * t[r0:a])
        x[a : a + trial, 1 - k % 2] += 12 * np.sin(2 * np.pi * 10 * t[a : a + trial])
        events += [Event(r0, rest, "rest"), Event(a, trial, ("left", "right")[k % 2])]
    labels, trials = cue_labels(total, events, FS, 0.0, 0.0, rest_settle_s=2.0)
    return LabelledData(x, FS, CHANNELS, labels, trials)


@lru_cache(maxsize=1)
def rest_model():
    engine = parse_config({"engine": {"features": {"train_stride": 8}}}, {}).engine
    return fit_model([rest_recording()], engine, {"dataset": "synthetic-test"})


def test_cue_labels_clean_rest_starts_two_seconds_after_rest_onset():
    events = [Event(0, 800, "rest"), Event(800, 480, "left"), Event(1280, 640, "rest"), Event(1920, 480, "right")]
    lab, tri = cue_labels(2400, events, FS, 0.0, 0.0, rest_settle_s=2.0)
    assert (lab[:320] == NONE).all() and (lab[320:800] == REST).all()
    assert (lab[800:1280] == LEFT).all() and (lab[1280:1600] == NONE).all() and (lab[1600:1920] == REST).all()
    assert (lab[1920:2400] == RIGHT).all()
    # trials and rest periods numbered together in time order
    assert [int(tri[i]) for i in (320, 800, 1600, 1920)] == [0, 1, 2, 3]
    # without rest_settle_s: today's labels
    old, old_tri = cue_labels(2400, events, FS)
    assert set(np.unique(old).tolist()) == {NONE, LEFT, RIGHT} and old_tri[1920] == 1


def test_mocap_rest_is_more_than_pre_s_before_onset_and_settled_after_end():
    moves = [Movement(800, 1000, "left"), Movement(2000, 2200, "right")]
    lab, _ = mocap_labels(3000, moves, FS, pre_s=1.0, rest_settle_s=2.0)
    assert (lab[:640] == REST).all() and (lab[640:1000] == LEFT).all()
    assert (lab[1000:1320] == NONE).all() and (lab[1320:1840] == REST).all() and (lab[1840:2200] == RIGHT).all()
    assert (lab[2520:] == REST).all()


def test_two_stage_live_probabilities_equal_the_estimators():
    res = rest_model()
    m = res.model
    assert m.rest is not None and res.rest is not None
    ws = res.windows
    x, _ = features(ws.covs, "tangent", TangentSpace(m.reference))
    ev = TwoStageEvaluator(make_evaluator(m.classifier, m.params), make_evaluator(m.rest.classifier, m.rest.params))
    p = ev.predict_proba(x)
    np.testing.assert_allclose(p[:, :2], res.trained.estimator.predict_proba(x), rtol=0, atol=1e-9)
    np.testing.assert_allclose(p[:, 2], res.rest.estimator.predict_proba(x)[:, 1], rtol=0, atol=1e-9)
    # it learned: rest windows get the higher p(rest)
    assert p[ws.y == 2, 2].mean() > 0.7 > 0.3 > p[ws.y < 2, 2].mean()


def test_engine_streams_the_rest_probability_of_the_estimator():
    res = rest_model()
    data = rest_recording(n_trials=4, seed=5).data
    eng = StreamEngine(res.model, FS)
    outs = [eng.process(data[a : a + 16]) for a in range(0, len(data), 16)]
    p_rest = np.concatenate([o.p_rest for o in outs])
    ok = np.isfinite(p_rest)
    assert ok.sum() > len(data) // 2
    assert eng.policy.policy == "evidence"  # policy auto: a rest model gets the evidence policy
    # The engine's p(rest) equals the fitted rest estimator on the same windows.
    from daemon.core.engine import batch_covariances
    covs, idx = batch_covariances(data, FS, res.model.engine)
    x, _ = features(covs, "tangent", TangentSpace(res.model.reference))
    want = res.rest.estimator.predict_proba(x)[:, 1]
    np.testing.assert_allclose(p_rest[idx], want, rtol=0, atol=1e-9)


def test_rest_stage_round_trips_and_old_binary_files_load(tmp_path):
    m = rest_model().model
    save_model(m, tmp_path / "r.npz")
    back = load_model(tmp_path / "r.npz")
    assert back.rest is not None and back.rest.structure == "two_stage"
    for k, v in m.rest.params.items():
        np.testing.assert_array_equal(back.rest.params[k], v)
    # a model whose rest stage lost an array is refused, naming the stage
    broken = with_id(type(m)(m.channels, m.engine, m.reference, m.classifier, m.params, m.provenance, "",
                             RestStage("svm", {k: v for k, v in m.rest.params.items() if k != "platt"})))
    with pytest.raises(ArtifactError, match="rest stage"):
        save_model(broken, tmp_path / "b.npz")
    # a binary model saved before rest stages existed still loads (and verifies) as binary
    old = load_model("tests/data/binary_svm_v1.npz")
    assert old.rest is None and old.model_id.startswith("sha256:")
