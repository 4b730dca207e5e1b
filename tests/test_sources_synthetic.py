"""Synthetic EEG: determinism, chunking invariance, physiology, and a classifier that learns it."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from scipy import signal
from threadpoolctl import threadpool_limits

from adapters.sources.publisher import StreamPublisher
from adapters.sources.synthetic import (
    EEGMMIDB_CHANNELS,
    CueProtocol,
    CueSchedule,
    SyntheticConfig,
    SyntheticEEG,
    SyntheticError,
    stream_synthetic,
    synthetic_stream_info,
)
from daemon.bus import open_session
from daemon.config import BusConfig
from daemon.wire import Marker, StreamInfo, decode_chunk, decode_json
from tests.conftest import free_port

FS = 160.0


def band_power(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    f, p = signal.welch(x, fs=FS, nperseg=320, axis=0)
    return p[(f >= lo) & (f <= hi)].mean(0)


def test_same_seed_same_samples_and_any_chunking_gives_the_block() -> None:
    block = SyntheticEEG(seed=7).generate(5000)
    assert block.data.shape == (5000, 64) and block.channels == list(EEGMMIDB_CHANNELS)
    gen = SyntheticEEG(seed=7)
    rng = np.random.default_rng(0)
    parts, n = [], 0
    while n < 5000:
        k = min(int(rng.integers(0, 400)), 5000 - n)
        parts.append(gen.read(k))
        n += k
    np.testing.assert_array_equal(np.concatenate(parts), block.data)
    assert gen.position == 5000
    assert gen.schedule.events(0, 5000) == block.events
    other = SyntheticEEG(seed=8).generate(5000)
    assert not np.allclose(other.data, block.data)
    assert [e.label for e in other.events] != [e.label for e in block.events]


def test_schedule_is_seeded_balanced_and_contiguous() -> None:
    proto = CueProtocol(lead_in_s=2.0, rest_s=(3.5, 5.0), action_s=4.0, balance_block=10)
    a, b = CueSchedule(proto, FS, 3), CueSchedule(proto, FS, 3)
    trials = a.covering(int(FS * 400))
    assert trials == b.covering(int(FS * 400))
    labels = [t.label for t in trials[:40]]
    for i in range(0, 40, 10):
        assert labels[i : i + 10].count("left") == 5
    assert trials[0].cue == 320
    for prev, t in zip(trials, trials[1:], strict=False):
        assert t.rest_onset == prev.end
        assert 3.5 * FS <= t.cue - t.rest_onset <= 5.0 * FS + 1
        assert t.duration == 640
    events = a.events(0, 5000)
    assert [e.label for e in events[:2]] == ["rest", trials[0].label]
    assert events[1].onset == 320 and events[1].duration == 640


def test_go_cues_follow_every_cue_at_movement_onset() -> None:
    gen = SyntheticEEG(seed=2)
    go = round(gen.config.movement_delay_s * gen.sfreq)
    whole = gen.schedule.events(0, 8000, go)
    chunked = [e for a in range(0, 8000, 37) for e in
               [type(e)(e.onset + a, e.duration, e.label) for e in gen.schedule.events(a, a + 37, go)]]
    assert chunked == whole  # any chunking finds each go cue once
    cues = [e for e in whole if e.label in ("left", "right")]
    gos = [e for e in whole if e.label == "go"]
    assert [g.onset for g in gos] == [c.onset + go for c in cues if c.onset + go < 8000] and len(gos) >= 5
    assert [e for e in whole if e.label != "go"] == gen.schedule.events(0, 8000)  # nothing else changes


def test_physiology_lateralised_erd_blinks_line_noise_1_over_f() -> None:
    cfg = SyntheticConfig(blink_rate_hz=0.0)
    rec = SyntheticEEG(cfg, seed=2).generate(int(FS * 400))
    ch = rec.channels
    x = rec.data
    rest = [e for e in rec.events if e.label == "rest" and e.duration >= 480]
    mu = {"C3": {}, "C4": {}}
    for side in ("C3", "C4"):
        c = ch.index(side)
        for label in ("left", "right"):
            segs = [
                x[e.onset + 240 : e.onset + 560, c]
                for e in rec.events
                if e.label == label and e.onset + 560 <= rec.n_samples
            ]
            mu[side][label] = float(np.mean([band_power(s, 9, 13) for s in segs]))
        mu[side]["rest"] = float(np.mean([band_power(x[e.onset : e.onset + 320, c], 9, 13) for e in rest]))
    # Contralateral ERD: a left movement desynchronises C4 more than a right one, and vice versa.
    assert mu["C4"]["left"] < 0.75 * mu["C4"]["right"]
    assert mu["C3"]["right"] < 0.75 * mu["C3"]["left"]
    assert mu["C4"]["left"] < 0.7 * mu["C4"]["rest"]
    # Spectrum: mu peak over the motor strip, line noise at 50 Hz, 1/f background below.
    f, p = signal.welch(x[:, ch.index("C3")], fs=FS, nperseg=640)
    at = lambda hz: p[np.argmin(np.abs(f - hz))]  # noqa: E731
    assert at(11) > 2 * at(15) and at(50) > 5 * at(45)
    assert at(2) > at(6) and at(30) > at(40)
    # Blinks are frontal: with blinks on, Fp1 variance grows far more than Oz's.
    blinky = SyntheticEEG(SyntheticConfig(blink_rate_hz=0.5), seed=2).generate(int(FS * 60)).data
    quiet = x[: int(FS * 60)]
    fp1, oz = ch.index("Fp1"), ch.index("Oz")
    assert np.var(blinky[:, fp1]) > 3 * np.var(quiet[:, fp1])
    assert np.var(blinky[:, oz]) < 1.3 * np.var(quiet[:, oz])
    # Smooth spatial mixing: neighbours correlate more than distant electrodes.
    r = np.corrcoef(x[:, [ch.index("C3"), ch.index("C1"), ch.index("O2")]].T)
    assert r[0, 1] > r[0, 2] + 0.2


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(SyntheticError, match="Nyquist"):
        SyntheticConfig(sfreq=100.0, line_freq=60.0)
    with pytest.raises(SyntheticError, match="10-05 position"):
        SyntheticEEG(SyntheticConfig(channels=("C3", "Nope")))
    with pytest.raises(SyntheticError, match="even"):
        CueProtocol(balance_block=3)
    with pytest.raises(SyntheticError):
        SyntheticConfig(erd_depth=1.5)
    # Other rates and montages work (e.g. 250 Hz, 8 channels, 60 Hz mains).
    gen = SyntheticEEG(SyntheticConfig(sfreq=250.0, channels=("C3", "Cz", "C4", "Fz", "Pz", "O1", "O2", "Fp1"), line_freq=60.0))
    assert gen.read(500).shape == (500, 8)


def test_classifier_learns_it_above_chance_below_perfect() -> None:
    from pyriemann.estimation import Covariances
    from pyriemann.tangentspace import TangentSpace
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline

    rec = SyntheticEEG(seed=1).generate(int(FS * (2 + 120 * 9.0)))
    sos = signal.butter(4, [5, 15], "bandpass", fs=FS, output="sos")
    x = signal.sosfiltfilt(sos, rec.data, axis=0)
    cues = [e for e in rec.events if e.label in ("left", "right") and e.onset + 480 <= rec.n_samples]
    # 2 s windows from movement onset (1 s after the cue).
    X = np.stack([x[e.onset + 160 : e.onset + 480].T for e in cues])
    y = np.array([e.label == "right" for e in cues], dtype=int)
    n_train = len(cues) * 2 // 3
    clf = make_pipeline(Covariances("oas"), TangentSpace(), LogisticRegression(max_iter=1000))
    with threadpool_limits(1):  # BLAS threads fight each other on small matrices
        clf.fit(X[:n_train], y[:n_train])
        accuracy = float((clf.predict(X[n_train:]) == y[n_train:]).mean())
    print(f"synthetic held-out accuracy: {accuracy:.3f} on {len(cues) - n_train} trials")
    assert len(cues) - n_train >= 40
    assert 0.65 <= accuracy <= 0.97



def test_streamed_over_zenoh_equals_the_block_with_cue_markers() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="client", connect=[ep], multicast_scouting=False)
    router = open_session(BusConfig(mode="router", listen=[ep], multicast_scouting=False))
    src, dst = open_session(bus), open_session(bus)
    lock = threading.Lock()
    got: dict[str, list[bytes]] = {"eeg": [], "markers": []}

    def on(sample) -> None:
        with lock:
            got[str(sample.key_expr).rsplit("/", 1)[1]].append(sample.payload.to_bytes())

    sub = dst.declare_subscriber("intentd/syn/*", on)
    try:
        gen = SyntheticEEG(seed=4)
        pub = StreamPublisher(src, "intentd", synthetic_stream_info(gen, "syn"))
        try:
            deadline = time.monotonic() + 10
            while not pub.eeg_publisher.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            n = stream_synthetic(gen, pub, chunk=20, speed=50.0, max_samples=2000, t_start=1000.0)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                with lock:
                    if sum(decode_chunk(p).n_samples for p in got["eeg"]) >= 2000:
                        break
                time.sleep(0.02)
        finally:
            pub.close()
        # A second program started later with the same seed sends exactly the same stream.
        expected = SyntheticEEG(seed=4).generate(2000)
        with lock:
            chunks = [decode_chunk(p) for p in got["eeg"]]
            markers = [decode_json(p, Marker) for p in got["markers"]]
        assert n == 2000 and [c.seq for c in chunks] == list(range(0, 2000, 20))
        np.testing.assert_array_equal(
            np.concatenate([c.data for c in chunks]), expected.data.astype(np.float32)
        )
        assert chunks[3].t0 == 1000.0 + 60 / 160.0
        assert [(m.label, m.seq) for m in markers] == [(e.label, e.onset) for e in expected.events]
        assert all(m.t == 1000.0 + m.seq / 160.0 for m in markers)

        # The CLI streams the same seed; a late joiner gets the description from the queryable.
        proc = subprocess.Popen(
            [sys.executable, "-m", "daemon.apps.cli", "synth", "--seed", "4", "--stream", "cli",
             "--duration", "3", "--mode", "client", "--connect", ep],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        try:
            info = None
            deadline = time.monotonic() + 30
            while info is None and time.monotonic() < deadline and proc.poll() is None:
                replies = [r.ok for r in dst.get("intentd/cli/info", timeout=1.0) if r.ok]
                info = decode_json(replies[0].payload.to_bytes(), StreamInfo) if replies else None
                time.sleep(0.05)
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 0, err
        assert "published 480 synthetic samples" in out
        assert info is not None and info.channels == list(EEGMMIDB_CHANNELS) and info.sfreq == 160.0
    finally:
        sub.undeclare()
        dst.close()
        src.close()
        router.close()
