"""Issue 8: online potato, unsupervised re-centring, and the plain path when both are off."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError
from pyriemann.geometry.distance import distance_riemann
from pyriemann.geometry.mean import mean_riemann
from threadpoolctl import threadpool_limits

from daemon.config.adaptation import AdaptationConfig, ArtifactConfig
from daemon.config.engine import EngineConfig
from daemon.core.adaptation import OnlinePotato, Recentering
from daemon.core.adaptation.potato import field_indices
from daemon.core.engine import (
    StreamEngine,
    batch_covariances,
)
from daemon.core.model import with_id
from daemon.offline.inject import inband_snr, inject
from tests import plain_engine_record
from tests.engine_fixtures import recording, trained


def run(engine: StreamEngine, x: np.ndarray, chunk: int):
    res = [engine.process(x[i : i + chunk]) for i in range(0, len(x), chunk)]
    return np.concatenate([r.proba for r in res]), [d for r in res for d in r.decisions]


def test_config_defaults_are_off_and_strict():
    cfg = EngineConfig()
    assert not cfg.artifact.enabled and not cfg.adaptation.enabled
    with pytest.raises(ValidationError):
        ArtifactConfig(threshold=0)
    with pytest.raises(ValidationError):
        AdaptationConfig(rate=2)
    with pytest.raises(ValidationError):
        AdaptationConfig(bogus=1)


def test_both_off_gives_the_recorded_plain_engine_outputs():
    """Potato and re-centring switched off through config: the outputs the plain engine gave
    when they were recorded (tests/plain_engine_record.py), warm-up and gap included. Labels,
    reasons and votes exactly; probabilities bit for bit on the recording machine, and to 1e-12
    elsewhere (another CPU's BLAS kernels may round the last bits differently)."""
    model, x, recorded = plain_engine_record.load()
    eng = StreamEngine(model, 160.0, artifact=ArtifactConfig(enabled=False),
                       adaptation=AdaptationConfig(enabled=False))
    assert eng.live is None
    got = plain_engine_record.run(eng, x)
    np.testing.assert_array_equal(np.isnan(got["proba"]), np.isnan(recorded["proba"]))
    np.testing.assert_allclose(got["proba"], recorded["proba"], rtol=0, atol=1e-12)
    for key in ("label", "reason", "votes"):
        np.testing.assert_array_equal(got[key], recorded[key], err_msg=key)
    assert (recorded["reason"] == "ok").sum() > 100 and (recorded["reason"] == "warmup").sum() > 320


@pytest.mark.realdata
def test_recentering_with_zero_rate_is_the_plain_path(shared_data):
    """Switched on but frozen, the live path (own projection, block loop) gives the plain path's
    results (to the last bits: it batches the linear algebra per block, not per chunk)."""
    model = trained(shared_data).model
    x = recording(shared_data, 1, 7).data[:2000]
    with threadpool_limits(1):
        p0, d0 = run(StreamEngine(model, 160.0), x, 50)
        eng = StreamEngine(model, 160.0, adaptation=AdaptationConfig(enabled=True, rate=0.0))
        p1, d1 = run(eng, x, 50)
    np.testing.assert_allclose(p1, p0, rtol=1e-12, atol=1e-14)
    assert [o.label for o in d0] == [o.label for o in d1] and sum(o.reason == "ok" for o in d1) > 100
    assert np.array_equal(eng.live.recentering.mean, (model.reference + model.reference.T) / 2)


@pytest.mark.realdata
def test_live_path_does_not_depend_on_chunking(shared_data):
    model = trained(shared_data).model
    x = recording(shared_data, 1, 7).data[:1400]
    cfg = dict(artifact=ArtifactConfig(enabled=True, calibration_s=2.0),
               adaptation=AdaptationConfig(enabled=True, rate=0.01, every=8))
    with threadpool_limits(1):
        p1, d1 = run(StreamEngine(model, 160.0, **cfg), x, 7)
        p2, d2 = run(StreamEngine(model, 160.0, **cfg), x, 64)
    np.testing.assert_allclose(p1, p2, rtol=1e-9, atol=1e-12)
    assert [o.reason for o in d1] == [o.reason for o in d2]


@pytest.mark.realdata
def test_recentering_converges_towards_the_new_session_mean(shared_data):
    """Model of run 3 (executed), stream run 12 (imagined, minutes later): the session
    reference moves from the training mean towards run 12's own Riemannian mean."""
    model = trained(shared_data).model
    rec = recording(shared_data, 1, 12)
    with threadpool_limits(1):
        covs, _ = batch_covariances(rec.data, rec.sfreq, model.engine, stride=32)
        target = mean_riemann(covs)
        eng = StreamEngine(model, rec.sfreq, adaptation=AdaptationConfig(enabled=True))
        start = distance_riemann(model.reference, target)
        dist = []
        for i in range(0, rec.n_samples, 160):
            eng.process(rec.data[i : i + 160])
            dist.append(eng.live.recentering.distance_to(target))
    rc = eng.live.recentering
    assert rc.updates > 100 and min(rc.accepted) > 0
    assert dist[-1] < 0.75 * start  # moved most of the way
    assert dist[-1] < dist[len(dist) // 4]  # still converging, not oscillating away


def test_recentering_one_class_session_moves_half_way():
    """Guard against pyriemann #490: a session whose windows all look like one class drags the
    reference only to the midpoint between the training reference and that class's centre;
    a balanced session is re-centred fully."""
    rng = np.random.default_rng(0)
    n = 4
    a = rng.standard_normal((n, n))
    s = (a + a.T) / 4
    w, v = np.linalg.eigh(s)
    shifted = (v * np.exp(w)) @ v.T  # session centre expm(S), training reference I
    logm = np.repeat(s[None], 16, axis=0)
    for balanced, expected in ((False, 0.5), (True, 1.0)):
        rc = Recentering(np.eye(n), rate=0.05, confidence=0.6)
        for k in range(400):
            proba = np.tile([0.9, 0.1], (16, 1))
            if balanced and k % 2:
                proba = proba[:, ::-1]
            # whitened logs of the (constant) session windows at the current reference
            wi = np.linalg.eigvalsh(rc.isqrt @ shifted @ rc.isqrt)
            assert np.all(wi > 0)
            lw, lv = np.linalg.eigh(rc.isqrt @ shifted @ rc.isqrt)
            logm = np.repeat(((lv * np.log(lw)) @ lv.T)[None], 16, axis=0)
            rc.update(logm, proba, np.ones(16, dtype=bool))
        moved = distance_riemann(np.eye(n), rc.mean) / distance_riemann(np.eye(n), shifted)
        assert moved == pytest.approx(expected, abs=0.05)


@pytest.mark.realdata
def test_state_survives_hot_reload_only_for_the_same_model(shared_data):
    model = trained(shared_data).model
    x = recording(shared_data, 1, 7).data[:1200]
    ada = AdaptationConfig(enabled=True, rate=0.01)
    with threadpool_limits(1):
        old = StreamEngine(model, 160.0, adaptation=ada)
        run(old, x, 100)
        assert old.live.recentering.updates > 0
        # The service's hot swap: a new engine from the factory, signal state handed over.
        same = StreamEngine(model, 160.0, adaptation=ada)
        same.chain, same.cov = old.chain, old.cov
        assert same.live is old.live
        other_model = with_id(type(model)(model.channels, model.engine, model.reference, model.classifier,
                                          model.params, {**model.provenance, "note": "retrained"}))
        assert other_model.model_id != model.model_id
        other = StreamEngine(other_model, 160.0, adaptation=ada)
        other.chain, other.cov = old.chain, old.cov
        assert other.live is not old.live and other.live.recentering.updates == 0
        frozen = StreamEngine(model, 160.0, adaptation=AdaptationConfig(enabled=True, rate=0.0))
        frozen.cov = old.cov  # other settings: start afresh too
        assert frozen.live.recentering.updates == 0


def test_fields_cover_a_standard_cap_and_any_other_montage():
    chans = [f"X{i}" for i in range(20)]
    f = field_indices(chans)
    assert sorted(np.concatenate(f).tolist()) == list(range(20)) and all(len(i) >= 2 for i in f)


@pytest.mark.realdata
def test_potato_flags_artifact_windows_and_spares_clean_ones(shared_data):
    """Real run 12 of subject 1 with blinks, EMG bursts and electrode pops injected.

    An artifact window is one where the injected signal, through the engine's own DSP, carries
    at least as much energy as the EEG on some channel (in-band SNR >= 1: the artifact can
    distort the features); a clean window is one no injected signal reaches."""
    model = trained(shared_data).model
    rec = recording(shared_data, 1, 12)
    eng = model.engine
    x, events = inject(rec.data, rec.sfreq, rec.channels, kinds=("blink", "emg", "pop"), seed=1)
    with threadpool_limits(1):
        covs, idx = batch_covariances(x, rec.sfreq, eng)
        snr = inband_snr(rec.data, x, rec.sfreq, eng)[idx]
        cfg = ArtifactConfig()
        calib = round(cfg.calibration_s * eng.dsp.sfreq)
        pot = OnlinePotato(model.reference, model.channels, cfg.threshold, calib, cfg.rate)
        flags = np.concatenate([pot.step(covs[i : i + 16]) for i in range(0, len(covs), 16)])
    live = np.arange(len(covs)) >= calib
    # (the IIR filter's tails never reach exactly zero: "none" is below 0.1% of the EEG's energy)
    art, clean = live & (snr >= 1), live & (snr < 1e-3)
    # Windows holding a whole injected event, per kind (docs/adaptation.md prints this table).
    w = eng.features.window
    whole = {}
    for kind in ("blink", "emg", "pop"):
        span = np.zeros(idx.max() + 1, dtype=bool)
        for e in events:
            if e.kind == kind:
                span[e.stop - 1 : e.start + w] = True
        whole[kind] = live & span[idx]
    table = {name: {"windows": int(m.sum()), "flagged": round(float(flags[m].mean()), 4),
                    "snr_median": round(float(np.median(snr[m])), 3),
                    "snr_p95": round(float(np.percentile(snr[m], 95)), 3)}
             for name, m in {"artifact": art, "clean": clean, **whole}.items()}
    print("POTATO", json.dumps(table))
    assert art.sum() > 300 and clean.sum() > 5000
    assert flags[art].mean() >= 0.95
    assert flags[clean].mean() < 0.05
    # The specified blinks (below 5 Hz) and 20-60 Hz bursts barely reach the 5-15 Hz features.
    for kind in ("blink", "emg"):
        assert table[kind]["snr_p95"] < 0.5


@pytest.mark.realdata
def test_engine_abstains_with_reason_artifact(shared_data):
    model = trained(shared_data).model
    rec = recording(shared_data, 1, 7)
    x = rec.data[:6600].copy()
    x[6000:, 12] += 800.0 * np.exp(-np.arange(600) / 80.0)  # an electrode pop at sample 6000
    with threadpool_limits(1):
        eng = StreamEngine(model, rec.sfreq, artifact=ArtifactConfig(enabled=True))
        p, d = run(eng, x, 32)
    reasons = np.array([o.reason for o in d])
    assert "artifact" not in reasons[:5120]  # calibrating: 30 s of windows after the first
    assert np.mean(reasons[5120:6000] == "artifact") < 0.05
    hit = reasons[6000:6300] == "artifact"
    assert hit.mean() > 0.9
    assert np.all(np.isnan(p[6000:6300][hit]))
    assert eng.counters.abstained["artifact"] == int((reasons == "artifact").sum())
