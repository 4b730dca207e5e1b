"""``intentd check-config FILE``: validate without starting."""

from __future__ import annotations

import argparse
import sys

from daemon.config import ConfigError, load_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="config.yaml to validate")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.file)
    except ConfigError as exc:
        print(f"{args.file}: {exc}", file=sys.stderr)
        return 2
    print(f"{args.file}: valid ({len(cfg.model_dump())} sections)")
    return 0
