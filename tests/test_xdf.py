"""XDF in: the XDF project's example files through pyxdf, replay over real Zenoh, the daemon."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from adapters.sources.publisher import StreamPublisher
from adapters.sources.replay import recording_stream_info, replay
from adapters.sources.replay_app import load_recording
from daemon.apps.cli import build_parser
from daemon.bus import open_session
from daemon.core.model import save_model
from daemon.datasets import FormatError, InvalidRequestError, load_file
from daemon.datasets.xdf import list_streams, read_xdf
from daemon.service.channels import ChannelMismatch
from tests.conftest import SHARED_DATA
from tests.service_fixtures import client_bus, running_system
from tests.test_sources_replay import Collector, client, wait_matching
from tests.tiny_model import CHANNELS, tiny_model

XDF = SHARED_DATA / "xdf"
# The tests reading the XDF project's example files skip without them; the irregular-stream test
# writes its own file and always runs.
examples = pytest.mark.skipif(not (XDF / "minimal.xdf").is_file(), reason=f"XDF examples not found under {XDF}")
EMPTY = ("Empty data stream: test stream 0 counter", "Empty marker stream: test stream 0 counter")


def pyxdf_streams(name: str) -> dict[str, dict]:
    import pyxdf

    streams, _ = pyxdf.load_xdf(str(XDF / name))
    return {s["info"]["name"][0]: s for s in streams}


@examples
def test_minimal_has_pyxdf_values_and_its_markers_as_events() -> None:
    mapping = {"Hello": "left", "World": "right"}
    rec = load_file(XDF / "minimal.xdf", mapping)
    ref = pyxdf_streams("minimal.xdf")
    eeg, markers = ref["SendDataC"], ref["SendDataString"]
    np.testing.assert_array_equal(rec.data, np.asarray(eeg["time_series"], dtype=np.float64))
    assert rec.data[0].tolist() == [192.0, 255.0, 238.0] and rec.data[-1].tolist() == [15.0, 25.0, 35.0]
    assert rec.sfreq == 10.0 and rec.channels == ["Ch1", "Ch2", "Ch3"]
    # Each mapped marker lands on the EEG sample nearest its synchronised time; "LSL" markers
    # are not mapped, so every event lasts until the next mapped one.
    t = np.asarray(eeg["time_stamps"])
    expected = [(int(np.argmin(abs(t - tm))), mapping[v[0]])
                for v, tm in zip(markers["time_series"], markers["time_stamps"], strict=True) if v[0] in mapping]
    assert [(e.onset, e.label) for e in rec.events] == expected == [(2, "left"), (3, "right"), (6, "left"), (7, "right")]
    assert [e.duration for e in rec.events] == [1, 3, 1, 2]


@examples
def test_stream_choice_errors_list_the_streams() -> None:
    names = [s.name for s in list_streams(XDF / "empty_streams.xdf")]
    with pytest.raises(InvalidRequestError, match="no numeric stream of type EEG") as exc:
        load_file(XDF / "empty_streams.xdf", {"x": "left"})
    assert all(repr(n) in str(exc.value) for n in names)
    with pytest.raises(InvalidRequestError, match="several numeric streams named or of type 'data'"):
        load_file(XDF / "empty_streams.xdf", {"x": "left"}, xdf_stream="data")
    with pytest.raises(FormatError, match=f"stream {EMPTY[0]!r} has no samples"):
        load_file(XDF / "empty_streams.xdf", {"x": "left"}, xdf_stream=EMPTY[0])
    # The non-empty data stream loads; the empty ones are reported, not fatal.
    got = read_xdf(XDF / "empty_streams.xdf", {"x": "left"}, stream="Data stream: test stream 0 counter")
    assert got.recording.data[:, 0].tolist() == list(range(10)) and got.recording.sfreq == 1.0
    assert any(EMPTY[1] in n and "empty" in n for n in got.notes)
    assert any(EMPTY[0] in n and "skipped" in n for n in got.notes)


@examples
def test_empty_streams_file_is_a_one_line_error_naming_them() -> None:
    proc = subprocess.run([sys.executable, "-m", "daemon.apps.cli", "replay", str(XDF / "empty_streams.xdf")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("intentd: error: empty_streams.xdf:")
    assert all(repr(name) in lines[0] for name in EMPTY)


def replay_args(*extra: str):
    return build_parser("replay").parse_args(["replay", str(XDF / "clock_resets.xdf"), "--xdf-stream", "EEG", *extra])


@examples
def test_clock_resets_replays_every_sample_once_with_monotonic_t0(endpoint: str) -> None:
    rec = load_recording(replay_args())
    ref = pyxdf_streams("clock_resets.xdf")["BioSemi"]
    assert rec.n_samples == 27_815 and rec.sfreq == 100.0 and len(rec.channels) == 8
    src, dst = client(endpoint), client(endpoint)
    try:
        pub = StreamPublisher(src, "intentd", recording_stream_info(rec, "xdf"))
        col = Collector(dst, "xdf")
        try:
            wait_matching(pub)
            stats = replay(rec, pub, chunk=128, speed=2000.0)
            col.wait(stats.samples, timeout=30)
            time.sleep(0.2)  # a duplicate would arrive now
        finally:
            col.close()
            pub.close()
    finally:
        dst.close()
        src.close()
    from daemon.wire import decode_chunk

    chunks = [decode_chunk(p) for _, p in col.chunks]
    assert stats.samples == 27_815
    assert [c.seq for c in chunks] == list(range(0, 27_815, 128))  # in order, none twice, none lost
    t0 = np.array([c.t0 for c in chunks])
    assert np.all(np.diff(t0) >= 0)
    np.testing.assert_allclose(np.diff(t0), 128 / 100.0, rtol=1e-6)  # the 274 s reset gap is not replayed
    np.testing.assert_array_equal(np.concatenate([c.data for c in chunks]),
                                  np.asarray(ref["time_series"], dtype=np.float32))


@examples
def test_cli_replays_clock_resets_in_full(endpoint: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "daemon.apps.cli", "replay", str(XDF / "clock_resets.xdf"), "--xdf-stream", "EEG",
         "--speed", "2000", "--chunk", "100", "--mode", "client", "--connect", endpoint],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "replayed 27815 samples in 279 chunks" in proc.stdout
    assert "segments joined at sample 12876" in proc.stderr  # the clock reset is reported


@examples
def test_daemon_takes_the_xdf_stream_with_the_models_channels_and_refuses_it_without(tmp_path: Path) -> None:
    rec = load_recording(replay_args()).crop(0, 600)  # 6 s at 100 Hz
    save_model(tiny_model("svm", tuple(rec.channels)), tmp_path / "xdfok.npz")
    save_model(tiny_model(), tmp_path / "xdfbad.npz")  # C3, C4, ...: not in the file

    async def main():
        async with running_system(tmp_path) as (svc, _client, port):
            src = open_session(client_bus(port))
            out = {}
            try:
                for stream in ("xdfok", "xdfbad"):
                    with StreamPublisher(src, "intentd", recording_stream_info(rec, stream)) as pub:
                        wait_matching(pub)
                        await asyncio.get_running_loop().run_in_executor(
                            None, lambda p=pub: replay(rec, p, chunk=20, speed=5.0))
                        await asyncio.sleep(0.5)
                        sess = svc.streams[stream].session
                        out[stream] = (sess.status(time.time()), sess)
            finally:
                src.close()
            return out

    out = asyncio.run(main())
    ok, ok_sess = out["xdfok"]
    assert ok.state == "running" and ok_sess.info.sfreq == 100.0
    assert ok.samples_in == 600 and ok.samples_dropped == {} and ok.chunks_rejected == {}
    # 100 Hz in, resampled to the model's 160 Hz: 160 outputs per second of data.
    outputs = ok.predictions + sum(ok.abstained.values())
    assert abs(outputs - 600 * 160 / 100) <= 2 and ok.predictions > 0
    bad, bad_sess = out["xdfbad"]
    assert bad.state == "error" and bad_sess.error == str(ChannelMismatch(list(CHANNELS)))


@pytest.mark.parametrize("command", ["train", "evaluate"])
@examples
def test_train_and_evaluate_read_xdf_with_their_mapping(command: str, capsys) -> None:
    from daemon.offline.inputs import load_inputs

    extra = ["--out", "m.npz"] if command == "train" else ["--model", "m.npz"]
    args = build_parser(command).parse_args(
        [command, "--dataset", "file", "--file", str(XDF / "clock_resets.xdf"), "--xdf-stream", "BioSemi",
         "--mapping", '{"Test": "left", "Blah": "right"}', *extra])
    (rec,) = load_inputs(args)
    assert rec.n_samples == 27_815 and rec.source == "xdf:clock_resets.xdf:BioSemi"
    assert {e.label for e in rec.events} == {"left", "right"} and len(rec.events) == 47
    assert "note: stream 'BioSemi': segments joined at sample 12876" in capsys.readouterr().err


@pytest.mark.slow
@examples
def test_train_then_evaluate_an_xdf_file_from_the_command_line(tmp_path: Path, capsys) -> None:
    from daemon.apps.cli import main

    common = ["--dataset", "file", "--file", str(XDF / "clock_resets.xdf"), "--xdf-stream", "EEG",
              "--mapping", '{"Test": "left", "Blah": "right"}']
    model = tmp_path / "xdf.npz"
    assert main(["train", *common, "--out", str(model), "--windows", "200", "--bands", "5-15", "--C", "1",
                 "--gammas", "1", "--shifts", "0", "--channel-sets", "all", "--folds", "3", "--stride", "64"]) == 0
    capsys.readouterr()
    assert main(["evaluate", *common, "--model", str(model), "--json", "--chunk", "64"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["source"] == "xdf:clock_resets.xdf:BioSemi" and summary["n_trials"] == 47


@pytest.mark.parametrize("resample", [False, True])
@examples
def test_clock_resets_markers_land_on_the_nearest_sample_across_the_reset(resample: bool) -> None:
    mapping = {"Test": "left", "Blah": "right"}
    got = read_xdf(XDF / "clock_resets.xdf", mapping, stream="EEG", resample=resample)
    ref = pyxdf_streams("clock_resets.xdf")
    eeg, markers = ref["BioSemi"], ref["MyMarkerStream"]
    t, x = np.asarray(eeg["time_stamps"]), np.asarray(eeg["time_series"], dtype=np.float64)
    (a0, b0), (a1, b1) = eeg["info"]["segments"]
    rec = got.recording
    if resample:  # each segment on a 100 Hz grid from its first timestamp
        sizes = [int(np.floor((t[b] - t[a]) * 100 + 1e-9)) + 1 for a, b in ((a0, b0), (a1, b1))]
        assert rec.n_samples == sum(sizes) and rec.sfreq == 100.0
        grid = np.concatenate([t[a0] + np.arange(sizes[0]) / 100, t[a1] + np.arange(sizes[1]) / 100])
        np.testing.assert_allclose(rec.data[[0, sizes[0]]], x[[a0, a1]])
        assert any("resampled to" in n for n in got.notes)
    else:
        grid = t
        assert rec.n_samples == len(t) and any("effective rate 92.93 Hz" in n for n in got.notes)
    tm = [float(s) for v, s in zip(markers["time_series"], markers["time_stamps"], strict=True) if v[0] in mapping]
    assert len(rec.events) == len(tm) == 47  # every mapped marker falls inside a segment
    step = np.median(np.diff(grid))
    for ev, when in zip(rec.events, sorted(tm), strict=True):
        assert abs(grid[ev.onset] - when) <= step / 2 + 1e-9
    assert any(ev.onset >= (sizes[0] if resample else a1) for ev in rec.events)  # some after the reset


@examples
def test_train_refuses_a_bad_xdf_file_in_one_line() -> None:
    from daemon.offline.inputs import load_inputs

    args = build_parser("train").parse_args(
        ["train", "--dataset", "file", "--file", str(XDF / "empty_streams.xdf"), "--out", "m.npz"])
    with pytest.raises(SystemExit, match=f"^intentd: error: empty_streams.xdf: .*{EMPTY[1]}") as exc:
        load_inputs(args)
    assert "\n" not in str(exc.value)


def test_an_irregular_stream_is_resampled_with_its_labels_and_units(tmp_path: Path) -> None:
    from tests.xdf_writer import write_xdf

    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 10, 900))  # irregular: no nominal rate, ~90 samples/s
    x = np.column_stack([np.sin(t), np.cos(3 * t)]).astype(np.float32) * np.float32(1e-5)  # volts
    path = write_xdf(tmp_path / "irregular.xdf", [
        {"name": "amp", "type": "EEG", "srate": 0, "fmt": "float32", "t": t, "x": x,
         "channels": [("C3", "volts"), ("C4", "volts")]},
        {"name": "cues", "type": "Markers", "srate": 0, "fmt": "string", "t": [2.0, 5.0], "x": ["go-left", "go-right"]},
    ])
    got = read_xdf(path, {"go-left": "left", "go-right": "right"})
    rec = got.recording
    assert rec.channels == ["C3", "C4"] and rec.sfreq == 90.0  # the effective rate, rounded
    grid = t[0] + np.arange(rec.n_samples) / 90.0
    assert rec.n_samples == int((t[-1] - t[0]) * 90) + 1
    for j in range(2):  # volts -> microvolts, interpolated at the grid
        np.testing.assert_allclose(rec.data[:, j], np.interp(grid, t, x[:, j].astype(np.float64)) * 1e6, rtol=1e-6)
    assert [(e.onset, e.label) for e in rec.events] == [(round((2.0 - t[0]) * 90), "left"),
                                                         (round((5.0 - t[0]) * 90), "right")]
    assert got.notes == (f"stream 'amp': 900 samples resampled to {rec.n_samples} at 90 Hz",)
    assert read_xdf(path, {"go-left": "left"}, sfreq=50.0).recording.sfreq == 50.0
