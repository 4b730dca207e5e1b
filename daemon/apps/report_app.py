"""``intentd report``: the study's analyses for EEGMMIDB subjects as PNG plots + Markdown/HTML.

Per subject: train runs (default 3, 7) vs test runs (default 11). Table I (window x band),
Table II (features x derivative), Table III (classifiers), per-region subsets, baselines
(TS+SVM MOABB grid, CSP+LDA, MDM), the candidates of ``--select pipelines`` (nested block CV
inside the training runs), what the default ``intentd train`` chooses (grid search,
cross-subject prior, rest stage, decision levels, from the provenance of the model it wrote to
``--models DIR``, or of one trained here as it does and saved beside the report),
each with its test figures for comparison only, the probability of the true class around the
cue (Fig. 4) from a model streamed through the daemon's per-stream code, and the shipped
model's operating curve. Progress on stderr.
"""

from __future__ import annotations

import argparse
import html
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from daemon.config import load_config
from daemon.core.decision import Mode
from daemon.core.model import ArtifactError, Model, load_model, save_model
from daemon.datasets import concatenate, load_eegmmidb
from daemon.offline import analyses, candidates
from daemon.offline.baselines import evaluate_baselines
from daemon.offline.evaluation import labelled_span, score, stream_full_speed, stream_run
from daemon.offline.fitting import calibration_blocks, fit_model, labelled_from_cues
from daemon.offline.inputs import data_path_of, describe, eprint, parse_runs, progress_bar
from daemon.offline.outcomes import OutcomeMode, recording_outcomes
from daemon.offline.prior import eegmmidb_sources, prior_scores, prior_vectors
from daemon.offline.regions import CHANNEL_SETS, REGIONS, select
from daemon.offline.search import SearchSpace
from daemon.offline.training import train_subject


