"""``intentd lsl``: bridge a Lab Streaming Layer EEG outlet (and marker outlet) to Zenoh."""

from __future__ import annotations

import argparse

from adapters.sources.cli_common import (
    add_common_arguments,
    bus_config,
    guarded,
    positive_float,
    stop_on_signals,
)
from adapters.sources.lsl import resolve_stream, run_lsl_bridge
from adapters.sources.replay_app import parse_mapping
from daemon.bus import open_session


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--name", help="LSL stream name of the EEG outlet")
    parser.add_argument("--type", default="EEG", help="LSL stream type when no name is given (default EEG)")
    parser.add_argument("--source-id", help="LSL source_id of the EEG outlet (most specific)")
    parser.add_argument("--markers", metavar="NAME", help="LSL marker stream name to bridge too")
    parser.add_argument("--marker-map", metavar="A=left,B=right", help="rename LSL marker strings")
    parser.add_argument("--subject", default="", help="subject id in the stream description")
    parser.add_argument("--resolve-timeout", type=positive_float, default=10.0, help="seconds to find the streams")
    parser.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    add_common_arguments(parser, stream="lsl", chunk=16)


def run(args: argparse.Namespace) -> int:
    def body() -> int:
        bus = bus_config(args)
        eeg = resolve_stream(name=args.name, type=args.type, source_id=args.source_id, timeout=args.resolve_timeout)
        markers = resolve_stream(name=args.markers, type=None, timeout=args.resolve_timeout) if args.markers else None
        mapping = parse_mapping(args.marker_map) if args.marker_map else None
        stop = stop_on_signals()
        session = open_session(bus)
        try:
            stats = run_lsl_bridge(
                session, bus.prefix, args.stream, eeg, markers, chunk=args.chunk, duration=args.duration,
                stop=stop, marker_map=mapping, subject=args.subject,
            )
        finally:
            session.close()
        print(f"bridged {stats.samples} samples in {stats.chunks} chunks and {stats.markers} markers")
        return 0

    return guarded(body)
