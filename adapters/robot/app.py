"""``intentd robot``: the MuJoCo KUKA iiwa robot adapter (or an in-process fetch demo).

    intentd robot --config config.yaml [--duration 60] [--record run.gif]
    intentd robot --demo-fetch left,right --record fetch.gif
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys

log = logging.getLogger("intentd.robot")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="config.yaml (default: built-in defaults)")
    parser.add_argument(
        "--record", metavar="FILE", help="record the run offscreen: .gif, .mp4 (needs imageio-ffmpeg), or a folder of PNGs"
    )
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: run until Ctrl-C)")
    parser.add_argument(
        "--demo-fetch",
        metavar="SIDES",
        help="no bus: fetch these sides in simulated time, e.g. left,right (a scripted daemon decides)",
    )
    parser.add_argument("--summary", metavar="FILE", help="also write the fetch summary JSON to FILE")
    parser.add_argument("--write-scene", metavar="FILE", help="write the built-in MJCF scene to FILE and exit")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def _sides(text: str) -> list[str]:
    sides = [s.strip().lower() for s in text.split(",") if s.strip()]
    bad = [s for s in sides if s not in ("left", "right")]
    if not sides or bad:
        raise ValueError(f"--demo-fetch takes left/right separated by commas, got {text!r}")
    return sides


def run(args: argparse.Namespace) -> int:
    if args.record and not os.environ.get("DISPLAY"):
        # Headless: software GL unless the user chose (e.g. MUJOCO_GL=egl). Must happen before
        # mujoco's GL module is first imported, hence here and only when recording.
        os.environ.setdefault("MUJOCO_GL", "osmesa")
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    from daemon.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"intentd robot: {exc}", file=sys.stderr)
        return 2
    if args.write_scene:
        from adapters.robot.scene import write_scene

        print(write_scene(config.robot, args.write_scene))
        return 0
    if args.demo_fetch:
        try:
            sides = _sides(args.demo_fetch)
        except ValueError as exc:
            print(f"intentd robot: {exc}", file=sys.stderr)
            return 2
        summary = _demo(config, sides, args.record)
    else:
        summary = _live(config, args.duration, args.record)
    text = json.dumps(summary, indent=2, default=float)
    print(text)
    if args.summary:
        with open(args.summary, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    if args.demo_fetch:
        return 0 if all(f["outcome"] == "delivered" for f in summary["fetches"]) else 1
    return 0


def _demo(config, sides: list[str], record: str | None) -> dict:
    from adapters.robot.demo import run_fetches
    from adapters.robot.render import FrameRecorder
    from adapters.robot.sim import RobotSim

    rc = config.robot
    sim = RobotSim(rc, prefix=config.bus.prefix)
    recorder = FrameRecorder.from_config(sim.model, rc) if record else None
    summary = run_fetches(sim, sides, every=(lambda s: recorder.capture(s.data)) if recorder else None)
    if recorder is not None:
        log.info("rendering %d frames to %s", len(recorder.snapshots), record)
        recorder.save(record)
        summary["recording"] = str(record)
    return summary


def _live(config, duration: float | None, record: str | None) -> dict:
    import asyncio
    import signal

    from adapters.robot.adapter import RobotAdapter
    from daemon.bus import open_session

    async def main() -> dict:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        session = open_session(config.bus)
        try:
            adapter = RobotAdapter(config, session, recorder=bool(record))
            summary = await adapter.run(stop, duration)
        finally:
            session.close()
        if record and adapter.recorder is not None:
            adapter.recorder.save(record)
            summary["recording"] = str(record)
        return summary

    return asyncio.run(main())
