"""Several worker processes for one daemon (``service.workers > 1``).

The live path is pinned to one BLAS thread, so a daemon scales with processes: the supervisor
starts ``workers`` copies of ``intentd run`` with ids ``<daemon_id>-w<k>``. Each has its own
Zenoh session and liveliness token and joins the same membership as the daemons of other
machines, so the streams are shared among all of them by rendezvous hashing
(docs/scaling.md) with no shard arithmetic here. Signals are forwarded (SIGTERM/SIGINT stop,
SIGHUP reloads); a worker that dies is restarted under the same id and takes back its streams.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from daemon.config import IntentdConfig

log = logging.getLogger("intentd.supervisor")


def worker_env(cfg: IntentdConfig, k: int, environ: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ if environ is None else environ)
    env["INTENTD__SERVICE__WORKERS"] = "1"  # a worker serves; it does not supervise
    base = cfg.service.daemon_id or f"{os.uname().nodename}-{os.getpid()}"
    env["INTENTD__SERVICE__DAEMON_ID"] = f"{base}-w{k}"
    env.pop("NOTIFY_SOCKET", None)  # only the supervisor talks to systemd
    return env


def supervise(cfg: IntentdConfig, config_path: str | None) -> int:
    from daemon.service.systemd import Notifier

    notifier = Notifier()
    stop = threading.Event()
    hup = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGHUP, lambda *_: hup.set())
    cmd = [sys.executable, "-m", "daemon", "run"] + (["--config", str(Path(config_path))] if config_path else [])
    procs: dict[int, subprocess.Popen] = {}

    def start(k: int) -> None:
        procs[k] = subprocess.Popen(cmd, env=worker_env(cfg, k))
        log.info("worker %d started (pid %d)", k, procs[k].pid)

    for k in range(cfg.service.workers):
        start(k)
    notifier.notify("READY=1", f"STATUS={cfg.service.workers} workers")
    try:
        while not stop.is_set():
            if hup.is_set():
                hup.clear()
                for p in procs.values():
                    p.send_signal(signal.SIGHUP)
            for k, p in list(procs.items()):
                if p.poll() is not None and not stop.is_set():
                    log.error("worker %d exited with %s; restarting", k, p.returncode)
                    start(k)
            if notifier.watchdog_interval:
                notifier.notify("WATCHDOG=1")
            stop.wait(min(0.2, notifier.watchdog_interval or 0.2))
    finally:
        notifier.notify("STOPPING=1")
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5
        codes = []
        for p in procs.values():
            try:
                codes.append(p.wait(timeout=max(0.1, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                p.kill()
                codes.append(p.wait())
        notifier.close()
    return 0 if all(c == 0 for c in codes) else 1
