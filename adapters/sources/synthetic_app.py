"""``intentd synth``: publish synthetic EEG with randomised left/right cues (embedded default)."""

from __future__ import annotations

import argparse
import dataclasses

from adapters.sources.cli_common import (
    add_common_arguments,
    bus_config,
    guarded,
    open_stream,
    positive_float,
    stop_on_signals,
)
from adapters.sources.synthetic import (
    CueProtocol,
    SyntheticConfig,
    SyntheticEEG,
    stream_synthetic,
    synthetic_stream_info,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="seed of everything (default 0)")
    parser.add_argument("--sfreq", type=positive_float, default=160.0, help="sampling rate in Hz (default 160)")
    parser.add_argument("--line-freq", type=positive_float, default=50.0, help="mains frequency (50 or 60)")
    parser.add_argument("--erd-depth", type=float, default=SyntheticConfig.erd_depth,
                        help="contralateral mu/beta amplitude drop during movement, 0-1 (difficulty)")
    parser.add_argument("--action", type=positive_float, default=4.0, help="action period after a cue, s")
    parser.add_argument("--rest", type=float, nargs=2, default=(3.5, 5.0), metavar=("MIN", "MAX"),
                        help="rest between action periods, s (uniform)")
    parser.add_argument("--speed", type=positive_float, default=1.0, help="pace factor (2 = twice as fast)")
    parser.add_argument("--duration", type=positive_float, help="stop after this many seconds of EEG")
    parser.add_argument("--go-cues", action="store_true",
                        help="also publish a 'go' marker at each movement onset (for decision.mode cued with "
                             "service.cue_markers [go])")
    parser.add_argument("--flat", action="append", default=[], metavar="CHANNEL",
                        help="send this channel as a constant 0 uV, a lost electrode contact (repeatable)")
    add_common_arguments(parser, stream="synthetic", chunk=16)


def run(args: argparse.Namespace) -> int:
    def body() -> int:
        config = dataclasses.replace(
            SyntheticConfig(), sfreq=args.sfreq, line_freq=args.line_freq, erd_depth=args.erd_depth,
            protocol=CueProtocol(rest_s=tuple(args.rest), action_s=args.action), flat_channels=tuple(args.flat),
        )
        gen = SyntheticEEG(config, seed=args.seed)
        stop = stop_on_signals()
        max_samples = None if args.duration is None else max(1, round(args.duration * gen.sfreq))
        with open_stream(bus_config(args), synthetic_stream_info(gen, args.stream)) as publisher:
            n = stream_synthetic(gen, publisher, chunk=args.chunk, speed=args.speed, stop=stop,
                                 max_samples=max_samples, go_cues=args.go_cues)
        print(f"published {n} synthetic samples ({n / gen.sfreq:.1f} s)")
        return 0

    return guarded(body)
