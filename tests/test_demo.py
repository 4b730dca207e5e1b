"""The one-command demo on the embedded default, as a user runs it (a real process)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import osmesa_missing

# A 60 s real-time run of the whole system: alone on the machine (the serial phase).
pytestmark = pytest.mark.serial

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """The README's first command at the default seed, run once for the tests below."""
    tmp_path = tmp_path_factory.mktemp("demo")
    out = tmp_path / "demo"
    # The checkout's own code (not whatever intentd is installed), run from an empty folder.
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa"),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(
        [sys.executable, "-m", "daemon", "demo", "--duration", "60", "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc, out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_demo_acts_on_the_trials_and_never_during_rest(demo_run):
    proc, out, summary = demo_run
    assert summary["decisions"] >= 500  # 10 per second for 60 s, minus start-up
    assert summary["trials"] >= 5 and summary["latency_ms_p50"] is not None
    # No fetch starts during rest; at least half of the trials are acted on; better than chance.
    assert summary["false_fetches"] == 0, summary["fetch_detail"]
    assert summary["fetches"] >= 0.5 * summary["trials"], summary["fetch_detail"]
    assert summary["fetched_correctly"] > 0.5 * summary["fetches"], summary["fetch_detail"]
    outcomes = summary["outcomes"]
    assert outcomes["mode"] == summary["mode"] == "cued" and outcomes["n_trials"] == summary["trials"]
    assert outcomes["false_directives_per_min"] == 0.0  # cued: nothing between cues
    assert summary["directives"] >= summary["fetches"]
    assert summary["daemon_status"]["samples_dropped"] == {}
    assert (out / "probabilities.png").stat().st_size > 10_000
    assert json.loads(proc.stdout)["trials"] == summary["trials"]
    # The operator's page was served while it ran, and the demo said where.
    assert summary["monitor"].startswith("http://127.0.0.1:")
    assert f"the operator's page is at {summary['monitor']}" in proc.stderr
    if os.environ.get("MUJOCO_GL", "osmesa") == "osmesa" and (missing := osmesa_missing()):
        # The demo ran and said why the video is missing; only the GIF goes unchecked.
        assert "libosmesa6" in summary["video_error"] and not (out / "robot.gif").exists()
        pytest.skip(f"robot.gif not checked: {missing}")
    assert "video_error" not in summary, summary.get("video_error")
    assert (out / "robot.gif").stat().st_size > 100_000


@pytest.mark.slow
def test_demo_fetches_bring_the_cued_object_80_percent(demo_run):
    _, _, summary = demo_run
    # Some fetches first: with none, any share of them is "correct".
    assert summary["trials"] >= 5 and summary["fetches"] >= 0.5 * summary["trials"], summary["fetch_detail"]
    assert summary["fetched_correctly"] >= 0.8 * summary["fetches"], summary["fetch_detail"]
