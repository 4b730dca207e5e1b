"""Offscreen rendering cost per frame, shadows on and off side by side (one process, one thread).

    MUJOCO_GL=osmesa python benchmarks/render.py [--frames 200] [--width 320 --height 240]

Renders the same ``--frames`` snapshots of a fetch (the scene's arm moving) with
``adapters.robot.render.FrameRecorder`` at ``robot.record_antialias`` 0, once with shadows and
once without (``robot.record_shadows``), interleaved in blocks so that load on the machine
hits both alike. Prints JSON: ms per frame for each setting and their ratio, then the seconds
to write the shadowless frames as a GIF with one palette (``render.write_gif``) and with a
palette per frame (imageio's writer; tests/test_robot_render.py bounds the first one's error).
``intentd demo`` renders without multisampling and without shadows.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")  # before mujoco is imported

import imageio.v3 as iio  # noqa: E402
import numpy as np  # noqa: E402

from adapters.robot.demo import make_directive  # noqa: E402
from adapters.robot.render import FrameRecorder, write_gif  # noqa: E402
from adapters.robot.sim import RobotSim  # noqa: E402
from daemon.config import RobotConfig  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--blocks", type=int, default=4, help="interleaved blocks per setting")
    args = parser.parse_args()
    sim = RobotSim(RobotConfig(require_liveliness=False))
    sim.handle_directive(make_directive("left", sim.wall_clock(), 1).encode())
    snapshots = []
    for _ in range(args.frames):
        for _ in range(int(0.05 / sim.dt)):  # 20 frames per simulated second
            sim.tick()
        snapshots.append(sim.data.qpos.copy())
    recorders = {}
    for shadows in (True, False):
        rc = RobotConfig(record_width=args.width, record_height=args.height, record_antialias=0,
                         record_shadows=shadows)
        recorders[shadows] = FrameRecorder.from_config(sim.model, rc)
    times: dict[bool, float] = {True: 0.0, False: 0.0}
    for block in np.array_split(np.arange(len(snapshots)), args.blocks):
        for shadows, rec in recorders.items():
            rec.snapshots = [snapshots[i] for i in block]
            t0 = time.perf_counter()
            rec.render()
            times[shadows] += time.perf_counter() - t0
    on, off = (1e3 * times[s] / len(snapshots) for s in (True, False))
    # Writing the GIF: one palette for all frames (what FrameRecorder.save does) against
    # imageio's writer, which quantizes every frame on its own; same frames, same process.
    recorders[False].snapshots = snapshots
    frames = recorders[False].render()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_gif(Path(tmp) / "one.gif", frames, 10.0)
        t1 = time.perf_counter()
        iio.imwrite(Path(tmp) / "each.gif", np.stack(frames), extension=".gif", duration=100.0, loop=0)
        t2 = time.perf_counter()
    print(json.dumps({
        "frames": len(snapshots), "width": args.width, "height": args.height, "antialias": 0,
        "gl": os.environ["MUJOCO_GL"], "ms_per_frame_shadows": round(on, 2), "ms_per_frame_no_shadows": round(off, 2),
        "ratio": round(on / off, 2), "gif_write_s_one_palette": round(t1 - t0, 2),
        "gif_write_s_palette_per_frame": round(t2 - t1, 2), "workers": 1,
    }))


if __name__ == "__main__":
    main()
