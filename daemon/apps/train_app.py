"""``intentd train``: per-subject model selection (grouped block CV) and model artifact + JSON report.

``--select grid`` (default) is the single-band SVM grid search (``daemon.offline.search``) with
its options below; ``--select pipelines`` chooses among whole pipelines
(``daemon.offline.candidates``, window ensemble and filter bank included) by nested block CV.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from threadpoolctl import threadpool_limits

from daemon.config import load_config
from daemon.core.model import save_model
from daemon.datasets import DatasetError
from daemon.offline.candidates import DEFAULT_PIPELINES
from daemon.offline.decision_search import PolicyGrid
from daemon.offline.inputs import (
    add_data_arguments,
    data_path_of,
    describe,
    eprint,
    load_inputs,
    parse_runs,
    progress_bar,
)
from daemon.offline.prior import MAX_PRIOR_SUBJECTS, PriorError, eegmmidb_sources
from daemon.offline.search import SearchSpace
from daemon.offline.training import train_selected, train_subject


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def _bands(text: str) -> tuple[tuple[float, float], ...]:
    out = []
    for item in text.split(","):
        lo, hi = item.split("-")
        out.append((float(lo), float(hi)))
    return tuple(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_arguments(parser, default_runs="3,7")
    parser.add_argument("--out", required=True, metavar="MODEL", help="model artifact to write (.npz)")
    parser.add_argument("--report", metavar="JSON", help="search report (default MODEL.report.json)")
    parser.add_argument("--select", choices=("grid", "pipelines"), default="grid",
                        help="grid: the single-band SVM grid search (the options below); pipelines: nested "
                             "block CV among whole pipelines (window ensemble and filter bank included)")
    parser.add_argument("--pipeline-channels", default="sensorimotor",
                        help="channel set of the candidate pipelines (--select pipelines): all, sensorimotor, regions")
    parser.add_argument("--prior-subjects", default="auto", metavar="auto|none|N,N",
                        help="EEGMMIDB subjects whose re-centred windows may be pooled with this subject's "
                             "(a cross-subject prior; leave-one-run-out CV chooses its weight or none). auto: "
                             f"every other subject with the prior runs under --prior-data-path, at most "
                             f"{MAX_PRIOR_SUBJECTS} (grid search, two or more training runs)")
    parser.add_argument("--prior-data-path", metavar="DIR",
                        help="where the prior subjects are (default: --data-path with --dataset eegmmidb, "
                             "else no prior)")
    parser.add_argument("--prior-runs", default=None, metavar="R,R",
                        help="the prior subjects' runs (default: --runs with --dataset eegmmidb, else 3,7)")
    add_search_arguments(parser)


def add_search_arguments(parser: argparse.ArgumentParser) -> None:
    """The grid search's and the rest stage's options (``intentd train --select grid`` and
    ``intentd calibrate``)."""
    d = SearchSpace()
    parser.add_argument("--channel-sets", default=",".join(d.channel_sets),
                        help="channel sets to search: all, sensorimotor, regions")
    parser.add_argument("--windows", default=",".join(map(str, d.windows)), help="windows in samples")
    parser.add_argument("--bands", default=",".join(f"{a:g}-{b:g}" for a, b in d.bands), help="bands LO-HI,...")
    parser.add_argument("--shifts", default=",".join(f"{s:g}" for s in d.shifts),
                        help="label-span shifts after the cue in s")
    parser.add_argument("--C", dest="Cs", default=",".join(f"{c:g}" for c in d.Cs), help="SVM C values")
    parser.add_argument("--gammas", default=",".join(f"{g:g}" for g in d.gammas),
                        help="RBF gamma as multiples of 1/(n_features var X)")
    parser.add_argument("--folds", type=int, default=d.folds, help="CV folds (blocks of trials)")
    parser.add_argument("--stride", type=int, default=d.stride, help="window stride of the search")
    parser.add_argument("--no-rest", action="store_true",
                        help="binary model (no rest stage, study policy) even when the data has rest events")
    parser.add_argument("--rest-bands", default="", metavar="LO-HI,...",
                        help="candidate bands of the rest stage's own branch, chosen by grouped CV against the "
                             "left/right features (e.g. 8-30,4-40; default: none, the rest stage reads the "
                             "left/right features)")
    parser.add_argument("--cue-latency", type=_positive, default=PolicyGrid().cue_latency_s, metavar="S",
                        help="cued mode: the answer's span ends at most this long after the cue (s; the "
                             "latency budget the span is chosen under, default %(default)s)")
    parser.add_argument("--cue-offset", type=float, default=0.0, metavar="S",
                        help="cued mode's live cue relative to each left/right event, in s: 0 when those markers "
                             "are the cues, the go delay when go markers are (intentd protocol --go-after)")


def prior_sources(args: argparse.Namespace) -> dict[str, list] | None:
    """The prior subjects' recordings named by ``--prior-*`` (None: no prior)."""
    choice = args.prior_subjects.strip().lower()
    eegmmidb = args.dataset == "eegmmidb"
    path = args.prior_data_path or (data_path_of(args) if eegmmidb else None)
    if choice == "none" or (choice == "auto" and (path is None or args.select != "grid")):
        return None
    if args.select != "grid":
        raise SystemExit("--prior-subjects needs --select grid")
    if path is None:
        raise SystemExit("--prior-subjects needs --prior-data-path with this --dataset")
    runs = parse_runs(args.prior_runs or (args.runs if eegmmidb else "3,7"))
    try:
        listed = None if choice == "auto" else [int(v) for v in choice.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"--prior-subjects must be auto, none or subject numbers, got {args.prior_subjects!r}") from None
    try:
        sources = eegmmidb_sources(path, runs, int(args.subject) if eegmmidb else None, listed)
    except (DatasetError, PriorError) as exc:
        raise SystemExit(f"intentd: error: prior: {exc}") from None
    if sources:
        eprint(f"prior candidates: {', '.join(sources)}, runs {','.join(map(str, runs))}")
    return sources or None


