"""``intentd protocol``: publish randomised left/right cues as markers on Zenoh, with a cue the
subject can hear (a beep per side, when a sound device exists) or see (terminal display)."""

from __future__ import annotations

import argparse
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import wave
from pathlib import Path

import numpy as np

from daemon.bus import open_session
from daemon.config import load_config
from daemon.offline.protocol import PRESETS, Cue, schedule
from daemon.wire import Marker
from daemon.wire.keys import markers_key

TONES = {"left": 440.0, "right": 880.0, "rest": 220.0, "go": 660.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stream", default="subject01", help="stream whose markers these are")
    parser.add_argument("--trials", type=int, default=20, help="number of trials (default 20)")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="study",
                        help="study: 5 s rest + 5 s action; robot: 2 s + 2 s")
    parser.add_argument("--rest", type=float, help="rest period in s (overrides the preset)")
    parser.add_argument("--action", type=float, help="action period in s (overrides the preset)")
    parser.add_argument("--jitter", type=float, default=0.0, help="random extra rest up to this many s")
    parser.add_argument("--seed", type=int, help="seed of the order")
    parser.add_argument("--go-after", type=float, default=None, metavar="S",
                        help="also publish a 'go' cue S s after each left/right cue (the move command that "
                             "decision.mode cued answers with service.cue_markers [go])")
    parser.add_argument("--sound", choices=["auto", "on", "off"], default="auto",
                        help="audible cue (auto: when a sound device and aplay exist)")
    parser.add_argument("--config", metavar="PATH", help="config.yaml (bus section)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint")
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh mode")


def sound_available() -> bool:
    return Path("/dev/snd").is_dir() and any(Path("/dev/snd").iterdir()) and shutil.which("aplay") is not None


def write_tone(path: Path, freq: float, seconds: float = 0.2, rate: int = 22050) -> None:
    t = np.arange(int(seconds * rate)) / rate
    samples = (0.3 * np.sin(2 * np.pi * freq * t) * 32767).astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(samples.tobytes())


def show(cue: Cue, k: int, n: int) -> None:
    text = {"left": "<<<<<<  LEFT", "right": "RIGHT  >>>>>>", "rest": "   rest   ", "go": "   GO!   "}[cue.label]
    sys.stdout.write(f"\r\033[2K[{k}/{n}] {text} ({cue.duration:g} s)")
    sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    rest, action = PRESETS[args.preset]
    rest = args.rest if args.rest is not None else rest
    action = args.action if args.action is not None else action
    try:
        cues = schedule(args.trials, rest, action, args.seed, args.jitter, args.go_after)
    except ValueError as exc:
        print(f"intentd protocol: {exc}", file=sys.stderr)
        return 2
    bus = load_config(args.config).bus.with_overrides(args.connect, args.mode)
    sound = args.sound == "on" or (args.sound == "auto" and sound_available())
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(bus)
    players: list[subprocess.Popen] = []
    with tempfile.TemporaryDirectory() as tmp:
        tones = {}
        if sound:
            for label, f in TONES.items():
                tones[label] = Path(tmp, f"{label}.wav")
                write_tone(tones[label], f)
        pub = session.declare_publisher(markers_key(bus.prefix, args.stream))
        try:
            n_actions = sum(c.label in ("left", "right") for c in cues)
            k = 0
            start = time.monotonic()
            for cue in cues:
                if stop.wait(max(0.0, start + cue.at - time.monotonic())):
                    break
                pub.put(Marker(label=cue.label, t=time.time(), duration=cue.duration).encode())
                k += cue.label in ("left", "right")
                show(cue, k, n_actions)
                if sound:
                    players.append(subprocess.Popen(["aplay", "-q", str(tones[cue.label])],
                                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            else:
                stop.wait(max(0.0, start + cues[-1].at + cues[-1].duration - time.monotonic()))
                pub.put(Marker(label="rest", t=time.time(), duration=0.0).encode())
            sys.stdout.write("\n")
        finally:
            pub.undeclare()
            for p in players:
                p.wait(5)
            session.close()
    return 0
