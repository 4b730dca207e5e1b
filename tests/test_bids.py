"""EEG-BIDS out and back in: an EEGMMIDB excerpt replayed over real Zenoh, recorded, exported with
mne-bids, read back with mne_bids.read_raw_bids."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from adapters.sources.publisher import StreamPublisher
from adapters.sources.replay import recording_stream_info, replay
from daemon.datasets import DataNotFoundError, InvalidRequestError, load_eegmmidb
from daemon.offline.bids import export_bids, load_bids
from daemon.offline.recorder import Recorder, load_recording
from tests.test_sources_replay import client, wait_matching


def record_replay(endpoint: str, rec, out: Path, mocap: np.ndarray | None = None) -> None:
    src, dst = client(endpoint), client(endpoint)
    recorder = Recorder(dst, "intentd", "bids", out)
    try:
        with StreamPublisher(src, "intentd", recording_stream_info(rec, "bids")) as pub:
            wait_matching(pub)
            mc = src.declare_publisher("intentd/bids/mocap") if mocap is not None else None
            stats = replay(rec, pub, chunk=32, speed=40.0, t_start=1_765_590_000.0)
            if mc is not None:
                from daemon.wire import encode_chunk

                for j in range(0, len(mocap), 10):
                    mc.put(encode_chunk(mocap[j : j + 10], j, 1_765_590_000.0 + j / 100.0, 0))
                mc.undeclare()
        deadline = time.monotonic() + 20
        while recorder.samples < stats.samples or recorder.markers < stats.markers:
            assert time.monotonic() < deadline, "the recorder did not get everything"
            time.sleep(0.02)
        time.sleep(0.2)
    finally:
        recorder.close()
        dst.close()
        src.close()


def tsv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f, delimiter="\t"))


@pytest.mark.realdata
def test_recorded_eegmmidb_excerpt_round_trips_through_bids(shared_data: Path, endpoint: str, tmp_path: Path) -> None:
    from mne_bids import BIDSPath, make_report, read_raw_bids

    excerpt = load_eegmmidb(1, [3], shared_data)[0].crop(0, 20 * 160)  # 20 s, 5 cues
    hands = np.zeros((2000, 6))
    hands[:, 0] = np.linspace(0, 0.3, 2000)
    record_replay(endpoint, excerpt, tmp_path / "rec", mocap=hands)
    recorded = load_recording(tmp_path / "rec")
    assert recorded.n_samples == excerpt.n_samples and len(recorded.events) == len(excerpt.events) == 5

    root = tmp_path / "bids"
    out = export_bids(tmp_path / "rec", root, subject="S001", session="01", task="motor", run=3, line_freq=60.0)
    assert out.eeg.suffix == ".vhdr" and out.n_samples == excerpt.n_samples and out.n_events == 5

    # mne-bids reads it back (its checks: entities, sidecars, channels.tsv, events.tsv) ...
    bp = BIDSPath(root=root, subject="S001", session="01", task="motor", run=3, datatype="eeg")
    raw = read_raw_bids(bp, verbose="error")
    assert raw.info["sfreq"] == 160.0 and raw.info["line_freq"] == 60.0
    report = " ".join(make_report(root, verbose="error").split())  # wrapped text: compare words
    assert "1 participants" in report and "sampled at 160.0 Hz with line noise at 60.0 Hz" in report
    # ... the sidecars say what the spec requires ...
    base = root / "sub-S001" / "ses-01" / "eeg" / "sub-S001_ses-01_task-motor_run-3"
    sidecar = json.loads(Path(f"{base}_eeg.json").read_text())
    assert sidecar["SamplingFrequency"] == 160.0 and sidecar["PowerLineFrequency"] == 60.0
    assert sidecar["EEGChannelCount"] == 64 and sidecar["TaskName"] == "motor" and sidecar["Manufacturer"] == "n/a"
    channels = tsv(Path(f"{base}_channels.tsv"))
    assert [c["name"] for c in channels] == recorded.channels and {c["type"] for c in channels} == {"EEG"}
    events = tsv(Path(f"{base}_events.tsv"))
    assert [e["trial_type"] for e in events] == [e.label for e in excerpt.events]
    assert [int(e["sample"]) for e in events] == [e.onset for e in excerpt.events]

    # ... and the samples are the recording's to float32 precision, the events identical.
    (back,) = load_bids(root, "S001", session="01", task="motor")
    assert back.channels == recorded.channels and back.sfreq == recorded.sfreq
    np.testing.assert_allclose(back.data, recorded.data, rtol=2 ** -23, atol=1e-7)
    assert back.events == recorded.events == excerpt.events

    # Motion capture as BIDS motion: header-less TSV, LATENCY column first, channels.tsv, sidecar.
    mdir = root / "sub-S001" / "ses-01" / "motion"
    mbase = mdir / "sub-S001_ses-01_task-motor_run-3_tracksys-intentd"
    assert out.motion == Path(f"{mbase}_motion.tsv")
    table = np.loadtxt(out.motion, delimiter="\t")
    np.testing.assert_allclose(table[:, 1:], hands, atol=1e-7)
    np.testing.assert_allclose(table[:, 0], np.arange(2000) / 100.0, atol=1e-6)
    mch = tsv(Path(f"{mbase}_channels.tsv"))
    assert [c["type"] for c in mch] == ["LATENCY"] + ["POS"] * 6 and mch[1]["name"] == "left_hand_x"
    assert json.loads(Path(f"{mbase}_motion.json").read_text())["SamplingFrequency"] == pytest.approx(100.0, rel=1e-5)

    with pytest.raises(InvalidRequestError, match="exists"):
        export_bids(tmp_path / "rec", root, subject="S001", session="01", task="motor", run=3)
    with pytest.raises(InvalidRequestError, match="invalid BIDS entity"):
        export_bids(tmp_path / "rec", root, subject="S_1", task="motor")
    with pytest.raises(DataNotFoundError, match="no EEG run of sub-S002"):
        load_bids(root, "S002")


def test_record_bids_then_train_on_it_from_the_command_line(endpoint: str, tmp_path: Path, capsys) -> None:
    from tests.tiny_model import lateralised_recording

    rec = lateralised_recording(3, ["C3", "CZ", "C4", "FC3", "FC4", "CP3", "CP4", "PZ"], n_trials=12)
    cli = [sys.executable, "-m", "daemon.apps.cli"]
    bids = ["--bids", str(tmp_path / "bids"), "--subject", "X1", "--task", "lr", "--line-freq", "50"]
    recorder = subprocess.Popen(cli + ["record", "--stream", "bids", "--out", str(tmp_path / "rec"), "--mode", "client",
                                       "--connect", endpoint, *bids], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    try:
        src = client(endpoint)
        try:
            with StreamPublisher(src, "intentd", recording_stream_info(rec, "bids")) as pub:
                wait_matching(pub)
                replay(rec, pub, chunk=32, speed=40.0)
        finally:
            src.close()
        eeg = tmp_path / "rec" / "eeg.f32"
        deadline = time.monotonic() + 20
        while not (eeg.exists() and eeg.stat().st_size == rec.data.size * 4):
            assert time.monotonic() < deadline, "the recorder did not get every sample"
            time.sleep(0.05)
        recorder.send_signal(signal.SIGINT)
        out, err = recorder.communicate(timeout=60)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.communicate()
    assert recorder.returncode == 0, err
    assert "sub-X1_task-lr_eeg.vhdr" in out and f"({rec.n_samples} samples, 12 events)" in out
    from daemon.apps.cli import main

    assert main(["export-bids", str(tmp_path / "rec"), *bids]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists" in err
    model = tmp_path / "m.npz"
    assert main(["train", "--dataset", "bids", "--bids-root", str(tmp_path / "bids"), "--subject", "X1",
                 "--out", str(model), "--windows", "320", "--bands", "5-15", "--C", "1", "--gammas", "1",
                 "--shifts", "0", "--channel-sets", "all", "--folds", "3", "--stride", "16"]) == 0
    assert "training on bids:sub-X1_task-lr_eeg" in capsys.readouterr().err
    assert json.loads(Path(str(model) + ".report.json").read_text())["n_windows"] > 0
