"""Decision accuracy and abstention with and without the potato and re-centring.

    python benchmarks/robustness.py [--data ../shared/data] [--subjects all|1,2,3,4] [--jobs 2]
                                    [--pipeline search|fixed] [--no-prior]

Prints JSON. Per subject, through the live engine (``StreamEngine.process`` in 32-sample
chunks, the daemon's path), for each protocol and each of four settings (``off``, ``potato``,
``recentering``, ``both``):

- ``within``: train executed runs 3+7, test run 11;
- ``shift``: train executed 3+7, test imagined run 12 (``exec_to_imag``), and the reverse,
  train imagined 4+8, test executed run 11 (``imag_to_exec``);
- ``artifacts``: the ``within`` test run with blinks, EMG bursts and electrode pops injected
  at known times (``daemon.offline.inject``; seed = subject).

Decision accuracy is ``intentd evaluate``'s (``daemon.offline.evaluation.trial_verdicts``):
per left/right trial, the majority of the study stage's non-``none`` decisions (threshold,
queue, vote, recorded by the engine's policy whatever the live policy) emitted while the
trial's cue is on (onset to end, a tie going to the last) vs the trial's label; a trial without
any decision counts as wrong, and the fraction of such trials is reported as ``abstain``.
Training (per subject, on the training runs only):

- ``search`` (default): the model ``intentd train`` ships with its default settings,
  ``daemon.offline.training.train_subject`` (grid search over channel set x window x band x
  label shift x C x gamma with trial-block CV, the rest stage and its branch, the decision
  levels, then the final fit), with the cross-subject prior of up to 8 other subjects' same
  runs under ``--data`` as ``intentd train`` weighs it (``--no-prior``: none); the test run is
  cut to the model's channels;
- ``fixed``: one pipeline for every subject, ``fit_model`` on cue labels (cue onset to end)
  with the calibration blocks, default engine configuration, ``train_stride`` 16.

``mean``: over subjects (``shift`` over both directions too), each
``{"off": accuracy, "on": accuracy (both methods), "abstain_on": rate, ...}`` with
``paired_on_vs_off``: trials only one of the two gets right, and the sign-test p-value.
``table``: per subject and protocol, off / on (``shift``: the mean of both directions).
``targets``: the four comparisons the methods are held to (artifacts on >= within on - 0.01;
shift on >= off; no subject's shift lowered by more than 3 points; within on >= off), each
with its figures. ``--artifact-every S`` sets the injection rate (default one every 6 +- 1 s).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SETTINGS = ("off", "potato", "recentering", "both")
CHUNK = 32
RUNS = (3, 4, 7, 8, 11, 12)


def trial_outcomes(labels, rec) -> tuple[list[int], int]:
    """Per left/right trial of a run, 1 correct or 0 wrong (no decision is wrong), by the
    evaluation's own rule on the per-sample ``labels``; and the number of trials without any decision."""
    from daemon.offline.evaluation import LABEL_CODE, trial_verdicts
    from daemon.offline.labelling import cue_labels

    codes = np.array([LABEL_CODE[label] for label in labels], np.int64)
    _, trials = cue_labels(rec.n_samples, rec.events, rec.sfreq)
    verdicts = trial_verdicts(codes, trials[: len(codes)], rec)
    return [int(v == t) for t, v in verdicts], sum(v == 2 for _, v in verdicts)


def run_engine(model, data: np.ndarray, sfreq: float, setting: str):
    from daemon.config.adaptation import AdaptationConfig, ArtifactConfig
    from daemon.core.engine import StreamEngine

    art = ArtifactConfig(enabled=setting in ("potato", "both"))
    ada = AdaptationConfig(enabled=setting in ("recentering", "both"))
    eng = StreamEngine(model, sfreq, artifact=art, adaptation=ada)
    study = eng.policy.record_study()  # the study stage's labels, one per output
    for i in range(0, len(data), CHUNK):
        eng.process(data[i : i + CHUNK])
    info = {"artifact_windows": int(eng.counters.abstained.get("artifact", 0))}
    if eng.live is not None and eng.live.recenterings:
        refs = model.reference if model.reference.ndim == 3 else model.reference[None]
        info["reference_moved"] = [round(float(rc.distance_to(r)), 4)  # per branch
                                   for rc, r in zip(eng.live.recenterings, refs, strict=True)]
    return study, info


