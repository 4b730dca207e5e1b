"""Accuracy benchmark: intentd's training against standard pipelines on EEGMMIDB, per subject.

Every subject under ``--data-path`` with the training and test runs (default: all of them; train
on runs 3 + 7, test on run 11; ``--imagery``: 4 + 8, test 12), ``--jobs`` subjects at a time (one
process each, one BLAS thread). intentd is trained as ``intentd train`` trains by default
(:func:`daemon.offline.training.train_subject`: the grid search, the cross-subject prior from the
other subjects' training runs under ``--data-path``, the rest stage and the decision levels; ``--select
pipelines``: :func:`daemon.offline.training.train_selected`) and evaluated by streaming the test
run chunk by chunk through the daemon's StreamSession. The standard pipelines are fitted on
covariances of the same runs from the engine's batch path (8-30 Hz, no derivative, 2 s windows,
all 64 channels, every 8th window), labelled on the cue span (:mod:`daemon.offline.baselines`):

- TS+SVM with the MOABB grid (C in 0.5, 1, 1.5; kernel linear or rbf; grouped 3-fold CV),
- CSP+LDA (pyriemann CSP, 6 filters, log-variance, LDA),
- MDM (pyriemann).

Every method is scored window-wise on the test run's cue span (windows whose newest sample is
between the cue and the end of the task); intentd also reports its own span (the labelling it
chose), the study's decision accuracy, the CV accuracy of its chosen candidate beside its test
accuracy (``optimism``: how much the selection promised more than it gave) and the outcome
metrics (:mod:`daemon.offline.outcomes`) of its directives in both modes (``outcomes_self_paced``,
``outcomes_cued``). ``--no-rest`` trains the binary model (study policy) instead of the two-stage
model; ``--no-prior`` trains without the cross-subject prior.

Prints one JSON object per subject (in subject order), then ``{"table": ...}`` (one row per
subject: intentd's and each standard pipeline's cue-span sample accuracy, cued and self-paced
directive accuracy) and ``{"mean": ...}``.

Usage: ``python benchmarks/accuracy.py [--data-path ../shared/data] [--subjects all|1,2,3] [--jobs 2] [--imagery]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from daemon.config import parse_config
from daemon.datasets import eegmmidb_subjects, load_eegmmidb
from daemon.offline.baselines import evaluate_baselines
from daemon.offline.evaluation import labelled_span, score, stream_run
from daemon.offline.outcomes import OutcomeMode, recording_outcomes
from daemon.offline.prior import eegmmidb_sources
from daemon.offline.training import train_selected, train_subject

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


OUTCOME_KEYS = ("directive_accuracy", "directive_wrong_rate", "directive_none_rate", "directive_latency_s_median",
                "false_directives_per_min", "itr_bits_per_min")
EXECUTED = ((3, 7), 11)  # training runs, test run: executed movement
IMAGERY = ((4, 8), 12)  # imagined movement


def one_subject(subject: int, data: Path, rest: bool = True, select: str = "grid", prior: bool = True,
                runs: tuple[tuple[int, ...], int] = EXECUTED) -> dict:
    """Train and test one subject (see the module's text); the row this benchmark prints."""
    t0 = time.perf_counter()
    train_runs, test_run = runs
    with threadpool_limits(1):
        train = load_eegmmidb(subject, train_runs, data)
        test = load_eegmmidb(subject, [test_run], data)[0]
        engine = parse_config({}, {}).engine
        prov = {"dataset": "eegmmidb", "subject": subject, "runs": ",".join(map(str, train_runs))}
        if select == "pipelines":
            st = train_selected(train, engine, provenance=prov)
        else:
            # As `intentd train`: the other subjects' training runs under the data path are the prior candidates.
            sources = eegmmidb_sources(data, train_runs, exclude=subject) if prior else None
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
            cv = max(best["cv_accuracy"].values())
        else:
            best = st.search.table()[0]
            cv = best["cv_accuracy"]
        baselines = evaluate_baselines(train, [test])
    return {
        "subject": subject,
        "runs": {"train": list(train_runs), "test": test_run},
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
            # the chosen candidate's CV accuracy (score span: the cue span) against its test accuracy there
            "cv_accuracy": cv,
            "optimism": cv - cue["sample_accuracy"],
            "n_support_vectors": int(model.params["support_vectors"].shape[0]) if "support_vectors" in model.params
            else None,
            "prior": {k: model.provenance["prior_cv"].get(k) for k in ("subjects", "chosen_weight", "C")}
            if "prior_cv" in model.provenance else None,
            "rest_stage": model.provenance.get("decision_search", {}).get("rest_stage"),
            "policy": run.policy.value,
            "decision_levels": model.engine.decision.model_dump(
                include={"tau_s", "reject", "commit", "rest_gate", "dwell_s", "refractory_s", "cue_span_s"}),
            **{f"outcomes_{m}": {k: o[k] for k in OUTCOME_KEYS} for m, o in outcomes.items()},
        },
        "baselines_cue_span": baselines,
        "seconds_total": time.perf_counter() - t0,
    }


