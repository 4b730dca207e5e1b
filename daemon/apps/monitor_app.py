"""``intentd monitor``: the operator's live page in the browser (read-only client of the bus)."""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys

from pydantic import ValidationError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", default=None, help="config.yaml (bus and monitor sections)")
    p.add_argument("--host", default=None, help="address to listen on (default monitor.host, 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default monitor.port, 8090; 0: any free port)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable; adds to the config)")
    p.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh mode (overrides the config)")


async def serve(cfg) -> int:
    from daemon.bus import open_session
    from daemon.monitor import start_monitor

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    session = open_session(cfg.bus)
    try:
        monitor = await start_monitor(cfg, session)
        try:
            print(f"intentd monitor: {monitor.url}", file=sys.stderr, flush=True)
            await stop.wait()
        finally:
            await monitor.close()
    finally:
        session.close()
    return 0


def run(args: argparse.Namespace) -> int:
    from daemon.config import ConfigError, load_config
    from daemon.config.monitor import MonitorConfig

    try:
        cfg = load_config(args.config)
        overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
        monitor = MonitorConfig.model_validate({**cfg.monitor.model_dump(), **overrides})
        cfg = cfg.model_copy(update={"monitor": monitor, "bus": cfg.bus.with_overrides(args.connect, args.mode)})
    except ConfigError as exc:
        print(f"intentd: {exc}", file=sys.stderr)
        return 2
    except ValidationError as exc:
        print(f"intentd: monitor: {exc.errors()[0]['msg']}", file=sys.stderr)
        return 2
    logging.basicConfig(level=cfg.service.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return asyncio.run(serve(cfg))
    except OSError as exc:  # the port is taken, the address is not ours
        print(f"intentd monitor: cannot listen on {cfg.monitor.host}:{cfg.monitor.port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