def space_of(args: argparse.Namespace) -> SearchSpace:
    return SearchSpace(
        channel_sets=tuple(args.channel_sets.split(",")),
        windows=tuple(int(w) for w in args.windows.split(",")),
        bands=_bands(args.bands),
        shifts=_floats(args.shifts),
        Cs=_floats(args.Cs),
        gammas=_floats(args.gammas),
        folds=args.folds,
        stride=args.stride,
    )


def train_grid(recordings, engine, args: argparse.Namespace, provenance: dict, sources=None):
    """``train_subject`` with the options of :func:`add_search_arguments` and a progress bar."""
    return train_subject(recordings, engine, space_of(args), provenance, progress_bar("search"),
                         rest=not args.no_rest, policy_grid=PolicyGrid(cue_latency_s=args.cue_latency),
                         cue_offset_s=args.cue_offset,
                         rest_bands=_bands(args.rest_bands) if args.rest_bands else (), prior_sources=sources)


def run(args: argparse.Namespace) -> int:
    engine = load_config(args.config).engine
    try:  # before the training, so that a path that cannot be written does not waste it
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SystemExit(f"intentd: error: --out {args.out}: {exc.strerror or exc}") from None
    recordings = load_inputs(args)
    if args.labels == "mocap":
        args.shifts = "0"  # mocap spans already start 1 s before the movement
    eprint(f"training on {describe(recordings)} ({sum(r.n_samples for r in recordings)} samples)")
    prov = {"dataset": args.dataset, "subject": recordings[0].subject, "source": describe(recordings),
            "runs": args.runs if args.dataset == "eegmmidb" else None}
    with threadpool_limits(1):
        if args.select == "pipelines":
            pipes = tuple(replace(p, channels=args.pipeline_channels) for p in DEFAULT_PIPELINES)
            st = train_selected(recordings, engine, pipes, prov, progress_bar("select"))
        else:
            try:
                st = train_grid(recordings, engine, args, prov, prior_sources(args))
            except PriorError as exc:
                raise SystemExit(f"intentd: error: prior: {exc}") from None
    model_id = save_model(st.result.model, args.out)
    best = st.search.table()[0] if args.select == "grid" else st.result.model.provenance["selection"]["chosen"]
    report = {
        "model": str(args.out), "model_id": model_id, "train_seconds": st.seconds,
        "best": best, "n_windows": int(len(st.result.windows.y)),
        "n_support_vectors": int(st.result.model.params.get("support_vectors", [[]]).shape[0])
        if "support_vectors" in st.result.model.params else None,
        ("grid" if args.select == "grid" else "candidates"): st.search.table(),
        # the rest structure (3-class vs two stages, grouped CV) and the decision levels chosen by CV
        **{k: st.result.model.provenance[k] for k in ("prior_cv", "rest_structure_cv", "rest_band_cv", "decision_search")
           if k in st.result.model.provenance},
    }
    out = Path(args.report) if args.report else Path(str(args.out) + ".report.json")
    out.write_text(json.dumps(report, indent=2))
    eprint(f"wrote {args.out} ({model_id[:19]}), best {best} in {st.seconds:.1f} s; report {out}")
    return 0
