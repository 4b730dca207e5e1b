"""Accuracy benchmark: intentd's searched pipeline vs baselines on EEGMMIDB executed runs.

Per subject (1-4): train on runs 3 + 7, test on run 11. intentd is trained with
:func:`daemon.offline.training.train_subject` (the grid search included, timed; ``--select pipelines``:
:func:`daemon.offline.training.train_selected`, pipeline selection by nested block CV) and evaluated by
streaming run 11 chunk by chunk through the daemon's StreamSession. Baselines are fitted on
covariances of the same runs computed by the engine's batch path (8-30 Hz, no derivative, 2 s
windows, all 64 channels, every 8th window) and labelled on the cue span:

- TS+SVM with the MOABB grid (C in 0.5, 1, 1.5; kernel linear or rbf; grouped 3-fold CV),
- CSP+LDA (pyriemann CSP, 6 filters, log-variance, LDA),
- MDM (pyriemann).

Every method is scored on run 11 on the cue span (windows whose newest sample is between the
cue and the end of the task); intentd also reports its own span (the labelling it chose) and
decision-level accuracy, and the outcome metrics (:mod:`daemon.offline.outcomes`) of its
directives in both modes (``outcomes_self_paced``, ``outcomes_cued``); ``--no-rest`` trains
today's binary model (study policy) instead of the two-stage model with a rest stage. As
``intentd train``, the grid search's model may pool a cross-subject prior (the other subjects'
runs 3 + 7 under ``--data-path``, :mod:`daemon.offline.prior`) when leave-one-run-out CV
inside runs 3 + 7 chooses it; ``--no-prior`` trains without.
Prints one JSON object per subject, then the means.

Usage: ``python benchmarks/accuracy.py [--data-path ../shared/data] [--subjects 1,2,3,4] [--select pipelines]``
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
from daemon.offline.baselines import evaluate_baselines
from daemon.offline.evaluation import labelled_span, score, stream_run
from daemon.offline.outcomes import OutcomeMode, recording_outcomes
from daemon.offline.prior import eegmmidb_sources
from daemon.offline.training import train_selected, train_subject

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


OUTCOME_KEYS = ("directive_accuracy", "directive_wrong_rate", "directive_none_rate", "directive_latency_s_median",
                "false_directives_per_min", "itr_bits_per_min")


def one_subject(subject: int, data: Path, rest: bool = True, select: str = "grid", prior: bool = True) -> dict:
    train = load_eegmmidb(subject, [3, 7], data)
    test = load_eegmmidb(subject, [11], data)[0]
    engine = parse_config({}, {}).engine
    prov = {"dataset": "eegmmidb", "subject": subject, "runs": "3,7"}
    if select == "pipelines":
        st = train_selected(train, engine, provenance=prov)
    else:
        # As `intentd train`: the other subjects' runs 3 + 7 under the data path are the prior candidates.
        sources = eegmmidb_sources(data, [3, 7], exclude=subject) if prior else None
        st = train_subject(train, engine, provenance=prov, rest=rest, prior_sources=sources)
    model = st.result.model
    run = stream_run(model, test, chunk=16)
    cued = model.engine.decision.model_copy(update={"mode": "cued"})
    outcomes = {
        "self_paced": recording_outcomes(run.events(), test, OutcomeMode.SELF_PACED),
        "cued": recording_outcomes(stream_run(model, test, 16, cued).events(), test, OutcomeMode.CUED),
    }
    own = score(run.study, test, labelled_span(model))
    cue = score(run.study, test, (0.0, 0.0))
    if select == "pipelines":
        sel = model.provenance["selection"]
        best = {"pipeline": sel["chosen"], "C": sel["C"],
                "cv_accuracy": {r["name"]: r["cv_accuracy"] for r in sel["candidates"]}}
    else:
        best = st.search.table()[0]
    return {
        "subject": subject,
        "intentd": {
            "sample_accuracy_cue_span": cue["sample_accuracy"],
            "decision_accuracy_cue_span": cue["decision_accuracy"],
            "sample_accuracy": own["sample_accuracy"],
            "decision_accuracy": own["decision_accuracy"],
            "span_s": own["span_s"],
            "n_trials": own["n_trials"],
            "time_to_first_correct_s": own["time_to_first_correct_s"],
            "train_seconds": st.seconds,
            "chosen": best,
            "n_support_vectors": int(model.params["support_vectors"].shape[0]) if "support_vectors" in model.params
            else None,
            "prior": {k: model.provenance["prior_cv"][k] for k in ("subjects", "chosen_weight", "C")}
            if "prior_cv" in model.provenance else None,
            "rest_stage": model.provenance.get("decision_search", {}).get("rest_stage"),
            "policy": run.policy.value,
            "decision_levels": model.engine.decision.model_dump(
                include={"tau_s", "reject", "commit", "rest_gate", "dwell_s", "refractory_s", "cue_span_s"}),
            **{f"outcomes_{m}": {k: o[k] for k in OUTCOME_KEYS} for m, o in outcomes.items()},
        },
        "baselines_cue_span": evaluate_baselines(train, [test]),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-path", type=Path, default=DEFAULT_DATA)
    p.add_argument("--subjects", default="1,2,3,4")
    p.add_argument("--no-rest", action="store_true", help="train binary models (no rest stage): today's pipeline")
    p.add_argument("--no-prior", action="store_true",
                   help="no cross-subject prior (by default, as `intentd train`, the other subjects under --data-path)")
    p.add_argument("--select", choices=("grid", "pipelines"), default="grid",
                   help="intentd's training: the SVM grid search (default, `intentd train`'s) or pipeline selection")
    args = p.parse_args(argv)
    rows = []
    with threadpool_limits(1):
        for s in (int(v) for v in args.subjects.split(",")):
            t0 = time.perf_counter()
            row = one_subject(s, args.data_path, rest=not args.no_rest, select=args.select, prior=not args.no_prior)
            row["seconds_total"] = time.perf_counter() - t0
            print(json.dumps(row), flush=True)
            rows.append(row)
    mean = {
        "intentd_sample_accuracy_cue_span": float(np.mean([r["intentd"]["sample_accuracy_cue_span"] for r in rows])),
        "intentd_decision_accuracy_cue_span": float(np.mean([r["intentd"]["decision_accuracy_cue_span"] for r in rows])),
        "intentd_sample_accuracy": float(np.mean([r["intentd"]["sample_accuracy"] for r in rows])),
        "intentd_decision_accuracy": float(np.mean([r["intentd"]["decision_accuracy"] for r in rows])),
        "intentd_train_seconds": float(np.mean([r["intentd"]["train_seconds"] for r in rows])),
        **{f"intentd_{m}_{k}": _mean([r["intentd"][f"outcomes_{m}"][k] for r in rows])
           for m in ("self_paced", "cued") for k in OUTCOME_KEYS},
        **{f"{k}_cue_span": float(np.mean([r["baselines_cue_span"][k] for r in rows]))
           for k in rows[0]["baselines_cue_span"]},
    }
    print(json.dumps({"mean": mean}), flush=True)
    return 0


def _mean(values: list) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


if __name__ == "__main__":
    sys.exit(main())
