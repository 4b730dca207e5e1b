"""Potato and re-centring on models of several branches: the rest stage's own branch (window or
band), a filter bank and a window ensemble; batch = stream, off = recorded, live over Zenoh."""

from __future__ import annotations

import asyncio
import dataclasses
import json
from functools import lru_cache

import numpy as np
import pytest
from pydantic import ValidationError
from threadpoolctl import threadpool_limits

from daemon.config import parse_config
from daemon.config.adaptation import AdaptationConfig, ArtifactConfig
from daemon.config.engine import EngineConfig
from daemon.core.adaptation import OnlinePotato
from daemon.core.engine import StreamEngine, adapted_batch, batch_covariances
from daemon.core.model import load_model, save_model, with_id
from daemon.offline.fitting import fit_model
from tests import plain_engine_record
from tests.test_rest_stage import rest_band_model, rest_events, rest_recording, rest_window_model
from tests.tiny_model import synthetic, tiny_model

FS = 160.0
ART = ArtifactConfig(enabled=True, calibration_s=5.0, rate=0.001)
ADA = AdaptationConfig(enabled=True, rate=0.01, every=8)


@lru_cache(maxsize=2)
def bank_model(kind: str):
    """A binary model of two branches: a filter bank (two bands) or a window ensemble."""
    tree = {"dsp": {"bank": [[5.0, 15.0], [15.0, 30.0]]}} if kind == "bank" else {"features": {"ensemble": [160, 320]}}
    tree.setdefault("features", {})["train_stride"] = 8
    return fit_model([synthetic()], parse_config({"engine": tree}, {}).engine, {"dataset": "synthetic-test"}).model


MODELS = {
    "rest_window": lambda: rest_window_model().model,
    "rest_band": lambda: rest_band_model().model,
    "bank": lambda: bank_model("bank"),
    "ensemble": lambda: bank_model("ensemble"),
}


def stream_input(seed: int = 9) -> np.ndarray:
    """Rest/trial cycles with a short non-finite gap and an electrode pop after the potato's
    calibration (5 s)."""
    x = rest_recording(n_trials=6, seed=seed).data.copy()
    x[2500:2503] = np.nan
    x[4000:4300, 3] += 600 * np.exp(-np.arange(300) / 60)
    return x


def stream(engine: StreamEngine, x: np.ndarray, chunk: int):
    res = [engine.process(x[i : i + chunk]) for i in range(0, len(x), chunk)]
    p = np.concatenate([r.proba for r in res])
    if engine.has_rest:
        p = np.column_stack([p, np.concatenate([r.p_rest for r in res])])
    return p, np.array([str(d.reason) for r in res for d in r.decisions])


def test_both_off_gives_the_recorded_outputs_of_a_two_branch_model():
    """A model with a rest branch (``features.rest_window``), both switched off through config:
    the outputs its plain engine gave when recorded (tests/plain_engine_record.py), p(rest) too."""
    model, x, recorded = plain_engine_record.load(two_branch=True)
    assert len(model.engine.branches) == 2
    eng = StreamEngine(model, FS, artifact=ArtifactConfig(enabled=False), adaptation=AdaptationConfig(enabled=False))
    assert eng.live is None
    got = plain_engine_record.run(eng, x)
    for key in ("proba", "p_rest"):
        np.testing.assert_array_equal(np.isnan(got[key]), np.isnan(recorded[key]))
        np.testing.assert_allclose(got[key], recorded[key], rtol=0, atol=1e-12, err_msg=key)
    for key in ("label", "reason", "votes"):
        np.testing.assert_array_equal(got[key], recorded[key], err_msg=key)
    assert (recorded["reason"] == "ok").sum() > 1000 and (recorded["reason"] == "warmup").sum() >= 320


