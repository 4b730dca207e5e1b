"""Helpers of the hardening tests: a real router *process* and real-time EEG publishing."""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def start_router(port: int, config: Path | None = None, listen: str | None = None,
                 stdout: int | None = None) -> subprocess.Popen:
    """``intentd router`` as a child process; returns once it listens. Zenoh's log goes to its
    ``stdout`` (``subprocess.PIPE`` to read it; inherited by default)."""
    cmd = [sys.executable, "-m", "daemon", "router", "--no-multicast",
           "--listen", listen or f"tcp/127.0.0.1:{port}"]
    if config is not None:
        cmd += ["--config", str(config)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=stdout, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    if "listening" not in line:
        proc.kill()
        rest = proc.communicate(timeout=10)[1]
        raise RuntimeError(f"router did not start: {line}{rest}")
    return proc


def stop_router(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stderr is not None:
        proc.stderr.close()


@contextlib.contextmanager
def router_process(port: int, config: Path | None = None, listen: str | None = None) -> Iterator[subprocess.Popen]:
    proc = start_router(port, config, listen)
    try:
        yield proc
    finally:
        stop_router(proc)


async def publish_realtime(pub, data: np.ndarray, chunk: int, sfreq: float, stop: asyncio.Event,
                           t0: float = 1000.0) -> int:
    """Publish ``data`` (looping) in real time, ``chunk`` samples at a time; returns chunks sent.

    Puts made while the router is away are lost (their samples become a gap for the daemon)."""
    sent = 0
    start = time.monotonic()
    i = 0
    while not stop.is_set():
        block = data[i % (len(data) - chunk) : i % (len(data) - chunk) + chunk]
        pub.publish(block, t0 + i / sfreq)
        i += chunk
        sent += 1
        delay = start + i / sfreq - time.monotonic()
        await asyncio.sleep(max(0.0, delay))
    return sent
