"""Progress bars (tqdm): drawn on a terminal's stderr, silent in pipes/CI logs and with --quiet."""

from __future__ import annotations

import fcntl
import io
import os
import select
import struct
import subprocess
import sys
import termios

import pytest

import daemon.progress as progress
from daemon.offline.inputs import progress_bar
from tests.conftest import SHARED_DATA


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def stderr(monkeypatch):
    def use(stream):
        monkeypatch.setattr(sys, "stderr", stream)
        return stream

    yield use
    progress.set_quiet(False)


def drive_search_and_calibration() -> None:
    show = progress_bar("search")  # what train, evaluate and report use
    for k in range(1, 4):
        show(f"window {k}", k, 3)
    progress.step("calibration: training", 0.1)
    progress.step("calibration: training", 1.0)


def test_bars_are_drawn_on_a_terminal(stderr) -> None:
    out = stderr(Terminal())
    drive_search_and_calibration()
    text = out.getvalue()
    assert "search" in text and "3/3" in text and "window 3" in text and "\r" in text
    assert "calibration: training" in text and "100%" in text


def test_bars_are_silent_off_a_terminal_and_with_quiet(stderr) -> None:
    out = stderr(io.StringIO())
    drive_search_and_calibration()
    assert out.getvalue() == ""
    out = stderr(Terminal())
    progress.set_quiet(True)
    drive_search_and_calibration()
    assert out.getvalue() == ""


def read_pty(fd: int, proc: subprocess.Popen) -> str:
    chunks = []
    while True:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                data = os.read(fd, 4096)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    return b"".join(chunks).decode(errors="replace")


@pytest.mark.skipif(not (SHARED_DATA / "xdf" / "minimal.xdf").is_file(), reason="XDF examples absent")
@pytest.mark.parametrize("quiet", [False, True])
def test_replay_draws_its_bar_on_a_tty_only(endpoint: str, quiet: bool) -> None:
    cmd = [sys.executable, "-m", "daemon.apps.cli", "replay", str(SHARED_DATA / "xdf" / "minimal.xdf"),
           "--mapping", "Hello=left", "--speed", "20", "--chunk", "3", "--mode", "client", "--connect", endpoint]
    cmd += ["--quiet"] if quiet else []
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a terminal has a size
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True)
        os.close(slave)
        tty = read_pty(master, proc)
        assert proc.wait(60) == 0, tty
    finally:
        os.close(master)
    assert "replayed 9 samples" in proc.stdout.read()
    proc.stdout.close()
    assert ("replay x20" in tty and "9/9" in tty) is not quiet
    piped = subprocess.run([c for c in cmd if c != "--quiet"], capture_output=True, text=True, timeout=60)
    assert piped.returncode == 0 and "replay x20" not in piped.stderr and "\r" not in piped.stderr