@pytest.mark.parametrize("name", list(MODELS))
def test_streaming_equals_the_batch_path_on_every_branch(name):
    """Both on: the engine fed in 37- and 5-sample chunks gives, at every complete window, the
    batch path's probabilities (``adapted_batch`` over ``batch_covariances``) and its artifact
    flags, through a gap; every branch's potato and reference learned."""
    model = MODELS[name]()
    assert len(model.engine.branches) == 2
    x = stream_input()
    with threadpool_limits(1):
        covs, idx = batch_covariances(x, FS, model.engine)
        bp, valid, artifact = adapted_batch(model, covs, idx, ART, ADA)
        for chunk in (37, 5):
            eng = StreamEngine(model, FS, artifact=ART, adaptation=ADA)
            p, reasons = stream(eng, x, chunk)
            np.testing.assert_array_equal(np.isnan(p[idx]), np.isnan(bp))
            np.testing.assert_allclose(p[idx], bp, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(reasons[idx] == "artifact", artifact)
    assert valid.all() and 20 < artifact.sum() < 0.2 * len(idx)
    assert np.isin(np.flatnonzero(artifact), np.flatnonzero((idx >= 4000) & (idx < 4300 + 320))).mean() > 0.9
    live = eng.live
    assert len(live.potatoes) == len(live.recenterings) == 2
    for k, rc in enumerate(live.recenterings):
        assert rc.updates > 100 and rc.distance_to(model.reference[k]) > 0.05, k
    assert all(pot.calibrated for pot in live.potatoes)


def test_a_window_flagged_on_the_rest_branch_alone_abstains():
    """A 25 Hz burst lies outside the left/right band (5-15 Hz) and inside the rest stage's
    (20-32 Hz): the left/right branch's own potato barely sees it; the engine, whose potato
    reads both branches, abstains on the windows it reaches."""
    model = rest_band_model().model
    x = rest_recording(n_trials=6, seed=4).data.copy()
    t = np.arange(480) / FS
    x[4000:4480, 0] += 30 * np.sin(2 * np.pi * 25 * t)
    art = ArtifactConfig(enabled=True, calibration_s=5.0)
    with threadpool_limits(1):
        eng = StreamEngine(model, FS, artifact=art)
        _, reasons = stream(eng, x, 16)
        covs, idx = batch_covariances(x, FS, model.engine)
        calib = round(art.calibration_s * FS)
        own = OnlinePotato(model.reference[0], model.channels, art.threshold, calib, art.rate)
        alone = np.concatenate([own.step(covs[i : i + 8, 0]) for i in range(0, len(covs), 8)])
    burst = (idx >= 4100) & (idx < 4480)  # windows holding at least 100 samples of it
    assert np.mean(reasons[idx][burst] == "artifact") > 0.9
    assert alone[burst].mean() < 0.1
    untouched = ((idx < 4000) | (idx >= 4480 + 320)) & (idx > calib + 320)  # windows it does not reach
    assert np.mean(reasons[idx][untouched] == "artifact") < 0.05


def test_every_branch_recentres_from_the_same_confident_windows():
    """One acceptance rule for all branches: valid, no artifact and max(p_left, p_right) above
    ``adaptation.confidence`` (a rest stage's p(rest) takes no part); each branch's class
    centres count exactly those windows, by their predicted side."""
    model = rest_window_model().model
    x = stream_input()
    ada = AdaptationConfig(enabled=True, rate=0.01, every=8, confidence=0.7)
    with threadpool_limits(1):
        eng = StreamEngine(model, FS, adaptation=ada)
        p, _ = stream(eng, x, 16)
    lr = p[np.isfinite(p[:, 0]), :2]
    sure = lr.max(axis=1) > ada.confidence
    want = [int((sure & (lr[:, 0] >= lr[:, 1])).sum()), int((sure & (lr[:, 1] > lr[:, 0])).sum())]
    assert min(want) > 50
    for rc in eng.live.recenterings:
        assert rc.accepted.tolist() == want


def test_refusals_name_the_users_settings():
    # every branch layout training makes is accepted, both on
    for tree in ({"features": {"rest_window": 160}}, {"dsp": {"rest_band": [20.0, 32.0]}},
                 {"dsp": {"bank": [[5.0, 15.0], [15.0, 30.0]]}}, {"features": {"ensemble": [160, 320]}}):
        EngineConfig(**tree, artifact={"enabled": True}, adaptation={"enabled": True})
    with pytest.raises(ValidationError, match=r"engine\.artifact\.enabled needs engine\.features\.kind: tangent"):
        EngineConfig(features={"kind": "covariance"}, artifact={"enabled": True})
    with pytest.raises(ValidationError, match=r"engine\.adaptation\.enabled needs .*engine\.classifier\.kind is 'mdm'"):
        EngineConfig(classifier={"kind": "mdm"}, adaptation={"enabled": True})
    # an override given to the engine of a model that cannot take it: the same words
    with pytest.raises(ValueError, match=r"engine\.artifact\.enabled and engine\.adaptation\.enabled needs"):
        StreamEngine(tiny_model("mdm"), FS, artifact=ArtifactConfig(enabled=True),
                     adaptation=AdaptationConfig(enabled=True))


# -- live over Zenoh ---------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def trained_rest_branch_model():
    """``intentd train``'s training (train_subject, a small grid) with the rest stage's
    candidate fixed to a branch of its own (1 s shorter than the 2 s window)."""
    from daemon.offline.labelling import RestWindows
    from daemon.offline.training import train_subject
    from daemon.offline.windows import RestStageCandidate
    from tests.test_rest_stage import calibration_runs, small_search

    space, grid = small_search()
    m = train_subject(calibration_runs(), parse_config({}, {}).engine, space, policy_grid=grid,
                      rest_stages=(RestStageCandidate(RestWindows.WHOLE, 160),)).result.model
    assert m.engine.features.rest_window == 160 and len(m.engine.branches) == 2 and m.rest is not None
    return m


def with_settings(model, **sections):
    """The model with ``engine.artifact`` / ``engine.adaptation`` set (what a config at training gives)."""
    return with_id(dataclasses.replace(model, engine=model.engine.model_copy(update=sections), model_id=""))


async def serve(model_path, data: np.ndarray, chunk: int = 16):
    """A daemon serving ``model_path`` as stream s1's model; ``data`` published in chunks over a
    loopback router. Returns the decision messages and the stream's status."""
    from adapters.sources.publisher import StreamPublisher, make_stream_info
    from daemon.bus import open_session
    from daemon.service.daemon import IntentService
    from daemon.wire import Status, decode_json
    from tests.conftest import free_port
    from tests.service_fixtures import Collector, client_bus, router_bus, service_config

    port = free_port()
    router = open_session(router_bus(port))
    client = open_session(client_bus(port))
    svc = IntentService(service_config(port, model_path.parent))
    stop = asyncio.Event()
    task = asyncio.create_task(svc.run(stop))
    decisions = Collector(client, "intentd/s1/decision", asyncio.get_running_loop())
    pub = None
    try:
        await asyncio.wait_for(svc.ready.wait(), 10)
        await asyncio.sleep(0.3)
        pub = StreamPublisher(client, "intentd", make_stream_info("s1", list(load_model(model_path).channels), FS))
        await asyncio.sleep(0.2)
        n = 0
        for a in range(0, len(data), chunk):
            pub.publish(data[a : a + chunk].astype(np.float32), 1_765_590_000.0 + a / FS)
            n += 1
            await asyncio.sleep(chunk / FS / 16)
        for _ in range(400):
            if svc.streams["s1"].session.chunks >= n and not svc.streams["s1"].pending:
                break
            await asyncio.sleep(0.05)
        await decisions.wait_for(n)
        status = decode_json(json.dumps(svc.streams["s1"].session.status(0.0).model_dump()).encode(), Status)
        return list(decisions.items), status
    finally:
        if pub is not None:
            pub.close()
        decisions.close()
        stop.set()
        await asyncio.wait_for(task, 10)
        client.close()
        router.close()


@pytest.mark.parametrize("setting", ["artifact", "adaptation"])
def test_a_trained_model_with_a_rest_branch_runs_live_over_zenoh(tmp_path, setting):
    """The model carries ``engine.artifact.enabled`` / ``engine.adaptation.enabled`` true; the
    daemon loads it and answers every chunk with the decision the engine gives offline on the
    same chunks (float32 on the wire), artifact abstentions and their count in the status included."""
    sections = {"artifact": ART} if setting == "artifact" else {"adaptation": ADA}
    model = with_settings(trained_rest_branch_model(), **sections)
    save_model(model, tmp_path / "s1.npz")
    x, _ = rest_events(n_trials=6, seed=11)
    x[4000:4300, 3] += 600 * np.exp(-np.arange(300) / 60)  # an electrode pop after the calibration
    x = x.astype(np.float32)
    decisions, status = asyncio.run(serve(tmp_path / "s1.npz", x))
    offline = StreamEngine(load_model(tmp_path / "s1.npz"), FS, parse_config(
        {"engine": {"decision": {"threshold": 0.55, "queue": 8}}}, {}).engine.decision)
    assert offline.live is not None and len(offline.live.potatoes if setting == "artifact"
                                            else offline.live.recenterings) == 2
    want = []
    for a in range(0, len(x), 16):
        r = offline.process(x[a : a + 16].astype(np.float64))
        want.append((a + int(r.index[-1]), r.decisions[-1].reason, r.decisions[-1].p_right, r.p_rest[-1]))
    got = [(d["seq"], d["reason"], d["p_right"], d["p_rest"]) for d in decisions]
    assert [g[:2] for g in got] == [w[:2] for w in want]
    ok = [(g, w) for g, w in zip(got, want, strict=True) if w[2] is not None]
    assert len(ok) > 100
    np.testing.assert_allclose([g[2] for g, _ in ok], [w[2] for _, w in ok], rtol=0, atol=1e-9)
    np.testing.assert_allclose([g[3] for g, _ in ok], [w[3] for _, w in ok], rtol=0, atol=1e-9)
    assert all(d["model_id"] == model.model_id for d in decisions)
    flagged = offline.counters.abstained.get("artifact", 0)
    assert status.abstained.get("artifact", 0) == flagged
    if setting == "artifact":
        assert flagged > 100 and any(d["reason"] == "artifact" for d in decisions)
    else:
        assert flagged == 0 and all(rc.updates > 50 for rc in offline.live.recenterings)
        # re-centring moved the outputs: the plain engine's differ
        plain = StreamEngine(trained_rest_branch_model(), FS)
        p = np.concatenate([plain.process(x[a : a + 16].astype(np.float64)).proba for a in range(0, len(x), 16)])
        seqs = np.array([g[0] for g, _ in ok])
        assert np.abs(p[seqs, 1] - np.array([g[2] for g, _ in ok])).max() > 0.01
