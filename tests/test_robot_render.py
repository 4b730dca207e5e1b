"""Offscreen rendering (real OSMesa) and the one-command demo.

Without libOSMesa the rendering tests skip and say what to install (tests.conftest.osmesa_missing
checks for the library itself); with it, any failure is a failure.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from tests.conftest import osmesa_missing

ROOT = Path(__file__).resolve().parents[1]

RENDER_SCRIPT = r"""
import os, sys
os.environ["MUJOCO_GL"] = "osmesa"
from pathlib import Path
from adapters.robot.demo import make_decision, make_directive
from adapters.robot.render import FrameRecorder
from adapters.robot.sim import RobotSim
from daemon.config import RobotConfig

out = Path(sys.argv[1])
sim = RobotSim(RobotConfig(require_liveliness=False))
rec = FrameRecorder(sim.model, 160, 120, fps=5.0)
sim.handle_decision(make_decision("left", sim.wall_clock(), 1).encode())
sim.handle_directive(make_directive("left", sim.wall_clock(), 1).encode())
for k in range(int(1.0 / sim.dt)):
    if k % 50 == 0:
        sim.handle_decision(make_decision("left", sim.wall_clock(), k).encode())
    sim.tick()
    rec.capture(sim.data)
rec.save(out / "run.gif")
rec.save(out / "frames")
plain = FrameRecorder(sim.model, 160, 120, fps=5.0, antialias=0)
plain.snapshots = rec.snapshots
smooth, jagged = rec.render()[-1].astype(float), plain.render()[-1].astype(float)
print(sim.model.vis.quality.offsamples, abs(smooth - jagged).mean())
unshaded = FrameRecorder.from_config(sim.model, RobotConfig(record_width=160, record_height=120, record_antialias=0,
                                                            record_shadows=False))
unshaded.snapshots = rec.snapshots
print(unshaded.render()[-1].astype(float).mean() - jagged.mean())
print(len(rec.snapshots))
"""


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL" and not k.startswith("INTENTD__")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def test_renders_frames_offscreen(tmp_path):
    if reason := osmesa_missing():
        pytest.skip(reason)
    proc = subprocess.run(
        [sys.executable, "-c", RENDER_SCRIPT, str(tmp_path)],
        capture_output=True, text=True, timeout=300, env=_env(), cwd=ROOT,
    )
    assert proc.returncode == 0, f"rendering with OSMesa failed:\n{proc.stdout}\n{proc.stderr}"
    *_, aa, brighter, count = proc.stdout.strip().splitlines()
    n = int(count)
    assert n == 5
    # Without multisampling only edges change, and the model's own setting (4) is left as it was.
    samples, diff = aa.split()
    assert samples == "4" and 0 < float(diff) < 3
    # robot.record_shadows: false (the demo's setting) leaves the shadowed floor lit.
    assert float(brighter) > 2, brighter
    pngs = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert len(pngs) == n
    frames = [iio.imread(p) for p in pngs]
    assert frames[0].shape == (120, 160, 3)
    assert all(f.std() > 10 for f in frames)  # a scene, not a blank buffer
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5  # the arm moved
    gif = iio.imread(tmp_path / "run.gif", index=None)
    assert gif.shape[0] == n
    # one palette for every frame (render.write_gif): the GIF shows what was rendered
    err = np.abs(gif[..., :3].astype(int) - np.stack(frames).astype(int)).mean()
    assert err < 2, err


def test_demo_cli_without_recording(tmp_path):
    from daemon.apps.cli import main

    summary = tmp_path / "summary.json"
    assert main(["robot", "--demo-fetch", "right", "--summary", str(summary), "--log-level", "warning"]) == 0
    data = json.loads(summary.read_text())
    assert [(f["side"], f["outcome"]) for f in data["fetches"]] == [("right", "delivered")]


def test_demo_cli_refuses_bad_sides(capsys):
    from daemon.apps.cli import main

    assert main(["robot", "--demo-fetch", "up"]) == 2
    assert "left/right" in capsys.readouterr().err


@pytest.mark.slow
def test_one_command_left_right_recording(tmp_path):
    """The README command, at a small frame size to keep CI time down."""
    if reason := osmesa_missing():
        pytest.skip(reason)
    out = tmp_path / "fetch.gif"
    env = _env(
        MUJOCO_GL="osmesa",
        INTENTD__ROBOT__RECORD_WIDTH="160",
        INTENTD__ROBOT__RECORD_HEIGHT="120",
        INTENTD__ROBOT__RECORD_FPS="4",
    )
    proc = subprocess.run(
        [sys.executable, "-m", "daemon.apps.cli", "robot", "--demo-fetch", "left,right", "--record", str(out),
         "--log-level", "warning"],
        capture_output=True, text=True, timeout=600, env=env, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert [(f["side"], f["outcome"]) for f in summary["fetches"]] == [("left", "delivered"), ("right", "delivered")]
    gif = iio.imread(out, index=None)
    assert gif.shape[1:] == (120, 160, 3) and gif.shape[0] > 50
