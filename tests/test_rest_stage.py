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
from daemon.offline.fitting import LabelledData, fit_model
from daemon.offline.labelling import LEFT, NONE, REST, RIGHT, Movement, cue_labels, mocap_labels
from tests.tiny_model import CHANNELS

FS = 160.0


def rest_events(n_trials: int = 16, seed: int = 0, rest_hz: float = 11.0, mimic: bool = False
                ) -> tuple[np.ndarray, list]:
    """3 s left/right trials (a 10 Hz rhythm on channel 1 or 0) after 4 s of rest (channel 2
    carries a ``rest_hz`` rhythm): samples and events (rest, then the trial's side).

    ``mimic``: each rest period also carries a trial's 10 Hz rhythm on a random side, so only
    the ``rest_hz`` rhythm tells rest from intention."""
    rng = np.random.default_rng(seed)
    trial, rest = int(3 * FS), int(4 * FS)
    total = n_trials * (trial + rest) + rest
    t = np.arange(total) / FS
    x = rng.standard_normal((total, len(CHANNELS))) * 5.0
    events = []
    for k in range(n_trials):
        r0 = k * (trial + rest)
        a = r0 + rest
        x[r0:a, 2] += 10 * np.sin(2 * np.pi * rest_hz * t[r0:a])
        if mimic:
            x[r0:a, int(rng.integers(2))] += 12 * np.sin(2 * np.pi * 10 * t[r0:a])
        x[a : a + trial, 1 - k % 2] += 12 * np.sin(2 * np.pi * 10 * t[a : a + trial])
        events += [Event(r0, rest, "rest"), Event(a, trial, ("left", "right")[k % 2])]
    return x, events


def rest_recording(n_trials: int = 16, seed: int = 0, rest_hz: float = 11.0) -> LabelledData:
    """:func:`rest_events` labelled with clean rest."""
    x, events = rest_events(n_trials, seed, rest_hz)
    labels, trials = cue_labels(len(x), events, FS, 0.0, 0.0, rest_settle_s=2.0)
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


# -- a rest stage with a band of its own (dsp.rest_band) ------------------------------------------

REST_HZ, REST_BAND = 25.0, (20.0, 32.0)  # the rest rhythm lies outside the left/right band (5-15 Hz)


@lru_cache(maxsize=1)
def rest_band_model():
    engine = parse_config({"engine": {"features": {"train_stride": 8}, "dsp": {"rest_band": list(REST_BAND)}}},
                          {}).engine
    return fit_model([rest_recording(rest_hz=REST_HZ)], engine, {"dataset": "synthetic-test"})


