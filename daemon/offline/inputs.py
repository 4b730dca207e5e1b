"""Command-line data sources shared by train/evaluate/report: EEGMMIDB, MNE files, recordings."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from daemon.datasets import (
    DatasetError,
    Recording,
    load_eegmmidb,
    load_file,
    load_npz,
)

DEFAULT_DATA_PATH = Path("data")


def add_data_arguments(parser: argparse.ArgumentParser, default_runs: str) -> None:
    """``--dataset``, ``--subject``, ``--runs``, ``--data-path``, ``--file``, ``--mapping``."""
    parser.add_argument("--dataset", choices=["eegmmidb", "file", "recording", "bids"], default="eegmmidb",
                        help="eegmmidb (PhysioNet, MNE layout), file (any MNE-readable file or XDF), "
                             "recording (intentd's own, written by `intentd record`) or bids (EEG-BIDS)")
    parser.add_argument("--subject", default="1", metavar="N|LABEL",
                        help="EEGMMIDB subject 1-109, or the BIDS sub- label with --dataset bids")
    parser.add_argument("--bids-root", metavar="DIR", help="BIDS root for --dataset bids")
    parser.add_argument("--bids-session", metavar="LABEL", help="BIDS ses- label (default: every session)")
    parser.add_argument("--bids-task", metavar="LABEL", help="BIDS task- label (default: every task)")
    parser.add_argument("--runs", default=default_runs, metavar="R,R",
                        help=f"EEGMMIDB runs, comma-separated (default {default_runs})")
    parser.add_argument("--data-path", metavar="DIR", help="directory holding MNE-eegbci-data "
                        "(default: config offline data path or ./data)")
    parser.add_argument("--file", action="append", default=[], metavar="PATH",
                        help="EDF/BDF/FIF/XDF/... file or intentd recording (repeatable)")
    parser.add_argument("--mapping", default='{"T1": "left", "T2": "right", "T0": "rest"}',
                        metavar="JSON", help="annotation (XDF: marker text) -> left/right/rest for "
                                             "--dataset file")
    add_xdf_arguments(parser)
    parser.add_argument("--labels", choices=["cue", "mocap"], default="cue",
                        help="trial spans from cue markers, or from the motion capture of "
                             "intentd recordings (1 s before movement onset to its end)")
    parser.add_argument("--config", metavar="PATH", help="config.yaml (engine section)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def add_xdf_arguments(parser: argparse.ArgumentParser) -> None:
    """``--xdf-stream`` and ``--xdf-resample`` (XDF files only)."""
    parser.add_argument("--xdf-stream", metavar="NAME|TYPE",
                        help="XDF: the EEG stream by name or type (default: the only EEG-type stream)")
    parser.add_argument("--xdf-resample", action="store_true",
                        help="XDF: resample onto the nominal-rate grid from the timestamps instead of "
                             "keeping every sample (irregular-rate streams are always resampled)")


def parse_runs(text: str) -> list[int]:
    try:
        runs = [int(r) for r in text.split(",") if r.strip()]
    except ValueError:
        raise SystemExit(f"--runs must be comma-separated integers, got {text!r}") from None
    if not runs:
        raise SystemExit("--runs is empty")
    return runs


def data_path_of(args: argparse.Namespace) -> Path:
    """The EEGMMIDB root of ``--data-path`` (default :data:`DEFAULT_DATA_PATH`)."""
    return Path(args.data_path) if args.data_path else DEFAULT_DATA_PATH


def load_inputs(args: argparse.Namespace) -> list[Recording]:
    """The recordings named on the command line."""
    if args.dataset == "eegmmidb":
        path = data_path_of(args)
        try:
            subject = int(args.subject)
        except ValueError:
            raise SystemExit(f"--subject must be an EEGMMIDB subject number, got {args.subject!r}") from None
        return load_eegmmidb(subject, parse_runs(args.runs), path)
    if args.dataset == "bids":
        from daemon.offline.bids import load_bids

        if not args.bids_root:
            raise SystemExit("--dataset bids needs --bids-root DIR")
        try:
            return load_bids(args.bids_root, args.subject, session=args.bids_session, task=args.bids_task)
        except DatasetError as exc:
            raise SystemExit(f"intentd: error: {exc}") from None
    if not args.file:
        raise SystemExit(f"--dataset {args.dataset} needs --file PATH")
    if args.dataset == "file":
        mapping = json.loads(args.mapping)
        try:
            return [load_file(p, mapping, xdf_stream=args.xdf_stream, xdf_resample=args.xdf_resample,
                              on_note=lambda note: eprint(f"note: {note}")) for p in args.file]
        except DatasetError as exc:  # a bad file or stream choice: one line, no traceback
            raise SystemExit(f"intentd: error: {exc}") from None
    from daemon.offline.recorder import load_recording, mocap_events

    out = []
    for p in args.file:
        rec = load_npz(p) if str(p).endswith(".npz") else load_recording(p)
        if getattr(args, "labels", "cue") == "mocap":
            rec = Recording(rec.data, rec.sfreq, rec.channels, mocap_events(p, rec), rec.subject, rec.source)
        out.append(rec)
    return out


def describe(recordings: list[Recording]) -> str:
    return "+".join(r.source or "recording" for r in recordings)


def eprint(*parts: object) -> None:
    print(*parts, file=sys.stderr, flush=True)


def progress_bar(label: str) -> Callable[[str, int, int], None]:
    """A tqdm progress callback ``progress(what, done, total)`` on stderr (silent off a TTY or
    with ``--quiet``)."""
    from daemon.progress import reporter

    return reporter(label)