def evaluate(model, rec, data: np.ndarray) -> dict:
    out = {}
    for setting in SETTINGS:
        labels, info = run_engine(model, data, rec.sfreq, setting)
        outcomes, undecided = trial_outcomes(labels, rec)
        t, c = len(outcomes), sum(outcomes)
        out[setting] = {
            "accuracy": round(c / t, 4) if t else None,
            "abstain": round(undecided / t, 4) if t else None,
            "trials": t,
            "decided": t - undecided,
            "correct": c,
            "outcomes": outcomes,
            **info,
        }
    return out


def subject_report(args: tuple[int, str, str, float, bool]) -> dict:
    subject, data_path, pipeline, every_s, with_prior = args
    from threadpoolctl import threadpool_limits

    from daemon.config import parse_config
    from daemon.datasets import load_eegmmidb
    from daemon.offline.fitting import calibration_blocks, fit_model, labelled_from_cues
    from daemon.offline.inject import inject
    from daemon.offline.prior import eegmmidb_sources
    from daemon.offline.training import train_subject

    t0 = time.perf_counter()
    with threadpool_limits(1):
        runs = {r: load_eegmmidb(subject, [r], data_path)[0] for r in RUNS}
        def fit(rs):
            if pipeline == "search":  # intentd train's defaults, prior included
                prior = eegmmidb_sources(data_path, rs, exclude=subject) if with_prior else None
                return train_subject([runs[r] for r in rs], parse_config({}, {}).engine,
                                     prior_sources=prior or None).result.model
            engine = parse_config({"engine": {"features": {"train_stride": 16}}}, {}).engine
            return fit_model([calibration_blocks(labelled_from_cues(runs[r])) for r in rs], engine).model

        def cut(model, rec, data):  # the test data on the model's channels, in its order
            return data[:, [list(rec.channels).index(c) for c in model.channels]]

        executed, imagined = fit((3, 7)), fit((4, 8))
        test = runs[11]
        noisy, events = inject(test.data, test.sfreq, test.channels, every_s=every_s, seed=subject,
                               kinds=("blink", "emg", "pop"))
        report = {
            "within": evaluate(executed, test, cut(executed, test, test.data)),
            "shift": {
                "exec_to_imag": evaluate(executed, runs[12], cut(executed, runs[12], runs[12].data)),
                "imag_to_exec": evaluate(imagined, test, cut(imagined, test, test.data)),
            },
            "artifacts": evaluate(executed, test, cut(executed, test, noisy)),
        }
        report["models"] = {name: {"channels": m.n_channels, "branches": [[list(b), w] for b, w in m.engine.branches],
                                   "rest_stage": m.rest is not None,
                                   "search": m.provenance.get("search", {}).get("best")}
                            for name, m in (("executed", executed), ("imagined", imagined))}
    report["injected"] = {k: sum(e.kind == k for e in events) for k in ("blink", "emg", "pop")}
    report["seconds"] = round(time.perf_counter() - t0, 1)
    return report


def _mean(values) -> float | None:
    v = [x for x in values if x is not None]
    return round(float(np.mean(v)), 4) if v else None


def paired(rows: list[dict], a: str = "off", b: str = "both") -> dict:
    """Trial by trial, setting ``b`` vs ``a`` over the same trials: how many ``b`` gets right that
    ``a`` does not (``better``) and the reverse (``worse``), with the two-sided exact sign test
    (McNemar) p-value of that split: with ~60 trials per protocol, a few points are noise."""
    from scipy.stats import binomtest

    better = worse = 0
    for r in rows:
        for x, y in zip(r[a]["outcomes"], r[b]["outcomes"], strict=True):
            better += int(y == 1 and x == 0)
            worse += int(x == 1 and y == 0)
    n = better + worse
    return {"better": better, "worse": worse, "p": round(float(binomtest(better, n).pvalue), 4) if n else None}


def summarise(per_subject: dict) -> dict:
    cells = {"within": [], "shift": [], "artifacts": []}
    for rep in per_subject.values():
        cells["within"].append(rep["within"])
        cells["shift"].extend(rep["shift"].values())
        cells["artifacts"].append(rep["artifacts"])
    mean = {}
    for key, rows in cells.items():
        mean[key] = {
            "off": _mean(r["off"]["accuracy"] for r in rows),
            "on": _mean(r["both"]["accuracy"] for r in rows),
            "abstain_on": _mean(r["both"]["abstain"] for r in rows),
            "abstain_off": _mean(r["off"]["abstain"] for r in rows),
            "potato": _mean(r["potato"]["accuracy"] for r in rows),
            "recentering": _mean(r["recentering"]["accuracy"] for r in rows),
            "abstain_potato": _mean(r["potato"]["abstain"] for r in rows),
            "abstain_recentering": _mean(r["recentering"]["abstain"] for r in rows),
            "trials": sum(r["off"]["trials"] for r in rows),
            "paired_on_vs_off": paired(rows),
        }
    return mean


