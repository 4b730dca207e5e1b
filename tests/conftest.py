"""Shared fixtures: the real EEG of ../shared/data (skips cleanly when absent), free ports."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from daemon.bus import open_session
from daemon.config import BusConfig

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def eegmmidb_available(subject: int = 1, runs: tuple[int, ...] = (3,)) -> bool:
    base = SHARED_DATA / "MNE-eegbci-data" / "files" / "eegmmidb" / "1.0.0"
    return all((base / f"S{subject:03d}" / f"S{subject:03d}R{r:02d}.edf").is_file() for r in runs)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not eegmmidb_available():
        pytest.skip(f"real EEG not found under {SHARED_DATA}")
    return SHARED_DATA


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def endpoint() -> Iterator[str]:
    """An in-process Zenoh router on a free loopback port (multicast off); its endpoint."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(BusConfig(mode="router", listen=[ep], multicast_scouting=False))
    try:
        yield ep
    finally:
        router.close()
