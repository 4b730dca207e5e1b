"""``intentd calibrate`` against a live synthetic source (3x real time, shorter trials), as processes on a
loopback router: it records the trials, trains, writes <model_dir>/<stream>.npz, and the daemon
that was already running serves it without a restart; directives follow. A corrupt file written
to the same path is refused with its reason and the calibrated model stays in service."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from daemon.bus import open_session
from daemon.config import BusConfig
from daemon.core.model import load_model
from tests.conftest import stop_processes

pytestmark = pytest.mark.serial  # three processes on a paced source, with deadlines

ROOT = Path(__file__).resolve().parents[1]
STREAM = "cal"
SMALL_GRID = ["--channel-sets", "sensorimotor", "--windows", "320", "--bands", "5-15", "--shifts", "0.5",
              "--C", "1", "--gammas", "1", "--folds", "3"]


def start(args: list[str], log: Path) -> subprocess.Popen:
    with open(log, "ab") as out:
        return subprocess.Popen([sys.executable, "-m", "daemon", *args], stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def until(what: str, check, timeout: float, logs=()):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := check():
            return value
        time.sleep(0.1)
    tails = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2000:]}" for p in logs if p.exists())
    raise AssertionError(f"{what}: not within {timeout} s\n{tails}")


def test_calibrate_writes_a_model_the_running_daemon_serves(tmp_path, endpoint):
    models = tmp_path / "models"
    cfg = {"bus": {"mode": "client", "connect": [endpoint], "multicast_scouting": False},
           # A shared 2-core machine while the calibration trains: lag is not stale data here.
           "service": {"model_dir": str(models), "model_poll_s": 0.5, "cue_markers": ["go"], "max_data_age_s": 30.0,
                       "stale_after_s": 5.0},
           "engine": {"decision": {"mode": "cued"}, "features": {"train_stride": 16}}}
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    logs = [tmp_path / f"{n}.log" for n in ("daemon", "source", "calibrate")]
    client = open_session(BusConfig(mode="client", connect=[endpoint], multicast_scouting=False))
    status, directives, progress = [], [], []
    subs = [client.declare_subscriber(f"intentd/{STREAM}/calibration",
                                      lambda s: progress.append(json.loads(s.payload.to_bytes()))),
            client.declare_subscriber(f"intentd/{STREAM}/status", lambda s: status.append(json.loads(s.payload.to_bytes()))),
            client.declare_subscriber(f"intentd/{STREAM}/directive",
                                      lambda s: directives.append(json.loads(s.payload.to_bytes())))]
    procs = [start(["run", "--config", str(path)], logs[0]),
             start(["synth", "--config", str(path), "--stream", STREAM, "--seed", "5", "--go-cues", "--speed", "3",
                    "--rest", "2", "2.5", "--action", "3"],
                   logs[1])]
    try:
        # The daemon serves the stream, without a model yet.
        until("the daemon's status without a model", lambda: status and status[-1]["state"] == "error", 60, logs)
        assert "no model" in status[-1]["error"]
        t0 = time.monotonic()
        cal = subprocess.run([sys.executable, "-m", "daemon", "calibrate", "--config", str(path), "--stream", STREAM,
                              "--cues", "source", "--trials", "12", "--cue-offset", "1.0", "--quiet", *SMALL_GRID],
                             capture_output=True, text=True, timeout=300, cwd=ROOT)
        logs[2].write_text(cal.stderr)
        assert cal.returncode == 0, cal.stderr[-3000:]
        result = json.loads(cal.stdout)
        print(f"calibrate took {time.monotonic() - t0:.1f} s: {result}")
        assert result["trials"] >= 12 and Path(result["model"]) == models / f"{STREAM}.npz"
        assert 0.0 <= result["cv_accuracy"] <= 1.0 and result["settings"]["window"] == 320
        assert result["settings"]["rest_stage"] and 0.0 <= result["expected"]["cued_directive_accuracy"] <= 1.0
        assert "CV accuracy" in cal.stderr
        assert not list(models.glob("*.tmp"))  # written through a temporary file and os.replace
        # Its progress and result went on the bus for the operator's page.
        states = [m["state"] for m in progress]
        assert states[0] == "recording" and "training" in states and states[-1] == "done", states
        assert progress[-1]["model_id"] == result["model_id"] and progress[-1]["cv_accuracy"] == result["cv_accuracy"]
        assert progress[-1]["expected"] == result["expected"]
        assert [m["trials_done"] for m in progress if m["state"] == "recording"][-1] == 12
        model_id = result["model_id"]
        # The running daemon (never restarted) serves it, and directives of it follow.
        until("the daemon serving the calibrated model",
              lambda: status[-1]["model_id"] == model_id and status[-1]["state"] == "running", 10, logs)
        n = len(directives)
        until("a directive of the new model",
              lambda: any(d["model_id"] == model_id for d in directives[n:]), 20, logs)
        assert procs[0].poll() is None
        (tmp_path / "calibrated.npz").write_bytes((models / f"{STREAM}.npz").read_bytes())
        # A corrupt file at the same path: refused with its reason, the calibrated model stays.
        (models / f"{STREAM}.npz").write_bytes(b"PK\x03\x04 half a model")
        until("the refusal on the status",
              lambda: (status[-1]["last_rejection"] or "").startswith("model refused on file change"), 10, logs)
        assert "damaged .npz archive" in status[-1]["last_rejection"] and status[-1]["model_id"] == model_id
        n = len(directives)
        until("directives of the calibrated model after the refusal",
              lambda: any(d["model_id"] == model_id for d in directives[n:]), 20, logs)
        assert "new model refused" in logs[0].read_text()
        # The training is `intentd train`'s: the same command on the recording gives the same model.
        recording = next((models / "calibration").iterdir())
        train = subprocess.run([sys.executable, "-m", "daemon", "train", "--config", str(path), "--dataset", "recording",
                                "--file", str(recording), "--out", str(tmp_path / "train.npz"), "--cue-offset", "1.0",
                                "--quiet", *SMALL_GRID], capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert train.returncode == 0, train.stderr[-3000:]
        ours, theirs = load_model(tmp_path / "calibrated.npz"), load_model(tmp_path / "train.npz")
        assert ours.engine == theirs.engine and ours.channels == theirs.channels
        assert sorted(ours.params) == sorted(theirs.params)
        for k in ours.params:
            np.testing.assert_array_equal(ours.params[k], theirs.params[k])
    finally:
        stop_processes(procs)
        for s in subs:
            s.undeclare()
        client.close()
