"""The one-command demo on the embedded default, as a user runs it (a real process)."""

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import osmesa_missing


@pytest.mark.slow
def test_demo_runs_and_is_better_than_chance(tmp_path):
    out = tmp_path / "demo"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    proc = subprocess.run(
        [sys.executable, "-m", "daemon", "demo", "--duration", "30", "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=400, env=env, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["decisions"] >= 250  # 10 per second for 30 s, minus start-up
    assert summary["trials"] >= 3 and summary["sample_accuracy"] > 0.5
    assert summary["latency_ms_p50"] is not None and summary["fetches"] >= 1
    assert summary["daemon_status"]["samples_dropped"] == {}
    assert (out / "probabilities.png").stat().st_size > 10_000
    assert json.loads(proc.stdout)["trials"] == summary["trials"]
    if env["MUJOCO_GL"] == "osmesa" and (missing := osmesa_missing()):
        # The demo ran and said why the video is missing; only the GIF goes unchecked.
        assert "libosmesa6" in summary["video_error"] and not (out / "robot.gif").exists()
        pytest.skip(f"robot.gif not checked: {missing}")
    assert "video_error" not in summary, summary.get("video_error")
    assert (out / "robot.gif").stat().st_size > 100_000
