"""``intentd router``: a real Zenoh router (router mode) for setups without ``zenohd``."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from daemon.bus import open_session
from daemon.config import ConfigError, load_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", default=None, help="config.yaml (bus.zenoh_config_file for ACL/TLS)")
    p.add_argument("--listen", "-l", action="append", default=None,
                   help="endpoint to listen on (repeatable), default tcp/0.0.0.0:7447")
    p.add_argument("--no-multicast", action="store_true", help="disable multicast scouting")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"intentd: {exc}", file=sys.stderr)
        return 2
    bus = cfg.bus.model_copy(update={
        "mode": "router",
        "listen": args.listen or cfg.bus.listen or ["tcp/0.0.0.0:7447"],
        "multicast_scouting": cfg.bus.multicast_scouting and not args.no_multicast,
    })
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(bus)
    print(f"intentd router {session.info.zid()} listening on {', '.join(bus.listen)}", file=sys.stderr, flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return 0
