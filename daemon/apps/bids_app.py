"""``intentd export-bids``: write a recording directory (``intentd record``) as an EEG-BIDS run."""

from __future__ import annotations

import argparse
import sys

from daemon.datasets import DatasetError


def add_bids_arguments(parser: argparse.ArgumentParser, *, required: bool) -> None:
    """``--bids ROOT --subject S --session N --task T --run R --line-freq HZ --overwrite``."""
    parser.add_argument("--bids", required=required, metavar="ROOT", help="BIDS root to write into")
    parser.add_argument("--subject", required=required, metavar="LABEL", help="BIDS sub- label (letters, digits)")
    parser.add_argument("--session", metavar="LABEL", help="BIDS ses- label")
    parser.add_argument("--task", required=required, metavar="LABEL", help="BIDS task- label")
    parser.add_argument("--run", type=int, metavar="N", help="BIDS run- index")
    parser.add_argument("--line-freq", type=float, default=50.0, metavar="HZ",
                        help="power-line frequency for the sidecar (default 50; 60 in the Americas)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="DIR", help="recording directory written by `intentd record`")
    add_bids_arguments(parser, required=True)


def export(args: argparse.Namespace, recording: str) -> int:
    """Export ``recording`` with the BIDS options of ``args``; one line on stdout, or one error line."""
    from daemon.offline.bids import export_bids

    try:
        out = export_bids(recording, args.bids, subject=args.subject, task=args.task, session=args.session,
                          run=args.run, line_freq=args.line_freq, overwrite=args.overwrite)
    except DatasetError as exc:
        print(f"intentd: error: {exc}", file=sys.stderr)
        return 2
    motion = f", motion {out.motion}" if out.motion else ""
    print(f"wrote {out.eeg} ({out.n_samples} samples, {out.n_events} events){motion}")
    return 0


def run(args: argparse.Namespace) -> int:
    return export(args, args.recording)
