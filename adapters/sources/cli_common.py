"""What every source subcommand shares: bus options, session, stream publisher, clean stop."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator

import zenoh

from adapters.sources.publisher import SourceError, StreamPublisher
from daemon.bus import open_session
from daemon.config import BusConfig, ConfigError, load_config
from daemon.datasets import DatasetError
from daemon.wire import StreamInfo


def add_common_arguments(parser: argparse.ArgumentParser, *, stream: str, chunk: int) -> None:
    """``--config``, ``--stream``, ``--chunk`` and bus overrides (``--connect``, ``--mode``)."""
    parser.add_argument("--config", metavar="PATH", help="config.yaml (bus section); defaults otherwise")
    parser.add_argument("--stream", default=stream, metavar="NAME", help=f"stream name (default {stream})")
    parser.add_argument(
        "--chunk", type=positive_int, default=chunk, metavar="N", help=f"samples per chunk (default {chunk})"
    )
    parser.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; adds to the config)",
    )
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh mode (overrides the config)")


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def positive_float(text: str) -> float:
    value = float(text)
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def bus_config(args: argparse.Namespace) -> BusConfig:
    """The config file's bus section with the command-line overrides applied."""
    return load_config(args.config).bus.with_overrides(args.connect, args.mode)


@contextlib.contextmanager
def open_stream(bus: BusConfig, info: StreamInfo) -> Iterator[StreamPublisher]:
    """A session and a publisher for ``info``, both closed on exit."""
    session: zenoh.Session = open_session(bus)
    try:
        publisher = StreamPublisher(session, bus.prefix, info)
        try:
            yield publisher
        finally:
            publisher.close()
    finally:
        session.close()


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT/SIGTERM (so sources finish their chunk and close cleanly)."""
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def guarded(body: Callable[[], int]) -> int:
    """Run a command body; expected failures print one clear line and exit with 2."""
    try:
        return body()
    except (SourceError, DatasetError, ConfigError, ValueError) as exc:
        print(f"intentd: error: {exc}", file=sys.stderr)
        return 2
