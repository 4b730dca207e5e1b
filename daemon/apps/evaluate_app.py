"""``intentd evaluate``: stream held-out data through the live path and score it."""

from __future__ import annotations

import argparse
import json
import sys

from threadpoolctl import threadpool_limits

from daemon.config.engine import DecisionConfig
from daemon.core.decision import effective
from daemon.core.model import load_model
from daemon.datasets import concatenate
from daemon.offline.evaluation import labelled_span, score, stream_run
from daemon.offline.inputs import add_data_arguments, describe, eprint, load_inputs, progress_bar
from daemon.offline.outcomes import OutcomeMode, recording_outcomes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_arguments(parser, default_runs="11")
    parser.add_argument("--model", required=True, metavar="MODEL", help="model artifact (.npz)")
    parser.add_argument("--chunk", type=int, default=16, help="samples per chunk (default 16)")
    parser.add_argument("--zenoh", action="store_true",
                        help="also replay through Zenoh to an in-process daemon (real time x --speed)")
    parser.add_argument("--speed", type=float, default=1.0, help="replay pace for --zenoh (1 = real time)")
    parser.add_argument("--span", default=None, metavar="PRE,POST",
                        help="scored span per cue in s (default: the model's training labelling)")
    parser.add_argument("--threshold", type=float, help="decision threshold (default: the model's)")
    parser.add_argument("--queue", type=int, help="decision queue length (default: the model's)")
    parser.add_argument("--mode", choices=[m.value for m in OutcomeMode], default=OutcomeMode.SELF_PACED.value,
                        help="self-paced: directives whenever the policy commits; cued: one per left/right cue "
                             "(the recording's cues drive decision.mode cued)")
    parser.add_argument("--policy", choices=["auto", "evidence", "study"],
                        help="decision policy (default: the model's; auto = evidence with a rest stage)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")


def span_of(args: argparse.Namespace, model) -> tuple[float, float]:
    if args.span:
        pre, post = (float(v) for v in args.span.split(","))
        return pre, post
    return labelled_span(model)


def decision_of(args: argparse.Namespace, model) -> DecisionConfig:
    d = model.engine.decision.model_dump()
    if args.threshold is not None:
        d["threshold"] = args.threshold
    if args.queue is not None:
        d["queue"] = args.queue
    if getattr(args, "policy", None):
        d["policy"] = args.policy
    d["mode"] = "cued" if getattr(args, "mode", "self-paced") == OutcomeMode.CUED else "self_paced"
    return DecisionConfig.model_validate(d)


def run(args: argparse.Namespace) -> int:
    model = load_model(args.model)
    recordings = load_inputs(args)
    rec = concatenate(recordings) if len(recordings) > 1 else recordings[0]
    span, decision = span_of(args, model), decision_of(args, model)
    eprint(f"evaluating {model.model_id[:19]} on {describe(recordings)}, span {span}")
    bar = progress_bar("stream")
    with threadpool_limits(1):
        run = stream_run(model, rec, args.chunk, decision, progress=lambda d, t: bar("full speed", d, t))
    study, published = run.study, run.published
    summary = {
        "model_id": model.model_id, "source": rec.source, "chunk": args.chunk,
        **recording_outcomes(run.events(), rec, args.mode),
        "policy": run.policy.value,
        **score(study, rec, span),
        "cue_span": {k: v for k, v in score(study, rec, (0.0, 0.0)).items()
                     if k in ("sample_accuracy", "decision_accuracy")},
        "published": score(published, rec, span),
        "decision_stage": effective(decision, model.engine.decision).model_dump(),  # the levels in use
    }
    if args.zenoh:
        from daemon.apps.zenoh_eval import stream_zenoh

        eprint(f"replaying through Zenoh at {args.speed:g} x real time")
        import daemon.progress as progress

        with progress.bar("zenoh", rec.n_samples, unit="sample") as zbar:
            trace = stream_zenoh(args.model, rec, chunk=args.chunk, speed=args.speed, decision=decision,
                                 progress=zbar.update)
        summary["zenoh"] = score(trace, rec, span)
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"sample accuracy {summary['sample_accuracy']:.3f}  decision accuracy "
              f"{summary['decision_accuracy']:.3f}  trials {summary['n_trials']}  "
              f"predictions {summary['n_predictions']}")
        print(f"{summary['mode']} ({summary['policy']} policy): directive accuracy "
              f"{summary['directive_accuracy']:.3f}  wrong {summary['directive_wrong_rate']:.3f}  none "
              f"{summary['directive_none_rate']:.3f}  false directives/min {summary['false_directives_per_min']:.2f}  "
              f"ITR {summary['itr_bits_per_min']:.2f} bits/min")
        if args.zenoh:
            z = summary["zenoh"]
            print(f"zenoh: sample accuracy {z['sample_accuracy']:.3f} (published at full speed "
                  f"{summary['published']['sample_accuracy']:.3f})")
    return 0