def table(per_subject: dict) -> dict:
    """Per subject and protocol, decision accuracy off / on (both methods); ``shift`` is the
    mean of its two directions, which are given too."""
    def pair(cell):
        return {"off": cell["off"]["accuracy"], "on": cell["both"]["accuracy"]}

    out = {}
    for s, rep in per_subject.items():
        shift = {k: pair(v) for k, v in rep["shift"].items()}
        out[s] = {"within": pair(rep["within"]), "artifacts": pair(rep["artifacts"]),
                  "shift": {"off": _mean(v["off"] for v in shift.values()),
                            "on": _mean(v["on"] for v in shift.values()), **shift}}
    return out


def targets(mean: dict, rows: dict) -> dict:
    """The comparisons the methods are held to, each with its figures and whether it holds."""
    drops = {s: round(r["shift"]["off"] - r["shift"]["on"], 4) for s, r in rows.items()}
    worst = max(drops, key=drops.get) if drops else None
    by_run = {(s, d): round(r["shift"][d]["off"] - r["shift"][d]["on"], 4)
              for s, r in rows.items() for d in ("exec_to_imag", "imag_to_exec")}
    worst_run = max(by_run, key=by_run.get) if by_run else None
    return {
        "artifacts_on_ge_within_on_minus_0.01": {
            "artifacts_on": mean["artifacts"]["on"], "within_on": mean["within"]["on"],
            "holds": mean["artifacts"]["on"] >= mean["within"]["on"] - 0.01},
        "shift_on_ge_off": {"on": mean["shift"]["on"], "off": mean["shift"]["off"],
                            "holds": mean["shift"]["on"] >= mean["shift"]["off"]},
        "shift_no_subject_lowered_by_more_than_0.03": {
            "worst_subject": worst, "lowered_by": drops.get(worst), "holds": all(d <= 0.03 + 1e-9 for d in drops.values()),
            "worst_direction": list(worst_run) if worst_run else None, "direction_lowered_by": by_run.get(worst_run)},
        "within_on_ge_off": {"on": mean["within"]["on"], "off": mean["within"]["off"],
                             "holds": mean["within"]["on"] >= mean["within"]["off"]},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--subjects", default="all",
                    help="subject numbers N,N, or all: every subject with runs 3,4,7,8,11,12 under --data")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--pipeline", choices=("search", "fixed"), default="search",
                    help="search: the model intentd train ships (default); fixed: one pipeline for all")
    ap.add_argument("--artifact-every", type=float, default=6.0, metavar="S",
                    help="one injected artifact every S +- 1 s (blink, EMG, pop in turn; default 6)")
    ap.add_argument("--no-prior", action="store_true", help="search pipeline: no cross-subject prior")
    a = ap.parse_args(argv)
    if a.subjects.strip().lower() == "all":
        from daemon.datasets import eegmmidb_subjects

        subjects = list(eegmmidb_subjects(a.data, RUNS))
    else:
        subjects = [int(s) for s in a.subjects.split(",")]
    if not subjects:
        raise SystemExit(f"no EEGMMIDB subject with runs {RUNS} under {a.data}")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        futures = {s: pool.submit(subject_report, (s, a.data, a.pipeline, a.artifact_every, not a.no_prior))
                   for s in subjects}
        for s, f in futures.items():  # progress on stderr (each report too, kept if a later one fails)
            row = json.dumps(table({s: f.result()}))
            print(f"subject {s} done ({time.perf_counter() - t0:.0f} s): {row}", file=sys.stderr, flush=True)
    per_subject = {str(s): f.result() for s, f in futures.items()}
    mean, rows = summarise(per_subject), table(per_subject)
    print(json.dumps({"pipeline": a.pipeline, "prior": a.pipeline == "search" and not a.no_prior, "jobs": a.jobs,
                      "artifact_every_s": a.artifact_every, "seconds": round(time.perf_counter() - t0, 1),
                      "mean": mean, "targets": targets(mean, rows), "table": rows, "subjects": per_subject}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
