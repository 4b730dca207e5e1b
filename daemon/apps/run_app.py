"""``intentd run``: the daemon."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from daemon.config import ConfigError, load_config
from daemon.service.daemon import IntentService


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "-c", default=None, help="config.yaml (default: built-in defaults)")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"intentd: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=cfg.service.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if cfg.service.workers > 1:  # the supervisor starts its workers with service.workers = 1
        from daemon.service.supervisor import supervise

        return supervise(cfg, args.config)
    return asyncio.run(IntentService(cfg, args.config).run(install_signals=True))