def table_row(row: dict) -> dict:
    """The per-subject line of the summary table: cue-span sample accuracies side by side."""
    i = row["intentd"]
    return {"subject": f"S{row['subject']:03d}", "intentd": i["sample_accuracy_cue_span"],
            **row["baselines_cue_span"], "intentd_minus_ts_svm": i["sample_accuracy_cue_span"]
            - row["baselines_cue_span"]["ts_svm_moabb"], "cv_accuracy": i["cv_accuracy"],
            "cued_directive_accuracy": i["outcomes_cued"]["directive_accuracy"],
            "cued_latency_s_median": i["outcomes_cued"]["directive_latency_s_median"],
            "self_paced_directive_accuracy": i["outcomes_self_paced"]["directive_accuracy"],
            "self_paced_wrong_rate": i["outcomes_self_paced"]["directive_wrong_rate"],
            "false_directives_per_min": i["outcomes_self_paced"]["false_directives_per_min"]}


def means(rows: list[dict]) -> dict:
    """Means over the subjects of every figure the rows hold (None where no subject has one)."""
    return {
        "n_subjects": len(rows),
        "intentd_sample_accuracy_cue_span": _mean([r["intentd"]["sample_accuracy_cue_span"] for r in rows]),
        "intentd_decision_accuracy_cue_span": _mean([r["intentd"]["decision_accuracy_cue_span"] for r in rows]),
        "intentd_sample_accuracy": _mean([r["intentd"]["sample_accuracy"] for r in rows]),
        "intentd_decision_accuracy": _mean([r["intentd"]["decision_accuracy"] for r in rows]),
        "intentd_cv_accuracy": _mean([r["intentd"]["cv_accuracy"] for r in rows]),
        "intentd_optimism": _mean([r["intentd"]["optimism"] for r in rows]),
        "intentd_train_seconds": _mean([r["intentd"]["train_seconds"] for r in rows]),
        **{f"intentd_{m}_{k}": _mean([r["intentd"][f"outcomes_{m}"][k] for r in rows])
           for m in ("self_paced", "cued") for k in OUTCOME_KEYS},
        **{f"{k}_cue_span": _mean([r["baselines_cue_span"][k] for r in rows]) for k in rows[0]["baselines_cue_span"]},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-path", type=Path, default=DEFAULT_DATA)
    p.add_argument("--subjects", default="all",
                   help="all (every subject under --data-path with the runs) or subject numbers, e.g. 1,2,3")
    p.add_argument("--jobs", type=int, default=2, help="subjects trained at once, one process each (default 2)")
    p.add_argument("--imagery", action="store_true", help="imagined movement: train on runs 4 + 8, test on 12")
    p.add_argument("--no-rest", action="store_true", help="train binary models (no rest stage, study policy)")
    p.add_argument("--no-prior", action="store_true",
                   help="no cross-subject prior (by default, as `intentd train`, the other subjects under --data-path)")
    p.add_argument("--select", choices=("grid", "pipelines"), default="grid",
                   help="intentd's training: the SVM grid search (default, `intentd train`'s) or pipeline selection")
    args = p.parse_args(argv)
    runs = IMAGERY if args.imagery else EXECUTED
    if args.subjects == "all":
        subjects = eegmmidb_subjects(args.data_path, [*runs[0], runs[1]])
    else:
        subjects = [int(v) for v in args.subjects.split(",")]
    if not subjects:
        print(f"no EEGMMIDB subject with runs {runs} under {args.data_path}", file=sys.stderr)
        return 2
    kw = {"rest": not args.no_rest, "select": args.select, "prior": not args.no_prior, "runs": runs}
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(one_subject, s, args.data_path, **kw) for s in subjects]
        rows = []
        for f in futures:  # in subject order, each as soon as it and those before it are done
            rows.append(f.result())
            print(json.dumps(rows[-1]), flush=True)
    print(json.dumps({"table": [table_row(r) for r in rows]}), flush=True)
    print(json.dumps({"mean": means(rows)}), flush=True)
    return 0


def _mean(values: list) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


if __name__ == "__main__":
    sys.exit(main())
