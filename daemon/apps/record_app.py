"""``intentd record``: write one stream's EEG, markers and mocap from Zenoh to a directory."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from daemon.apps.bids_app import add_bids_arguments, export
from daemon.bus import open_session
from daemon.config import load_config
from daemon.offline.recorder import Recorder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stream", default="subject01", help="stream name (default subject01)")
    parser.add_argument("--out", required=True, metavar="DIR", help="recording directory (appended)")
    parser.add_argument("--duration", type=float, help="stop after this many seconds (default: on SIGINT/SIGTERM)")
    parser.add_argument("--flush", type=float, default=0.25, help="flush interval in s (default 0.25)")
    parser.add_argument("--config", metavar="PATH", help="config.yaml (bus section)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint")
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh mode")
    bids = parser.add_argument_group("EEG-BIDS", "export the recording when it ends (needs --bids, --subject, --task)")
    add_bids_arguments(bids, required=False)


def run(args: argparse.Namespace) -> int:
    if args.bids and not (args.subject and args.task):
        print("intentd record: error: --bids needs --subject and --task", file=sys.stderr)
        return 2
    bus = load_config(args.config).bus.with_overrides(args.connect, args.mode)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(bus)
    try:
        rec = Recorder(session, bus.prefix, args.stream, args.out, args.flush)
        print(f"recording {bus.prefix}/{args.stream} into {args.out}", file=sys.stderr, flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set() and not rec.failed:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            stop.wait(0.2 if left is None else min(0.2, left))
        rec.close()
        print(f"{rec.samples} samples, {rec.markers} markers, {rec.rejected} rejected", file=sys.stderr)
    finally:
        session.close()
    if rec.error:
        print(f"intentd record: error: {rec.error} (the {rec.samples} samples written stay readable)",
              file=sys.stderr)
        return 1
    return export(args, args.out) if args.bids else 0
