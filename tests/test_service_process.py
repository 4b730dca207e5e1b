"""The daemon as a real process: SIGTERM during streaming exits 0 within 2 s; SIGHUP reloads."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import yaml

from daemon.bus import open_session
from daemon.core.model import save_model
from daemon.wire import encode_chunk
from tests.conftest import free_port
from tests.service_fixtures import client_bus, router_bus
from tests.tiny_model import CHANNELS, synthetic, tiny_model

DATA = synthetic(seed=4).data


def start_daemon(tmp_path, port):
    cfg = {"bus": client_bus(port).model_dump(), "service": {"model_dir": str(tmp_path), "log_level": "info"}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    return subprocess.Popen([sys.executable, "-m", "daemon", "run", "--config", str(tmp_path / "config.yaml")],
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def wait_line(proc, text, timeout=20.0):
    deadline = time.monotonic() + timeout
    lines = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"{text!r} not seen in daemon output: {''.join(lines)}")


def test_sigterm_during_streaming_and_sighup(tmp_path):
    save_model(tiny_model(), tmp_path / "proc.npz")
    port = free_port()
    router = open_session(router_bus(port))
    client = open_session(client_bus(port))
    got, status = [], []
    sub = client.declare_subscriber("intentd/proc/decision", lambda s: got.append(json.loads(s.payload.to_bytes())))
    status_sub = client.declare_subscriber("intentd/proc/status",
                                           lambda s: status.append(json.loads(s.payload.to_bytes())))
    proc = start_daemon(tmp_path, port)
    try:
        wait_line(proc, "ready")
        time.sleep(0.5)
        desc = {"version": 1, "type": "stream_info", "stream": "proc", "channels": list(CHANNELS),
                "sfreq": 160.0, "dtype": "float32", "desc_id": 1}
        client.put("intentd/proc/info", json.dumps(desc).encode())
        time.sleep(0.2)
        for i in range(0, 960, 32):
            client.put("intentd/proc/eeg", encode_chunk(DATA[i : i + 32], i, i / 160.0, 1))
            time.sleep(0.01)
        time.sleep(0.5)
        assert len(got) == 30
        # SIGHUP with a model file overwritten by random bytes: refused in intentd's words (the
        # log and status last_rejection), the daemon keeps running and deciding.
        (tmp_path / "proc.npz").write_bytes(np.random.default_rng(1).bytes(4096))
        proc.send_signal(signal.SIGHUP)
        logged = wait_line(proc, "new model refused")[-1]
        client.put("intentd/proc/eeg", encode_chunk(DATA[960:992], 960, 6.0, 1))
        time.sleep(0.5)
        assert len(got) == 31 and proc.poll() is None
        deadline = time.monotonic() + 5
        while not (status and status[-1]["last_rejection"]) and time.monotonic() < deadline:
            time.sleep(0.1)
        rejection = status[-1]["last_rejection"]
        clean = "not a model file: not an .npz archive (no zip signature)"
        assert rejection.startswith("model refused on reload: ") and clean in rejection, rejection
        assert clean in logged and "pickle" not in (rejection + logged).lower()
        # SIGHUP with a good model: swapped.
        save_model(tiny_model("logreg"), tmp_path / "proc.npz")
        proc.send_signal(signal.SIGHUP)
        wait_line(proc, "now served by")
        # SIGTERM while chunks keep arriving.
        for i in range(992, 1600, 32):
            client.put("intentd/proc/eeg", encode_chunk(DATA[i : i + 32], i, i / 160.0, 1))
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=5)
        elapsed = time.monotonic() - t0
        assert code == 0 and elapsed < 2.0, (code, elapsed)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
        sub.undeclare()
        status_sub.undeclare()
        client.close()
        router.close()


def test_sd_notify_ready_watchdog_stopping(tmp_path):
    """Under systemd (NOTIFY_SOCKET, WATCHDOG_USEC) the daemon says READY, WATCHDOG, STOPPING."""
    import socket as socketlib

    save_model(tiny_model(), tmp_path / "x.npz")
    port = free_port()
    router = open_session(router_bus(port))
    sock_path = str(tmp_path / "notify.sock")
    sock = socketlib.socket(socketlib.AF_UNIX, socketlib.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(10)
    cfg = {"bus": client_bus(port).model_dump(), "service": {"model_dir": str(tmp_path)}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    env = {**os.environ, "NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": "200000"}
    proc = subprocess.Popen([sys.executable, "-m", "daemon", "run", "--config", str(tmp_path / "config.yaml")],
                            env=env, stderr=subprocess.DEVNULL)
    try:
        seen = []
        while not ("READY=1" in seen and seen.count("WATCHDOG=1") >= 3):
            seen.extend(sock.recv(4096).decode().split("\n"))
        proc.send_signal(signal.SIGTERM)
        while "STOPPING=1" not in seen:
            seen.extend(sock.recv(4096).decode().split("\n"))
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
        router.close()


def test_live_path_loads_no_training_or_robot_library():
    """`intentd run` and its workers score with numpy/scipy arrays only: scikit-learn, pyriemann,
    MNE, matplotlib and MuJoCo stay unloaded (they cost seconds of start-up per process)."""
    probe = ("import sys, daemon.apps.run_app, daemon.service.supervisor, daemon.core.model;"
             "print(','.join(m for m in ('sklearn', 'pyriemann', 'mne', 'matplotlib', 'mujoco') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""
