"""``intentd brainflow``: bridge a BrainFlow board (default: the SYNTHETIC board) to Zenoh."""

from __future__ import annotations

import argparse

from brainflow.board_shim import BoardShim, BrainFlowInputParams, LogLevels

from adapters.sources.brainflow_source import board_id_from_text, run_brainflow_bridge
from adapters.sources.cli_common import (
    add_common_arguments,
    bus_config,
    guarded,
    positive_float,
    stop_on_signals,
)
from adapters.sources.replay_app import parse_mapping
from daemon.bus import open_session


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--board", default="SYNTHETIC_BOARD", help="BrainFlow board name or id (default SYNTHETIC_BOARD)")
    for name, help_text in [
        ("serial-port", "serial port, e.g. /dev/ttyUSB0 (Cyton)"),
        ("ip-address", "IP address (WiFi boards)"),
        ("mac-address", "MAC address (BLE boards)"),
        ("serial-number", "serial number (Muse, ...)"),
        ("file", "file (PLAYBACK_FILE_BOARD)"),
        ("other-info", "board-specific extra information"),
    ]:
        parser.add_argument(f"--{name}", default="", help=help_text)
    parser.add_argument("--ip-port", type=int, default=0, help="IP port (WiFi boards)")
    parser.add_argument("--timeout", type=int, default=0, help="board discovery timeout, s")
    parser.add_argument("--marker-map", default="1=left,2=right,3=rest", help="marker value=label pairs")
    parser.add_argument("--subject", default="", help="subject id in the stream description")
    parser.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    add_common_arguments(parser, stream="brainflow", chunk=16)


def run(args: argparse.Namespace) -> int:
    def body() -> int:
        bus = bus_config(args)
        params = BrainFlowInputParams()
        params.serial_port, params.ip_address = args.serial_port, args.ip_address
        params.mac_address, params.serial_number = args.mac_address, args.serial_number
        params.file, params.other_info = args.file, args.other_info
        params.ip_port, params.timeout = args.ip_port, args.timeout
        board_id = board_id_from_text(args.board)
        BoardShim.set_log_level(int(LogLevels.LEVEL_WARN.value))  # not the connection JSON at info
        stop = stop_on_signals()
        session = open_session(bus)
        try:
            stats = run_brainflow_bridge(
                session, bus.prefix, args.stream, board_id, params, chunk=args.chunk,
                duration=args.duration, stop=stop, marker_map=parse_mapping(args.marker_map),
                subject=args.subject,
            )
        finally:
            session.close()
        print(f"bridged {stats.samples} samples in {stats.chunks} chunks and {stats.markers} markers")
        return 0

    return guarded(body)
