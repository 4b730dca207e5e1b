"""Directives over real Zenoh: the daemon publishes each engine commit once, and in cued mode
exactly one directive per cue marker and nothing else (loopback router, real sessions)."""

from __future__ import annotations

import asyncio
import dataclasses
import json

import numpy as np

from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.bus import open_session
from daemon.config import parse_config
from daemon.core.engine import StreamEngine
from daemon.core.model import save_model
from daemon.service.daemon import IntentService
from daemon.wire import Directive, Status, decode_json
from tests.conftest import free_port
from tests.service_fixtures import Collector, client_bus, router_bus
from tests.tiny_model import CHANNELS, synthetic, tiny_model

FS = 160.0
CHUNK = 16
T0 = 1_765_590_000.0  # source clock of the first sample (chunks and markers share it)


def _config(port: int, model_dir, decision: dict, **service):
    return parse_config({
        "bus": client_bus(port).model_dump(),
        "service": {"model_dir": str(model_dir), "max_data_age_s": 3600.0, **service},
        "engine": {"decision": decision},
    }, {})


async def _stream(tmp_path, decision: dict, data, markers, **service):
    """Run a daemon, publish ``data`` (8x real time) with ``markers`` [(sample, label)] after the
    chunk holding their sample, as the sources do; return directives, decisions, status."""
    save_model(tiny_model(), tmp_path / "s1.npz")
    port = free_port()
    router = open_session(router_bus(port))
    client = open_session(client_bus(port))
    svc = IntentService(_config(port, tmp_path, decision, **service))
    stop = asyncio.Event()
    task = asyncio.create_task(svc.run(stop))
    loop = asyncio.get_running_loop()
    directives = Collector(client, "intentd/s1/directive", loop)
    decisions = Collector(client, "intentd/s1/decision", loop)
    statuses = Collector(client, "intentd/s1/status", loop)
    pub = None
    try:
        await asyncio.wait_for(svc.ready.wait(), 10)
        await asyncio.sleep(0.3)
        pub = StreamPublisher(client, "intentd", make_stream_info("s1", list(CHANNELS), FS))
        await asyncio.sleep(0.2)
        pending = sorted(markers)
        for a in range(0, len(data), CHUNK):
            pub.publish(data[a : a + CHUNK].astype(np.float32), T0 + a / FS)
            while pending and pending[0][0] < a + CHUNK:
                s, label = pending.pop(0)
                pub.marker(label, T0 + s / FS, s)
            await asyncio.sleep(CHUNK / FS / 8)
        n = len(data) // CHUNK + (len(data) % CHUNK > 0)
        for _ in range(200):  # until every chunk was processed
            sess = svc.streams["s1"].session
            if sess.chunks >= n and not svc.streams["s1"].pending:
                break
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.5)  # anything still in flight arrives
        status = decode_json(json.dumps(svc.streams["s1"].session.status(0.0).model_dump()).encode(), Status)
        return [decode_json(json.dumps(d).encode(), Directive) for d in directives.items], decisions.items, status
    finally:
        if pub is not None:
            pub.close()
        for c in (directives, decisions, statuses):
            c.close()
        stop.set()
        await asyncio.wait_for(task, 10)
        client.close()
        router.close()


def test_cued_mode_one_directive_per_cue_and_nothing_else(tmp_path):
    d = synthetic(n_trials=8, seed=3)
    onsets = [int(np.flatnonzero(d.trials == k)[0]) for k in range(8)]
    cues = [(a, "left" if d.labels[a] == 0 else "right") for a in onsets]
    rests = [(a - 2 * int(FS), "rest") for a in onsets]  # rest markers: no cue
    # 3 s of rest after the last trial, so the last cue's span (0.5-2 s) is complete.
    data = np.concatenate([d.data, d.data[: int(3 * FS)]])
    junk = [(onsets[3] + 5, "Go!"), (onsets[5] + 5, "T0")]  # unknown labels are no cues either
    dirs, decisions, status = asyncio.run(_stream(
        tmp_path, {"mode": "cued", "cue_span_s": (0.5, 2.0)}, data, cues + rests + junk))
    assert [x.cue for x in dirs] == [label for _, label in cues]
    assert [x.t_cue for x in dirs] == [T0 + a / FS for a, _ in cues]
    assert all(x.mode == "cued" and x.stream == "s1" and x.daemon for x in dirs)
    assert len({x.id for x in dirs}) == len(dirs)
    # Issued from the data after the span's end (the first output past it), in time order.
    assert all(0 < x.t_source - (x.t_cue + 2.0) <= CHUNK / FS + 1e-9 for x in dirs)
    assert sum(x.side == x.cue for x in dirs) >= 7  # the tiny model's trials are easy
    assert status.cues == 8 and status.directives == 8 and status.directives_late == 0
    assert len(decisions) > 100  # the decision stream is unchanged by cued mode