def assert_stages_stream_their_estimators(res, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stream ``data`` through the live engine of a two-branch rest model: p(left/right) and
    p(rest) equal the fitted estimators' on their own branches' columns to 1e-9. Returns the
    batch covariances and their sample indices."""
    from daemon.core.engine import batch_covariances, make_tangent

    m = res.model
    d = m.n_channels * (m.n_channels + 1) // 2
    eng = StreamEngine(m, FS)
    outs = [eng.process(data[a : a + 16]) for a in range(0, len(data), 16)]
    p = np.concatenate([o.proba for o in outs])
    p_rest = np.concatenate([o.p_rest for o in outs])
    covs, idx = batch_covariances(data, FS, m.engine)
    x, _ = features(covs, "tangent", make_tangent(m))
    assert x.shape[1] == 2 * d
    np.testing.assert_allclose(p[idx], res.trained.estimator.predict_proba(x[:, :d]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(p_rest[idx], res.rest.estimator.predict_proba(x[:, d:])[:, 1], rtol=0, atol=1e-9)
    return covs, idx


def test_rest_band_stages_stream_their_estimators_on_their_own_branches():
    from daemon.core.engine import make_tangent

    res = rest_band_model()
    m = res.model
    assert m.engine.branches == (((5.0, 15.0), 320), (REST_BAND, 320)) and m.engine.stage_branches == ((0,), (1,))
    d = m.n_channels * (m.n_channels + 1) // 2
    assert_stages_stream_their_estimators(res, rest_recording(n_trials=4, seed=5, rest_hz=REST_HZ).data)
    # Only the rest band sees the rest rhythm: the stage learned it there.
    xs, _ = features(res.windows.covs, "tangent", make_tangent(m))
    pr = res.rest.estimator.predict_proba(xs[:, d:])[:, 1]
    y = res.windows.y
    assert pr[y == 2].mean() > 0.7 > 0.3 > pr[y < 2].mean()


def test_rest_band_model_round_trips_and_is_validated(tmp_path):
    m = rest_band_model().model
    save_model(m, tmp_path / "r.npz")
    back = load_model(tmp_path / "r.npz")
    assert back.engine.dsp.rest_band == REST_BAND and back.model_id == m.model_id
    # the left/right parameters must fit the left/right branch alone
    swapped = with_id(type(m)(m.channels, m.engine, m.reference, m.classifier, m.params, m.provenance, "",
                              RestStage("svm", rest_model().model.rest.params)))
    save_model(swapped, tmp_path / "ok.npz")  # same width (one branch each): accepted
    wide = {**m.params, "support_vectors": np.hstack([m.params["support_vectors"]] * 2)}
    with pytest.raises(ArtifactError, match="do not fit"):
        save_model(with_id(type(m)(m.channels, m.engine, m.reference, m.classifier, wide, m.provenance, "",
                                   m.rest)), tmp_path / "w.npz")
    # a rest band without a rest stage is refused
    with pytest.raises(ArtifactError, match="rest_band"):
        save_model(with_id(type(m)(m.channels, m.engine, m.reference, m.classifier, m.params, m.provenance, "")),
                   tmp_path / "n.npz")


def test_rest_band_must_be_a_band_of_its_own():
    from daemon.config.engine import DspConfig

    with pytest.raises(ValueError, match="rest_band"):
        DspConfig(band=(5.0, 15.0), rest_band=(5.0, 15.0))
    assert DspConfig(rest_band=(8.0, 30.0)).bands == ((5.0, 15.0), (8.0, 30.0))


def test_choose_rest_band_takes_the_band_that_carries_rest():
    from daemon.datasets import Recording
    from daemon.offline.rest_search import choose_rest_band

    recs = []
    for seed in (1, 2):
        x, events = rest_events(n_trials=8, seed=seed, rest_hz=REST_HZ, mimic=True)
        recs.append(Recording(x, FS, list(CHANNELS), events, "S000", f"synthetic:{seed}"))
    engine = parse_config({}, {}).engine
    got = choose_rest_band(recs, engine, 0.0, bands=(None, REST_BAND))
    auc = {b: float(np.mean(a)) for b, a in got.fold_auc.items()}
    assert got.band == REST_BAND, auc
    assert auc[REST_BAND] > 0.85 and auc[None] < 0.75


def test_train_subject_gives_the_rest_stage_the_band_cv_chooses():
    from daemon.offline.training import train_subject

    recs = calibration_runs(mimic=True, rest_hz=REST_HZ)
    space, grid = small_search()
    m = train_subject(recs, parse_config({}, {}).engine, space, policy_grid=grid, rest_bands=(REST_BAND,)).result.model
    assert m.engine.dsp.rest_band == REST_BAND and m.provenance["rest_band_cv"]["chosen"] == list(REST_BAND)
    assert m.engine.stage_branches == ((0,), (1,))
    # without candidates (the default) the rest stage gets no band of its own
    m0 = train_subject(recs, parse_config({}, {}).engine, space, policy_grid=grid).result.model
    assert m0.engine.dsp.rest_band is None and "rest_band_cv" not in m0.provenance


def test_whole_window_labels_keep_only_windows_after_their_states_onset():
    from daemon.offline.labelling import whole_window_labels

    events = [Event(0, 800, "rest"), Event(800, 480, "left"), Event(1280, 640, "rest"), Event(1920, 480, "right")]
    lab, _ = cue_labels(2400, events, FS, 0.0, 0.0, rest_settle_s=2.0)
    two = whole_window_labels(lab, events, FS, 2.0)
    # intention from one window (320 samples) after each cue; clean rest already starts 2 s in
    assert (two[:320] == NONE).all() and (two[320:800] == REST).all()
    assert (two[800:1120] == NONE).all() and (two[1120:1280] == LEFT).all()
    assert (two[1280:1600] == NONE).all() and (two[1600:1920] == REST).all()
    assert (two[1920:2240] == NONE).all() and (two[2240:] == RIGHT).all()
    # 3 s windows: the 3 s trial holds no whole window, rest waits 3 s; the input is not changed
    three = whole_window_labels(lab, events, FS, 3.0)
    assert (three[800:1280] == NONE).all() and (three[:480] == NONE).all() and (three[480:800] == REST).all()
    assert (three[1600:1760] == NONE).all() and (three[1760:1920] == REST).all()
    assert (lab[800:1280] == LEFT).all()
    # a shifted span (0.5 s later) keeps its tail past the trial's end, which a rest onset does not clear
    late, _ = cue_labels(2400, events, FS, -0.5, 0.5, rest_settle_s=2.0)
    got = whole_window_labels(late, events, FS, 2.0)
    assert (got[880:1120] == NONE).all() and (got[1120:1360] == LEFT).all()
    # a span that starts before its cue (the motion-capture rule): windows before the cue are not intention
    early, _ = cue_labels(2400, events, FS, 0.5, 0.0, rest_settle_s=2.0)
    got = whole_window_labels(early, events, FS, 2.0)
    assert (early[720:800] == LEFT).all() and (got[720:1120] == NONE).all() and (got[1120:1280] == LEFT).all()


def test_the_rest_stage_learns_only_from_the_windows_its_labels_name():
    from daemon.core.classifier import fit_classifier
    from daemon.core.classifier.staged import rest_targets
    from daemon.offline.fitting import WindowSet, fit_windows, windows_of, with_rest_labels

    engine = parse_config({"engine": {"features": {"train_stride": 8}}}, {}).engine
    ws = windows_of([rest_recording()], engine)
    plain = fit_windows(ws, CHANNELS, engine)
    def arrays(m):  # what the model computes with (its id also hashes the provenance's creation time)
        return [m.reference, *m.params.values(), *m.rest.params.values()]

    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(arrays(a), arrays(b), strict=True))

    # labels equal to y: the same model, array for array
    assert same(fit_windows(WindowSet(ws.covs, ws.y, ws.groups, ws.y.copy()), CHANNELS, engine).model, plain.model)
    # every other labelled window left out of the rest stage only
    y_rest = np.where(np.arange(len(ws.y)) % 2 == 0, ws.y, -1)
    part = fit_windows(WindowSet(ws.covs, ws.y, ws.groups, y_rest), CHANNELS, engine)
    m = y_rest >= 0
    direct = fit_classifier(engine.classifier, part.features[m], rest_targets(y_rest[m]), ws.groups[m])
    for k, v in direct.params.items():
        np.testing.assert_array_equal(part.model.rest.params[k], v)
    for k, v in plain.model.params.items():  # the left/right stage and the reference do not change
        np.testing.assert_array_equal(part.model.params[k], v)
    np.testing.assert_array_equal(part.model.reference, plain.model.reference)
    assert not same(part.model, plain.model)
    # refitting only the rest stage of the plain fit gives the same model
    assert same(with_rest_labels(plain, y_rest).model, part.model)
    with pytest.raises(ValueError, match="rest and intention"):
        fit_windows(WindowSet(ws.covs, ws.y, ws.groups, np.where(ws.y == 2, -1, ws.y)), CHANNELS, engine)


def calibration_runs(mimic: bool = False, rest_hz: float = 11.0) -> list:
    """Two synthetic calibration runs (:func:`rest_events`, seeds 1 and 2) as Recordings."""
    from daemon.datasets import Recording

    recs = []
    for seed in (1, 2):
        x, events = rest_events(n_trials=8, seed=seed, rest_hz=rest_hz, mimic=mimic)
        recs.append(Recording(x, FS, list(CHANNELS), events, "S000", f"synthetic:{seed}"))
    return recs


def small_search(window: int = 320) -> tuple:
    """A one-point search space at ``window`` and a one-point policy grid, for train_subject."""
    from daemon.offline.decision_search import PolicyGrid
    from daemon.offline.search import SearchSpace

    space = SearchSpace(channel_sets=("all",), windows=(window,), bands=((5.0, 15.0),), shifts=(0.0,), Cs=(1.0,),
                        gammas=(1.0,), study_point=False)
    return space, PolicyGrid(commits=(1.0,), rest_gates=(10.0,), taus=(0.5,), dwells=(0.0,), folds=3, stride=8)


def test_train_subject_fits_the_rest_stage_on_the_windows_cv_chooses():
    from daemon.offline.fitting import calibration_blocks, fit_model, labelled_from_cues
    from daemon.offline.labelling import RestWindows
    from daemon.offline.training import train_subject
    from daemon.offline.windows import RestStageCandidate

    recs = calibration_runs()
    space, grid = small_search()
    base = parse_config({}, {}).engine
    every = train_subject(recs, base, space, policy_grid=grid).result.model
    table = every.provenance["decision_search"]["rest_stage"]
    assert [(c["windows"], c["rest_window_s"]) for c in table] == [("labelled", None), ("whole", None), ("whole", 1.0)]
    assert sum(c["chosen"] for c in table) == 1
    won = next(c for c in table if c["chosen"])
    assert every.provenance["labelling"]["rest_windows"] == won["windows"]
    # the study stage's threshold is the one its CV chose
    ds = every.provenance["decision_search"]
    assert [q["threshold"] for q in ds["thresholds"]] == list(grid.thresholds)
    assert every.engine.decision.threshold == ds["threshold"] == max(
        ds["thresholds"], key=lambda q: (q["cv_decision_accuracy"], -abs(q["threshold"] - 0.6), -q["threshold"]))["threshold"]
    assert every.engine.features.rest_window == (None if won["rest_window_s"] is None else 160)
    # only "whole": the final rest stage is the one fitted on whole windows of the model's 2 s
    m = train_subject(recs, base, space, policy_grid=grid,
                      rest_stages=(RestStageCandidate(RestWindows.WHOLE),)).result.model
    assert m.provenance["labelling"]["rest_windows"] == "whole"
    items = [calibration_blocks(labelled_from_cues(r, 0.0, 0.0, 2.0, 2.0)) for r in recs]
    want = fit_model(items, m.engine).model
    for k, v in want.rest.params.items():
        np.testing.assert_array_equal(m.rest.params[k], v)
    other = fit_model([calibration_blocks(labelled_from_cues(r, 0.0, 0.0, 2.0)) for r in recs], m.engine).model
    assert not all(np.array_equal(m.rest.params[k], v) for k, v in other.rest.params.items())


def test_policy_rank_prefers_accuracy_within_the_false_directive_limit():
    from daemon.offline.decision_search import PolicyCandidate, policy_rank

    def cand(acc, false):
        return PolicyCandidate(1.0, 0.3, 10.0, 0.5, 0.0, 3.0, acc, false)

    pts = [cand(0.9, 3.0), cand(0.4, 1.0), cand(0.5, 1.4), cand(0.5, 0.5)]
    assert max(pts, key=lambda c: policy_rank(c, 1.5)) is pts[3]  # same accuracy, fewer false
    over = [cand(0.9, 3.0), cand(0.2, 2.0), cand(0.3, 2.0)]
    assert max(over, key=lambda c: policy_rank(c, 1.5)) is over[2]  # none within: fewest false, then accuracy


# -- a rest stage with a window of its own (features.rest_window) ----------------------------------


@lru_cache(maxsize=1)
def rest_window_model():
    engine = parse_config({"engine": {"features": {"train_stride": 8, "window": 320, "rest_window": 160}}},
                          {}).engine
    return fit_model([rest_recording()], engine, {"dataset": "synthetic-test"})


def test_rest_window_stage_streams_its_estimator_on_its_own_branch(tmp_path):
    from daemon.core.engine import batch_covariances

    res = rest_window_model()
    m = res.model
    assert m.engine.branches == (((5.0, 15.0), 320), ((5.0, 15.0), 160)) and m.engine.stage_branches == ((0,), (1,))
    data = rest_recording(n_trials=4, seed=5).data
    covs, idx = assert_stages_stream_their_estimators(res, data)
    # the 1 s branch is its own: the covariance of the newest 160 samples, not the 320 of the left/right one
    one = parse_config({"engine": {"features": {"window": 160}}}, {}).engine
    c1, i1 = batch_covariances(data, FS, one)
    common, a, b = np.intersect1d(idx, i1, return_indices=True)
    np.testing.assert_allclose(covs[a, 1], c1[b], rtol=1e-10, atol=0)
    # it round-trips, and without a rest stage it is refused
    save_model(m, tmp_path / "w.npz")
    assert load_model(tmp_path / "w.npz").engine.features.rest_window == 160
    with pytest.raises(ArtifactError, match="rest_window"):
        save_model(with_id(type(m)(m.channels, m.engine, m.reference, m.classifier, m.params, m.provenance, "")),
                   tmp_path / "n.npz")


def test_rest_window_is_a_window_of_its_own_on_single_branch_features():
    from daemon.config.engine import EngineConfig

    with pytest.raises(ValueError, match="rest_window"):
        EngineConfig(features={"window": 320, "rest_window": 320})
    with pytest.raises(ValueError, match="rest_window"):
        EngineConfig(features={"rest_window": 160}, dsp={"rest_band": (8.0, 30.0)})
    with pytest.raises(ValueError, match="rest_window"):
        EngineConfig(features={"rest_window": 160, "ensemble": (160, 320)})
    # older models (no rest_window) keep their metadata: the key is absent from the record
    from daemon.core.model.artifact import _engine_record

    assert "rest_window" not in _engine_record(EngineConfig())["features"]
    assert _engine_record(EngineConfig(features={"rest_window": 160}))["features"]["rest_window"] == 160


def test_a_rest_branch_added_to_a_one_branch_fit_equals_the_two_branch_fit():
    from daemon.offline.fitting import WindowSet, fit_windows, windows_of, with_rest_branch

    wide = rest_window_model()
    e2 = wide.model.engine
    e1 = e2.model_copy(update={"features": e2.features.model_copy(update={"rest_window": None})})
    ws = windows_of([rest_recording()], e2)
    one = fit_windows(WindowSet(ws.covs[:, 0], ws.y, ws.groups), CHANNELS, e1)
    got = with_rest_branch(one, ws.covs, ws.y, e2).model
    want = fit_windows(ws, CHANNELS, e2).model
    assert got.engine == want.engine
    np.testing.assert_array_equal(got.reference, want.reference)
    for a, b in ((got.params, want.params), (got.rest.params, want.rest.params)):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    with pytest.raises(ValueError, match="rest branch"):
        with_rest_branch(one, ws.covs, ws.y, e1)


def test_a_rest_stage_candidate_without_windows_to_learn_from_is_skipped():
    from daemon.offline.training import train_subject

    # 3 s windows and 3 s trials: no window lies wholly inside a trial; a 2 s branch's do
    space, grid = small_search(480)
    m = train_subject(calibration_runs(), parse_config({}, {}).engine, space, policy_grid=grid).result.model
    table = m.provenance["decision_search"]["rest_stage"]
    assert [(c["windows"], c["rest_window_s"]) for c in table] == [("labelled", None), ("whole", None), ("whole", 2.0)]
    assert "skipped" in table[1] and not table[1]["chosen"]
    assert "skipped" not in table[0] and "skipped" not in table[2]
    assert sum(c["chosen"] for c in table) == 1


def test_the_study_decisions_are_scored_whatever_the_live_policy():
    """``decision_accuracy`` is the study's figure for every model (issue 14): the evidence
    policy's run carries the study stage's labels, equal to a study-policy run's own, through a
    stretch of non-finite samples (a reset inside a chunk) too."""
    from daemon.core.decision import Policy
    from daemon.datasets import Recording
    from daemon.offline.evaluation import score, stream_run

    model = rest_model().model
    x, events = rest_events(n_trials=6, seed=5)
    x[3000:3005] = np.nan
    rec = Recording(x, FS, list(CHANNELS), events, "S000", "synthetic:5")
    evidence = stream_run(model, rec, chunk=16)
    study = stream_run(model, rec, 16, model.engine.decision.model_copy(update={"policy": "study"}))
    assert (evidence.policy, study.policy) == (Policy.EVIDENCE, Policy.STUDY)
    np.testing.assert_array_equal(evidence.study.seq, study.samples.seq)
    np.testing.assert_array_equal(evidence.study.p_right, study.samples.p_right)
    np.testing.assert_array_equal(evidence.study.decision, study.samples.decision)
    np.testing.assert_array_equal(study.study.decision, study.samples.decision)
    assert (evidence.samples.decision != evidence.study.decision).mean() > 0.3  # the evidence labels differ
    assert score(evidence.study, rec)["decision_accuracy"] == score(study.samples, rec)["decision_accuracy"] > 0.8


def test_every_choice_of_the_default_training_reads_only_its_training_runs(monkeypatch):
    """The grid search, the prior's weight, the rest stage, the decision levels and the study
    threshold of `intentd train`'s default training see windows of the training runs (and the
    prior's other subject) only: a held-out run cannot take part in any choice."""
    import daemon.offline.prior as prior_mod
    import daemon.offline.search as search_mod
    import daemon.offline.windows as windows_mod
    from daemon.datasets import Recording
    from daemon.offline.training import train_subject
    from tests.tiny_model import spy_on_windows

    seen = spy_on_windows(monkeypatch, windows_mod, search_mod, prior_mod)
    train = calibration_runs()
    other = []
    for seed in (7, 8):
        x, events = rest_events(n_trials=8, seed=seed)
        other.append(Recording(x, FS, list(CHANNELS), events, "S900", f"synthetic:{seed}"))
    space, grid = small_search()
    model = train_subject(train, parse_config({}, {}).engine, space, policy_grid=grid,
                          prior_sources={"S900": other}).result.model
    assert seen == {"synthetic:1", "synthetic:2", "synthetic:7", "synthetic:8"}
    assert "prior_cv" in model.provenance and "threshold" in model.provenance["decision_search"]


def test_the_cued_span_is_chosen_within_the_latency_budget():
    """Out-of-fold probabilities that name each trial's side only 3.5-5 s after its cue: without
    a budget the latest spans win; under the default 3 s budget no span may end later than 3 s,
    and a budget no span fits is refused."""
    from daemon.datasets import Recording
    from daemon.offline.decision_search import OutOfFold, PolicyGrid, search_decision

    x, events = rest_events(n_trials=8, seed=3)
    rec = Recording(x, FS, list(CHANNELS), events, "S000", "synthetic:3")
    samples = np.arange(0, len(x), 4)
    p = np.full((len(samples), 3), [0.5, 0.5, 0.0])
    for e in events:
        if e.label in ("left", "right"):
            late = (samples >= e.onset + 3.5 * FS) & (samples < e.onset + 5.0 * FS)
            p[late, :2] = [0.1, 0.9] if e.label == "right" else [0.9, 0.1]
    oof = OutOfFold([(0, samples, p)], FS / 4)
    engine = parse_config({}, {}).engine
    grid = PolicyGrid(commits=(1.0,), rest_gates=(10.0,), taus=(0.5,), dwells=(0.0,))
    late = search_decision([rec], engine, 0.0, grid.__class__(**{**grid.__dict__, "cue_latency_s": 5.0}), oof)
    assert late.cue_span[1] >= 4.0 and late.cue_spans[late.cue_span] == 1.0
    budget = search_decision([rec], engine, 0.0, grid, oof)
    assert grid.cue_latency_s == 3.0 and budget.cue_span[1] <= 3.0
    assert max(b for _, b in budget.cue_spans) <= 3.0
    with pytest.raises(ValueError, match="latency budget"):
        search_decision([rec], engine, 0.0, grid.__class__(**{**grid.__dict__, "cue_latency_s": 1.0}), oof)
