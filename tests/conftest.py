"""Shared fixtures: the real EEG of ../shared/data (skips cleanly when absent), free ports,
and whether offscreen rendering's system library is installed."""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path

import pytest

from daemon.bus import free_port, open_session
from daemon.config import BusConfig

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
ROOT = Path(__file__).resolve().parents[1]
# The subjects and runs of ../shared/data (its README) that the real-data tests read.
EEGMMIDB_SUBJECTS = (1, 2, 3, 4, 7, 8, 11, 12, 16, 17, 20, 22)
EEGMMIDB_RUNS = (3, 4, 7, 8, 11, 12)
XDF_EXAMPLES = ("minimal.xdf", "clock_resets.xdf", "empty_streams.xdf")


def ci_data_missing(environ: Mapping[str, str], data: Path = SHARED_DATA) -> str | None:
    """Why a CI run cannot go ahead, or None. Without the real EEG about fifty tests skip,
    the real-data acceptance among them; on a developer's machine that is allowed (the skips
    name the folder), but a CI run (``CI=true``) that skipped them would pass without checking
    what it claims to, so there it is an error."""
    if environ.get("CI", "").lower() != "true":
        return None
    missing = [f"S{s:03d}" for s in EEGMMIDB_SUBJECTS if not eegmmidb_available(s, EEGMMIDB_RUNS, data)]
    missing += [f"xdf/{name}" for name in XDF_EXAMPLES if not (data / "xdf" / name).is_file()]
    if missing:
        return (f"CI=true but the real EEG is missing under {data} ({', '.join(missing)}): "
                "the real-data tests would skip. Put EEGMMIDB in ../shared/data or unset CI.")
    return None


def pytest_configure(config: pytest.Config) -> None:
    """Refuse a CI run without the real EEG (:func:`ci_data_missing`). Byte-compile the
    project once per session: the suite starts about a hundred intentd processes; where
    PYTHONDONTWRITEBYTECODE is set (as on the CI machine) each of them would compile it from
    source again (0.3 s each). Up-to-date files are skipped."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return
    why = ci_data_missing(os.environ)
    if why is not None:
        raise pytest.UsageError(why)
    if sys.dont_write_bytecode:
        import compileall

        for package in ("daemon", "adapters"):
            compileall.compile_dir(ROOT / package, quiet=1)


def eegmmidb_available(subject: int = 1, runs: tuple[int, ...] = (3,), data: Path = SHARED_DATA) -> bool:
    base = data / "MNE-eegbci-data" / "files" / "eegmmidb" / "1.0.0"
    return all((base / f"S{subject:03d}" / f"S{subject:03d}R{r:02d}.edf").is_file() for r in runs)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not eegmmidb_available():
        pytest.skip(f"real EEG not found under {SHARED_DATA}")
    return SHARED_DATA


def osmesa_missing() -> str | None:
    """Why MuJoCo's software renderer (``MUJOCO_GL=osmesa``) cannot run here, or None.

    Only the absence of the system library counts (found nowhere, or a file the dynamic loader
    refuses): the same lookup PyOpenGL makes. Any other rendering failure is a real crash and
    must fail the test that meets it, not skip it.
    """
    name = ctypes.util.find_library("OSMesa")
    if name is None:
        return "libOSMesa is not installed (apt-get install libosmesa6)"
    try:
        ctypes.CDLL(name)
    except OSError as exc:
        return f"libOSMesa cannot be loaded ({exc}; apt-get install libosmesa6)"
    return None



@pytest.fixture
def endpoint() -> Iterator[str]:
    """An in-process Zenoh router on a free loopback port (multicast off); its endpoint."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(BusConfig(mode="router", listen=[ep], multicast_scouting=False))
    try:
        yield ep
    finally:
        router.close()


def query_replies(session, key: str, timeout: float = 10.0) -> list[bytes]:
    """The replies to a query on ``key``, asked again until some arrive or ``timeout``: a
    queryable declared a moment ago may not have reached the router yet (a get then has no
    reply). The daemon does the same: it re-asks for an unknown stream's description every second."""
    deadline = time.monotonic() + timeout
    while True:
        replies = [r.ok.payload.to_bytes() for r in session.get(key, timeout=1.0) if r.ok is not None]
        if replies:
            return replies
        if time.monotonic() > deadline:
            raise AssertionError(f"no reply to a query on {key!r} within {timeout} s")
        time.sleep(0.05)


def stop_processes(procs: Iterable[subprocess.Popen], timeout: float = 10.0) -> None:
    """SIGTERM every process first (so they shut down side by side), then wait for each; one
    that has not exited after ``timeout`` seconds is killed."""
    procs = list(procs)
    for p in procs:
        p.send_signal(signal.SIGTERM)  # a no-op for a process that has exited
    for p in procs:
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def start_bridge(run: Callable[[], object], ready: threading.Event) -> tuple[threading.Thread, dict]:
    """Run a blocking source bridge in a thread. ``result["stats"]`` is what it returned,
    ``result["error"]`` what it raised; ``ready`` is set on an error too, so a test waiting for
    the bridge sees the error at once instead of timing out."""
    result: dict[str, object] = {}

    def body() -> None:
        try:
            result["stats"] = run()
        except BaseException as exc:  # surfaced by the test
            result["error"] = exc
            ready.set()

    thread = threading.Thread(target=body)
    thread.start()
    return thread, result


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked ``background`` go last: they check commands that run in the background
    while the others run (see :func:`pytest_collection_finish`). Tests marked ``slow`` go first,
    so that with two workers the longest start at once and the short ones fill in around them."""
    items.sort(key=lambda item: (item.get_closest_marker("background") is not None,
                                 item.get_closest_marker("slow") is None))


def pytest_collection_finish(session: pytest.Session) -> None:
    """Start the background commands of the selected ``background`` tests now, so that they
    use the CPU the tests before them leave idle. Not on an xdist worker: each worker collects
    every test, and the test's own fixture starts them there."""
    if session.config.option.collectonly or os.environ.get("PYTEST_XDIST_WORKER"):
        return
    selected: dict = {}
    for item in session.items:
        if item.get_closest_marker("background"):
            selected.setdefault(item.module, []).append(item)
    for module, items in selected.items():
        module.start_in_background(items)