def test_cued_mode_with_go_cues_only(tmp_path):
    """``service.cue_markers: [go]``: the left/right instructions are not cues, the go cues are."""
    d = synthetic(n_trials=4, seed=5)
    onsets = [int(np.flatnonzero(d.trials == k)[0]) for k in range(4)]
    side = [(a, "left" if d.labels[a] == 0 else "right") for a in onsets]
    go = [(a + int(FS), "go") for a in onsets]
    data = np.concatenate([d.data, d.data[: int(3 * FS)]])
    dirs, _, status = asyncio.run(_stream(
        tmp_path, {"mode": "cued", "cue_span_s": (0.0, 1.5)}, data, side + go, cue_markers=["go"]))
    assert [x.cue for x in dirs] == ["go"] * 4
    assert [x.t_cue for x in dirs] == [T0 + a / FS for a, _ in go]
    assert status.cues == 4


def test_self_paced_directives_are_the_engines_commits_once_each(tmp_path):
    d = synthetic(n_trials=6, seed=7)
    dirs, _, status = asyncio.run(_stream(tmp_path, {"threshold": 0.55, "queue": 8}, d.data, [(400, "left")]))
    # The same engine, fed the same chunks offline, commits exactly these.
    eng = StreamEngine(tiny_model(), FS, parse_config({"engine": {"decision": {"threshold": 0.55, "queue": 8}}},
                                                      {}).engine.decision)
    want = []
    for a in range(0, len(d.data), CHUNK):
        x = d.data[a : a + CHUNK].astype(np.float32).astype(np.float64)
        r = eng.process(x, t0=T0 + a / FS)
        want += [(str(c.side), a + int(r.index[c.position]), c.evidence) for c in r.directives]
    assert len(want) > 2
    assert [(x.side, x.seq, x.evidence) for x in dirs] == want
    assert all(x.mode == "self_paced" and x.cue is None for x in dirs)
    assert [x.t_source for x in dirs] == [T0 + s / FS for _, s, _ in want]
    assert status.directives == len(want) and status.cues == 0  # markers are no cues self-paced


def _feed(sess, data, start: int, stop: int) -> list:
    """Chunks ``[start, stop)`` of ``data`` into a StreamSession; the directives they produced."""
    from daemon.wire.eeg import EegChunk

    out = []
    for a in range(start, stop, CHUNK):
        chunk = EegChunk(seq=a, t0=T0 + a / FS, desc_id=sess.info.desc_id, data=data[a : a + CHUNK].astype(np.float32))
        res = sess.on_chunk(chunk, received=T0 + a / FS)
        out += list(res.directives) if res is not None else []
    return out


def test_a_reload_inside_a_cues_span_still_answers_it_once():
    """A model hot swap (same DSP, and a DSP change that rebuilds the engine) or a decision
    reload between a cue and the end of its span: the cue is answered once, not lost."""
    from daemon.config.engine import DecisionConfig
    from daemon.service.stream_session import StreamSession
    from daemon.wire import Marker

    d = synthetic(n_trials=4, seed=5)
    data = np.concatenate([d.data, d.data[: int(3 * FS)]])
    onsets = [int(np.flatnonzero(d.trials == k)[0]) for k in range(4)]
    model = tiny_model()
    other_dsp = dataclasses.replace(model, engine=model.engine.model_copy(
        update={"dsp": model.engine.dsp.model_copy(update={"order": model.engine.dsp.order + 1})}))
    cued = DecisionConfig(mode="cued", cue_span_s=(0.5, 2.0))
    reloads = [
        lambda s: s.set_model(tiny_model()),  # same DSP: the signal state is kept
        lambda s: s.set_model(other_dsp),  # another DSP: the engine is rebuilt
        lambda s: s.set_decision(cued.model_copy(update={"cue_span_s": (0.5, 2.5)}), 1),
    ]
    for reload in reloads:
        sess = StreamSession("s1", model, cued, "d1")
        sess.on_info(make_stream_info("s1", list(CHANNELS), FS))
        a = onsets[1]
        dirs = _feed(sess, data, 0, a - a % CHUNK)
        assert sess.on_marker(Marker(label="right", t=T0 + a / FS))
        dirs += _feed(sess, data, a - a % CHUNK, a - a % CHUNK + 4 * CHUNK)  # 0.4 s into the span
        reload(sess)
        dirs += _feed(sess, data, a - a % CHUNK + 4 * CHUNK, len(data) - CHUNK)
        assert [(x.cue, x.t_cue) for x in dirs] == [("right", T0 + a / FS)]
