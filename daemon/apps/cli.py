"""``intentd`` command line: thin. Each subcommand lives in its own module exposing
``add_arguments(parser)`` and ``run(args) -> int``; this file only dispatches."""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("daemon.apps.run_app", "run the daemon: EEG streams in, decisions out (Zenoh)"),
    "router": ("daemon.apps.router_app", "run an in-process Zenoh router (for setups without zenohd)"),
    "check-config": ("daemon.apps.check_config_app", "validate a config.yaml without starting"),
    "train": ("daemon.apps.train_app", "train a per-subject model artifact"),
    "calibrate": ("daemon.apps.calibrate_app", "record cued trials of a live stream, train, and hand the model to the daemon"),
    "evaluate": ("daemon.apps.evaluate_app", "stream held-out data through the live path and score it"),
    "report": ("daemon.apps.report_app", "the study's analyses: tables, plots, HTML/Markdown report"),
    "record": ("daemon.apps.record_app", "record a stream's EEG, markers and mocap from Zenoh"),
    "export-bids": ("daemon.apps.bids_app", "write a recording directory as an EEG-BIDS run (mne-bids)"),
    "protocol": ("daemon.apps.protocol_app", "publish randomised left/right cues as markers"),
    "replay": ("adapters.sources.replay_app", "publish a recording or dataset run as a live stream"),
    "synth": ("adapters.sources.synthetic_app", "publish synthetic EEG with cues (embedded default source)"),
    "lsl": ("adapters.sources.lsl_app", "bridge a Lab Streaming Layer EEG outlet to Zenoh"),
    "brainflow": ("adapters.sources.brainflow_app", "bridge a BrainFlow board to Zenoh"),
    "robot": ("adapters.robot.app", "run the MuJoCo KUKA iiwa robot adapter"),
    "monitor": ("daemon.apps.monitor_app", "the operator's live page in the browser (signal, decoder, service, robot)"),
    "demo": ("daemon.apps.demo_app", "everything in one command on the embedded default"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="intentd", description="Real-time EEG motor-intention service")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or name == only:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # Import only the module of the command given (fast start, no import of MuJoCo for `run`).
    only = next((a for a in argv if a in COMMANDS), None)
    parser = build_parser(only)
    args = parser.parse_args(argv)
    if getattr(args, "quiet", False):
        from daemon.progress import set_quiet

        set_quiet(True)  # every progress bar of this process
    module = importlib.import_module(COMMANDS[args.command][0])
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