def _stride(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--subjects", default="1", help="EEGMMIDB subjects, comma-separated")
    parser.add_argument("--train-runs", default="3,7")
    parser.add_argument("--test-runs", default="11")
    parser.add_argument("--data-path", metavar="DIR", help="directory holding MNE-eegbci-data")
    parser.add_argument("--channels", choices=sorted(CHANNEL_SETS), default="sensorimotor",
                        help="channel set of Tables I-III (default sensorimotor)")
    parser.add_argument("--quick", action="store_true", help="smaller Table I grid (2 windows x 2 bands)")
    parser.add_argument("--stride", type=_stride, default=8, metavar="N",
                        help="train and score on every N-th window (default 8; larger is faster and coarser)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--config", metavar="PATH", help="config.yaml (engine section)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--models", metavar="DIR",
                        help="report on the models `intentd train` wrote there (S001.npz, ... trained on the "
                             "training runs) instead of training them here")


def _plot_setup():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def bar_plot(values: dict[str, float], title: str, path: Path) -> None:
    plt = _plot_setup()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.bar(list(values), list(values.values()), color="#4477aa")
    ax.axhline(0.5, color="grey", ls="--", lw=1)
    ax.set_ylim(0, 1)
    ax.set_ylabel("accuracy")
    ax.set_title(title)
    ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def heatmap(table: dict, windows, bands, path: Path) -> None:
    plt = _plot_setup()
    m = np.array([[table[(w, b)] for b in bands] for w in windows])
    fig, ax = plt.subplots(figsize=(6, 3))
    im = ax.imshow(m, vmin=0.4, vmax=0.9, cmap="viridis")
    ax.set_xticks(range(len(bands)), [f"{a:g}-{b:g}" for a, b in bands])
    ax.set_yticks(range(len(windows)), [f"{w / 160:g} s" for w in windows])
    for i in range(len(windows)):
        for j in range(len(bands)):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", color="w")
    ax.set_title("Table I: window x band (held-out accuracy)")
    fig.colorbar(im)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def curve_plot(curves: dict[str, tuple[np.ndarray, np.ndarray]], path: Path) -> None:
    plt = _plot_setup()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for name, (t, p) in curves.items():
        ax.plot(t, p, label=name, lw=1)
    ax.axvline(0, color="k", lw=1)
    ax.axhline(0.5, color="grey", ls="--", lw=1)
    ax.set_xlabel("time from cue (s)")
    ax.set_ylabel("p(true class)")
    ax.set_title("Fig. 4: probability around the cue")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def operating_plot(curves: dict[str, list[dict]], path: Path) -> None:
    plt = _plot_setup()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for name, pts in curves.items():
        ax.plot([q["false_directives_per_min"] for q in pts], [q["directive_accuracy"] for q in pts],
                marker="o", lw=1, label=name)
    ax.axvline(2.0, color="grey", ls="--", lw=1)
    ax.set_xlabel("false directives per minute of clean rest")
    ax.set_ylabel("directive accuracy")
    ax.set_ylim(0, 1)
    ax.set_title("Rejection/commit operating curve (self-paced, evidence policy)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def md_table(header: list[str], rows: list[list]) -> str:
    fmt = [f"{v:.3f}" if isinstance(v, float) else str(v) for row in rows for v in row]
    cells = [fmt[i : i + len(header)] for i in range(0, len(fmt), len(header))]
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                     + ["| " + " | ".join(r) + " |" for r in cells])


def html_of(markdown: str) -> str:
    """A minimal HTML rendering of the report's Markdown (headings, tables, images, text)."""
    out, in_table = ["<!doctype html><meta charset='utf-8'><title>intentd report</title><body>"], False
    for line in markdown.splitlines():
        if line.startswith("|"):
            if set(line.replace("|", "")) <= {"-"}:
                continue
            if not in_table:
                out.append("<table border=1 cellpadding=3>")
                in_table = True
            cells = [html.escape(c.strip()) for c in line.strip("|").split("|")]
            out.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            out.append("</table>")
            in_table = False
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("!["):
            src = line[line.index("(") + 1 : line.rindex(")")]
            out.append(f"<img src='{html.escape(src)}'>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    if in_table:
        out.append("</table>")
    return "\n".join(out + ["</body>"])


def candidate_table(train, test, base, stride: int, bar) -> list[dict]:
    """The training's pipeline selection (nested block CV on ``train`` only), then each
    pipeline's accuracy on ``test`` (reported, never used to choose)."""
    sel = candidates.select_pipeline(train, base, stride=stride, progress=lambda w, d, t: bar(f"candidates {w}", d, t))
    return [{**row, "test_accuracy": candidates.held_out_accuracy(train, test, s.pipeline, base, stride)}
            for row, s in zip(sel.table(), sel.scored, strict=True)]


def candidate_markdown(results: list[dict]) -> str:
    rows = [[f"S{r['subject']:03d}", c["name"], c["pipeline"], c["cv_accuracy"], c["cv_sem"], c["test_accuracy"],
             "yes" if c["chosen"] else ""] for r in results for c in r["candidates"]]
    return md_table(["subject", "candidate", "pipeline", "CV accuracy", "CV s.e.", "test accuracy", "chosen"], rows)


# ``--quick``: the default training's grid on one channel set, window and band (both shifts).
QUICK_SPACE = SearchSpace(channel_sets=("sensorimotor",), windows=(320,), bands=((8.0, 30.0),),
                          shifts=(0.0, 0.5), gammas=(0.3, 1.0), study_point=False)


def shipped_model(subject: int, train, base, args, bar, out_dir: Path) -> tuple[Model, str]:
    """The model the default ``intentd train`` gives for ``train``, and its file: ``--models
    DIR``'s ``S<subject>.npz`` when given (it must have been trained on exactly ``train``), else
    trained here (``train_subject`` with the prior of the other subjects under ``--data-path``;
    ``--quick``: the small grid) and saved to ``out_dir/S<subject>.npz``."""
    name, source = f"S{subject:03d}.npz", describe(train)
    if args.models:
        path = Path(args.models) / name
        try:
            model = load_model(path)
        except (OSError, ArtifactError) as exc:
            raise SystemExit(f"intentd: error: --models: {exc}") from None
        if model.provenance.get("source") != source:
            raise SystemExit(f"intentd: error: --models: {path} was trained on "
                             f"{model.provenance.get('source')!r}, not on the training runs {source!r}")
        return model, str(path)
    space = QUICK_SPACE if args.quick else SearchSpace()
    space = replace(space, stride=max(args.stride, space.stride))
    sources = eegmmidb_sources(data_path_of(args), parse_runs(args.train_runs), exclude=subject)
    st = train_subject(train, base, space, {"dataset": "eegmmidb", "subject": f"S{subject:03d}", "source": source,
                                            "runs": args.train_runs},
                       lambda w, d, t: bar(f"train {w}", d, t), prior_sources=sources or None)
    save_model(st.result.model, out_dir / name)
    return st.result.model, name


def training_table(model: Model, model_file: str, train, test, args, bar) -> dict:
    """What the default ``intentd train`` chose, from the model's provenance: the grid search's
    best setting (grouped CV), the cross-subject prior's candidates (leave-one-run-out CV), the
    rest stage's candidates and the decision levels and cued span and rule (CV inside ``train``).
    For comparison only, never to choose: each prior candidate fitted on all of ``train`` and
    scored on each test run's cue-span windows, and the model's outcomes on the test runs."""
    prov = model.provenance
    out: dict = {"search": prov["search"]["best"], "model": model_file, "model_id": model.model_id, "prior": []}
    if "candidates" in prov.get("prior_cv", {}):
        bar("prior on the test runs", 0, 1)
        # the left/right features the prior was chosen on (the model's, without a rest branch)
        e = model.engine
        engine = e.model_copy(update={"features": e.features.model_copy(update={"rest_window": None}),
                                      "dsp": e.dsp.model_copy(update={"rest_band": None})})
        shift = float(prov["labelling"]["post_s"])
        names = prov["prior_cv"]["subjects"]
        sources = eegmmidb_sources(data_path_of(args), parse_runs(args.train_runs), subjects=[int(n[1:]) for n in names])
        chans = list(model.channels)
        tr, te = [select(r, chans) for r in train], [select(r, chans) for r in test]
        pv = prior_vectors(list(sources.values()), names, engine, chans, shift)
        held_out = prior_scores([*tr, *te], engine, shift, pv, [(range(len(tr)), len(tr) + j) for j in range(len(te))],
                                stride=max(args.stride, SearchSpace().stride))
        out["prior_subjects"] = names
        out["prior"] = [{**row, "test_accuracy": float(np.mean(held_out[(row["weight"], row["C"])]))}
                        for row in prov["prior_cv"]["candidates"]]
        bar("prior on the test runs", 1, 1)
    if "decision_search" in prov:
        ds = prov["decision_search"]
        out["rest_stage"] = ds["rest_stage"]
        out["decision"] = {"best": ds["best"], "cue_span_s": ds["cue_span_s"], "cue_rule": ds["cue_rule"],
                           "threshold": ds.get("threshold")}
        out["thresholds"] = ds.get("thresholds", [])
    rec = concatenate(test) if len(test) > 1 else test[0]
    out["test"], streamed = shipped_outcomes(model, rec, bar)
    if model.rest is not None:  # the rejection/commit operating curve of the same model and probabilities
        out["operating"] = analyses.operating_curve(model, rec, streamed=streamed)
    return out


def shipped_outcomes(model: Model, rec, bar) -> tuple[dict, tuple | None]:
    """``intentd evaluate``'s figures of ``model`` on ``rec`` (sample accuracy on the cue span;
    the study's decision accuracy on the labelled span; per mode, directive accuracy and false
    directives per minute of clean rest), and, for a model with a rest stage, the recording's
    live probabilities (:func:`analyses.stream_probabilities`). Cued, through ``evaluate``'s own
    streaming; self-paced (models with a rest stage: the evidence policy), that policy replayed over those
    probabilities at the model's levels (the live policy's commits, ``tests/test_directives.py``)."""
    bar("test runs", 0, 2)
    run = stream_run(model, rec, decision=model.engine.decision.model_copy(update={"mode": Mode.CUED}))
    keys = ("directive_accuracy", "false_directives_per_min", "directive_latency_s_median")
    cued = recording_outcomes(run.events(), rec, OutcomeMode.CUED)
    out = {"sample_accuracy": score(run.samples, rec, (0.0, 0.0))["sample_accuracy"],
           "decision_accuracy": score(run.study, rec, labelled_span(model))["decision_accuracy"],
           OutcomeMode.CUED.value: {k: cued[k] for k in keys}}
    streamed = None
    bar("test runs", 1, 2)
    if model.rest is not None:
        streamed = analyses.stream_probabilities(model, select(rec, list(model.channels)))
        sp = analyses.replayed_outcomes(model, rec, streamed)
        out[OutcomeMode.SELF_PACED.value] = {k: sp[k] for k in keys}
    bar("test runs", 2, 2)
    return out, streamed


def training_markdown(results: list[dict]) -> str:
    search_rows = [[f"S{r['subject']:03d}", b["channels"], f"{b['window'] / 160:g} s",
                    f"{b['band'][0]:g}-{b['band'][1]:g} Hz", f"{b['shift_s']:g} s", b["C"], b["gamma_label"],
                    b["cv_accuracy"]] for r in results for b in [r["training"]["search"]]]
    prior_rows = [[f"S{r['subject']:03d}", "none" if q["weight"] is None else f"{q['weight']:g}", q["C"],
                   q["cv_accuracy"], q["test_accuracy"], "yes" if q["chosen"] else ""]
                  for r in results for q in r["training"]["prior"]]
    rest_rows = [[f"S{r['subject']:03d}", c["windows"],
                  "left/right features" if c["rest_window_s"] is None else f"own branch, {c['rest_window_s']:g} s",
                  *(("skipped", "", "") if c.get("skipped") else
                    (c["cv_directive_accuracy"], c["cv_false_directives_per_min"], "yes" if c["chosen"] else ""))]
                 for r in results for c in r["training"].get("rest_stage", [])]
    threshold_rows = [[f"S{r['subject']:03d}", q["threshold"], q["cv_decision_accuracy"],
                       "yes" if q["threshold"] == r["training"]["decision"]["threshold"] else ""]
                      for r in results for q in r["training"].get("thresholds", [])]
    test_rows = []
    for r in results:
        t, d = r["training"]["test"], r["training"].get("decision")
        test_rows.append([f"S{r['subject']:03d}", r["training"]["model"],
                          "" if d is None else f"{d['cue_span_s'][0]:g}-{d['cue_span_s'][1]:g} s, {d['cue_rule']}",
                          "" if d is None else d["best"]["commit"],
                          "" if d is None or d.get("threshold") is None else d["threshold"],
                          t["sample_accuracy"], t["decision_accuracy"],
                          *((t["self-paced"]["directive_accuracy"], t["self-paced"]["false_directives_per_min"])
                            if "self-paced" in t else ("", "")), t["cued"]["directive_accuracy"]])
    text = md_table(["subject", "channels", "window", "band", "label shift", "C", "gamma", "CV accuracy"], search_rows)
    if prior_rows:
        text += "\n\n" + md_table(["subject", "prior weight", "C", "leave-one-run-out CV accuracy",
                                     "test accuracy", "chosen"], prior_rows)
    if rest_rows:
        text += "\n\n" + md_table(["subject", "rest stage learns from", "features", "CV directive accuracy",
                                     "CV false/min", "chosen"], rest_rows)
    if threshold_rows:
        text += "\n\n" + md_table(["subject", "study threshold", "CV decision accuracy", "chosen"], threshold_rows)
    text += "\n\n" + md_table(["subject", "model", "cued span, rule", "commit", "study threshold",
                                 "test sample accuracy (cue span)", "test decision accuracy",
                                 "test self-paced directive accuracy", "test false/min", "test cued directive accuracy"],
                                test_rows)
    return text


def subject_analyses(subject: int, args, base, windows, bands) -> dict:
    data = data_path_of(args)
    train = load_eegmmidb(subject, parse_runs(args.train_runs), data)
    test = load_eegmmidb(subject, parse_runs(args.test_runs), data)
    chans = CHANNEL_SETS[args.channels]
    bar = progress_bar(f"S{subject:03d}")
    res: dict = {"subject": subject}
    k = args.stride
    res["grid"] = analyses.grid(train, test, base, chans, windows, bands, bar, stride=k)
    res["features"] = analyses.feature_table(train, test, base, chans, bar, stride=k)
    res["classifiers"] = analyses.classifier_table(train, test, base, chans, bar, stride=k)
    res["regions"] = analyses.region_table(train, test, base, {**REGIONS, args.channels: chans}, bar, stride=k)
    bar("baselines", 0, 1)
    res["baselines"] = evaluate_baselines(train, test, stride=k)
    bar("baselines", 1, 1)
    res["candidates"] = candidate_table(train, test, base, k, bar)
    model, model_file = shipped_model(subject, train, base, args, bar, Path(args.out))
    res["training"] = training_table(model, model_file, train, test, args, bar)
    # Fig. 4: a model at the report's default setting, streamed like the daemon would.
    engine = analyses.engine_of(base, analyses.Setting())
    items = [calibration_blocks(labelled_from_cues(select(r, chans), -0.5, 0.5)) for r in train]
    fig4_model = fit_model(items, engine, {"dataset": "eegmmidb", "subject": subject}).model
    curves = []
    for rec in test:
        samples, _ = stream_full_speed(fig4_model, rec)
        curves.append(analyses.probability_curve(samples.p_right, samples.seq, rec))
    res["curve"] = (curves[0][0], np.nanmean(np.array([c[1] for c in curves]), axis=0))
    if "operating" in res["training"]:
        res["operating"] = res["training"].pop("operating")
    return res


def run(args: argparse.Namespace) -> int:
    base = load_config(args.config).engine
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    windows = (320, 480) if args.quick else analyses.WINDOWS
    bands = ((5.0, 15.0), (8.0, 30.0)) if args.quick else analyses.BANDS
    subjects = [int(s) for s in args.subjects.split(",")]
    results = []
    with threadpool_limits(1):
        for s in subjects:
            eprint(f"subject {s}: train runs {args.train_runs}, test runs {args.test_runs}")
            results.append(subject_analyses(s, args, base, windows, bands))

    def mean(key, cell):
        return float(np.mean([r[key][cell] for r in results]))

    grid = {(w, b): mean("grid", (w, b)) for w in windows for b in bands}
    feats = {f"{k}{' + d/dt' if d else ''}": mean("features", (k, d))
             for k in ("raw", "covariance", "tangent") for d in (False, True)}
    clfs = {k: mean("classifiers", k) for k in results[0]["classifiers"]}
    regions = {k: mean("regions", k) for k in results[0]["regions"]}
    base_acc = {"intentd tangent+SVM": mean("classifiers", "svm"),
                **{k: mean("baselines", k) for k in results[0]["baselines"]}}
    heatmap(grid, windows, bands, out / "table1_grid.png")
    bar_plot(feats, "Table II: features", out / "table2_features.png")
    bar_plot(clfs, "Table III: classifiers", out / "table3_classifiers.png")
    bar_plot(regions, "Channel subsets", out / "regions.png")
    bar_plot(base_acc, "intentd vs baselines", out / "baselines.png")
    curve_plot({f"S{r['subject']:03d}": r["curve"] for r in results}, out / "fig4_probability.png")
    operating = {f"S{r['subject']:03d}": r["operating"] for r in results if "operating" in r}
    if operating:
        operating_plot(operating, out / "operating_curve.png")
    subj = ", ".join(f"S{s:03d}" for s in subjects)
    md = [
        "# intentd offline report",
        f"Subjects {subj}; train runs {args.train_runs}, test runs {args.test_runs}; channel set "
        f"{args.channels}. Held-out window-wise accuracy on the cue span (window stride {args.stride}), "
        "mean over subjects; training labels span cue+0.5 s to end+0.5 s.",
        "## Table I: window x band",
        md_table(["window"] + [f"{a:g}-{b:g} Hz" for a, b in bands],
                 [[f"{w / 160:g} s"] + [grid[(w, b)] for b in bands] for w in windows]),
        "![Table I](table1_grid.png)",
        "## Table II: features",
        md_table(["feature", "accuracy"], [[k, v] for k, v in feats.items()]),
        "![Table II](table2_features.png)",
        "## Table III: classifiers",
        md_table(["classifier", "accuracy"], [[k, v] for k, v in clfs.items()]),
        "![Table III](table3_classifiers.png)",
        "## Channel subsets",
        md_table(["subset", "accuracy"], [[k, v] for k, v in regions.items()]),
        "![regions](regions.png)",
        "## Baselines (same windows, 8-30 Hz, all channels)",
        md_table(["method", "accuracy"], [[k, v] for k, v in base_acc.items()]),
        "![baselines](baselines.png)",
        "## Candidates (what `intentd train --select pipelines` chooses)",
        "Nested contiguous-block CV inside the training runs (outer: 4 blocks of trials; inner: C); "
        "from the simplest, a richer candidate is chosen only if its fold-wise gain exceeds one standard error. "
        "The test-run accuracy is shown for comparison only: it takes no part in the choice.",
        candidate_markdown(results),
        "## What `intentd train` chooses (the default)",
        "`intentd train`'s own training on the training runs, as its provenance records it: the grid "
        "search's best setting (grouped CV), the cross-subject prior (the other EEGMMIDB subjects under "
        "`--data-path`, at most 8, re-centred, pooled with this subject's windows at the weight, or none, "
        "that leave-one-run-out CV chooses), what the rest stage learns from, the decision levels "
        "(out-of-fold directives) and the study threshold (out-of-fold per-trial majority), each by CV inside the training runs. The model is the one `--models` "
        "names, or one trained here and saved beside this report (`S<subject>.npz`). The test figures (each prior candidate fitted on all training runs "
        "and scored on the test runs' cue-span windows; the model streamed through the live path, "
        "self-paced and cued, as `intentd evaluate` does) are shown for comparison only: they take no "
        "part in any choice.",
        training_markdown(results),
        "## Fig. 4: probability of the true class around the cue",
        "Streamed through the daemon's per-stream code (StreamSession) at full speed.",
        "![Fig. 4](fig4_probability.png)",
    ]
    if operating:
        md += [
            "## Operating curve: directive accuracy vs false directives per minute",
            "Self-paced directives of the evidence policy on the test runs, from the model the default "
            "training ships (above), the commit level swept (rejection level 0.3 x commit, the model's "
            "other levels); one point per level.",
            md_table(["subject", "commit", "directive accuracy", "false/min"],
                     [[name, q["commit"], q["directive_accuracy"], q["false_directives_per_min"]]
                      for name, pts in operating.items() for q in pts]),
            "![operating curve](operating_curve.png)",
        ]
    text = "\n\n".join(md) + "\n"
    (out / "report.md").write_text(text)
    (out / "report.html").write_text(html_of(text))
    summary = {"subjects": subjects, "grid": {f"{w}x{b[0]:g}-{b[1]:g}": v for (w, b), v in grid.items()},
               "features": feats, "classifiers": clfs, "regions": regions, "baselines": base_acc,
               "operating_curve": operating,
               "candidates": {f"S{r['subject']:03d}": r["candidates"] for r in results},
               "training": {f"S{r['subject']:03d}": r["training"] for r in results}}
    (out / "report.json").write_text(json.dumps(summary, indent=2))
    eprint(f"wrote {out / 'report.md'} and {out / 'report.html'}")
    return 0
