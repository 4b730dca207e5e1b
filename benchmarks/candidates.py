"""Candidate pipelines under nested contiguous-block CV inside the training runs (EEGMMIDB 3 + 7).

Per subject: every pipeline of the chosen set (``daemon.offline.candidates``) is scored by
nested block CV on runs 3 + 7 only (outer: 4 contiguous blocks of trials; inner: C), next to
the standard pipelines (TS+SVM MOABB grid, CSP+LDA, MDM on 64-channel 8-30 Hz covariances)
under the same outer folds; the one-standard-error rule picks one pipeline. Only then, for
information and never for a choice, each pipeline is fitted on all of runs 3 + 7 (C by block
CV there) and scored on run 11 (cue span, every ``--stride``-th window, live evaluators).

Prints one JSON object per subject, then the means.

    python benchmarks/candidates.py [--data-path ../shared/data] [--subjects 1,2,3,4]
        [--set default|research] [--only NAME,...] [--no-baselines] [--stride 16]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from daemon.config import parse_config
from daemon.datasets import load_eegmmidb
from daemon.offline import candidates as cd
from daemon.offline.baselines import cross_validate_baselines

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

RESEARCH = cd.DEFAULT_PIPELINES + (
    cd.Pipeline("ts_5-15_svm", "sensorimotor", ((5.0, 15.0),), classifier="svm"),
    cd.Pipeline("ts_8-30_logreg_all64", "all", ((8.0, 30.0),)),
    cd.Pipeline("ts_8-30_svm_all64_noderiv", "all", ((8.0, 30.0),), classifier="svm", derivative=False),
    cd.Pipeline("ts_8-30_logreg_all64_noderiv", "all", ((8.0, 30.0),), derivative=False),
)


def one_subject(subject: int, data: Path, pipelines, baselines: bool, stride: int) -> dict:
    base = parse_config({}, {}).engine
    train = load_eegmmidb(subject, [3, 7], data)
    t0 = time.perf_counter()
    scored = [cd.cross_validate(train, p, base, stride=stride) for p in pipelines]
    chosen = cd.choose(scored)
    seconds = time.perf_counter() - t0
    row = {
        "subject": subject,
        "cv": {s.pipeline.name: {"mean": s.mean, "sem": s.sem, "folds": list(s.fold_scores),
                                 "C": list(s.fold_C)} for s in scored},
        "chosen": chosen.pipeline.name,
        "cv_seconds": seconds,
    }
    if baselines:
        b = cross_validate_baselines(train, stride=stride)
        row["baselines_cv"] = {k: {"mean": float(np.mean(v)), "folds": v} for k, v in b.items()}
    test = load_eegmmidb(subject, [11], data)
    row["run11_not_used_for_choice"] = {p.name: cd.held_out_accuracy(train, test, p, base, stride) for p in pipelines}
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-path", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--subjects", default="1,2,3,4")
    ap.add_argument("--set", choices=("default", "research"), default="default")
    ap.add_argument("--no-baselines", action="store_true", help="skip the standard pipelines' CV")
    ap.add_argument("--stride", type=int, default=16)
    ap.add_argument("--only", metavar="NAMES", help="comma-separated pipeline names of the set to run")
    args = ap.parse_args(argv)
    pipelines = cd.DEFAULT_PIPELINES if args.set == "default" else RESEARCH
    if args.only:
        wanted = args.only.split(",")
        unknown = sorted(set(wanted) - {p.name for p in pipelines})
        if unknown:
            ap.error(f"unknown pipelines {unknown}")
        pipelines = tuple(p for p in pipelines if p.name in wanted)
    rows = []
    with threadpool_limits(1):
        for s in (int(v) for v in args.subjects.split(",")):
            row = one_subject(s, args.data_path, pipelines, not args.no_baselines, args.stride)
            print(json.dumps(row), flush=True)
            rows.append(row)
    mean = {
        "cv": {p.name: float(np.mean([r["cv"][p.name]["mean"] for r in rows])) for p in pipelines},
        "run11_not_used_for_choice": {p.name: float(np.mean([r["run11_not_used_for_choice"][p.name] for r in rows]))
                                      for p in pipelines},
        "chosen": [r["chosen"] for r in rows],
    }
    if not args.no_baselines:
        mean["baselines_cv"] = {k: float(np.mean([r["baselines_cv"][k]["mean"] for r in rows]))
                                for k in rows[0]["baselines_cv"]}
    print(json.dumps({"mean": mean}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
