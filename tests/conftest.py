"""Shared fixtures: the real EEG of ../shared/data (skips cleanly when absent), free ports."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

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
        return s.getsockname()[1]
