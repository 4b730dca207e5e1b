"""``intentd replay``: publish a recording (file or EEGMMIDB runs) as a live stream."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import daemon.progress as progress
from adapters.sources.cli_common import (
    add_common_arguments,
    bus_config,
    guarded,
    open_stream,
    positive_float,
    positive_int,
    stop_on_signals,
)
from adapters.sources.replay import recording_stream_info, replay
from daemon.datasets import (
    EEGMMIDB_MAPPING,
    InvalidRequestError,
    Recording,
    concatenate,
    load_eegmmidb,
    load_file,
    load_npz,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", help="recording: .npz (intentd), .xdf (LabRecorder), or EDF/BDF/FIF/... via MNE")
    parser.add_argument("--dataset", choices=["eegmmidb"], help="replay runs of a dataset instead of a file")
    parser.add_argument("--subject", type=positive_int, help="dataset subject number")
    parser.add_argument("--runs", default="3,7,11", help="comma-separated runs (default 3,7,11)")
    parser.add_argument("--data-path", default="../shared/data", help="dataset root (MNE layout)")
    parser.add_argument(
        "--mapping", default=None,
        help="annotation=label pairs for EDF/BDF/FIF files, marker=label for XDF (default T0=rest,T1=left,T2=right)",
    )
    parser.add_argument("--xdf-stream", metavar="NAME|TYPE",
                        help="XDF: the EEG stream by name or type (default: the only EEG-type stream)")
    parser.add_argument("--xdf-resample", action="store_true",
                        help="XDF: resample onto the nominal-rate grid from the timestamps instead of "
                             "keeping every sample (irregular-rate streams are always resampled)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--speed", type=positive_float, default=1.0, help="pace factor (2 = twice as fast)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--duration", type=positive_float, help="stop after this many seconds of recording")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32", help="sample type on the wire")
    add_common_arguments(parser, stream="replay", chunk=16)


def parse_mapping(text: str) -> dict[str, str]:
    pairs = [p.split("=", 1) for p in text.split(",") if p.strip()]
    if not pairs or any(len(p) != 2 or not p[0].strip() or not p[1].strip() for p in pairs):
        raise InvalidRequestError(f"--mapping must look like T1=left,T2=right, got {text!r}")
    return {k.strip(): v.strip() for k, v in pairs}


def load_recording(args: argparse.Namespace) -> Recording:
    if (args.file is None) == (args.dataset is None):
        raise InvalidRequestError("give either FILE or --dataset eegmmidb --subject N")
    if args.dataset:
        if args.subject is None:
            raise InvalidRequestError("--dataset eegmmidb needs --subject N")
        try:
            runs = [int(r) for r in args.runs.split(",") if r.strip()]
        except ValueError:
            raise InvalidRequestError(f"--runs must be comma-separated integers, got {args.runs!r}") from None
        return concatenate(load_eegmmidb(args.subject, runs, Path(args.data_path)))
    path = Path(args.file)
    if path.suffix == ".npz":
        return load_npz(path)
    mapping = EEGMMIDB_MAPPING if args.mapping is None else parse_mapping(args.mapping)
    return load_file(path, mapping, xdf_stream=args.xdf_stream, xdf_resample=args.xdf_resample,
                     on_note=lambda note: print(f"note: {note}", file=sys.stderr, flush=True))


def run(args: argparse.Namespace) -> int:
    def body() -> int:
        recording = load_recording(args)
        info = recording_stream_info(recording, args.stream, args.dtype)
        stop = stop_on_signals()
        with open_stream(bus_config(args), info) as publisher:
            max_samples = None if args.duration is None else max(1, round(args.duration * info.sfreq))
            total = max_samples if max_samples is not None or args.loop else recording.n_samples
            with progress.bar(f"replay x{args.speed:g}", total, unit="sample") as bar:
                stats = replay(
                    recording, publisher, chunk=args.chunk, speed=args.speed, loop=args.loop,
                    stop=stop, max_samples=max_samples, progress=bar.update,
                )
        print(
            f"replayed {stats.samples} samples in {stats.chunks} chunks, {stats.markers} markers, "
            f"{stats.passes} pass(es); latest chunk {stats.max_late_s * 1e3:.2f} ms after its deadline"
        )
        return 0

    return guarded(body)
