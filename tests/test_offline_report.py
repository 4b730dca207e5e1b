"""The study's analyses on synthetic data with a known answer, the report page, and (slow) the
full `intentd report` on real EEGMMIDB."""

from __future__ import annotations

import json
import subprocess
import sys
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

from daemon.apps.report_app import html_of, md_table
from daemon.config import parse_config
from daemon.datasets import Recording
from daemon.offline import analyses
from tests.tiny_model import lateralised_recording

FS = 160.0
CHANNELS = ["FC3", "FCz", "FC4", "C3", "Cz", "C4", "CP3", "CPz", "CP4", "P3", "Pz", "P4"]
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def run(seed: int, n_trials: int = 12) -> Recording:
    return lateralised_recording(seed, CHANNELS, n_trials, FS)


@pytest.fixture(scope="module")
def split() -> tuple[list[Recording], list[Recording]]:
    return [run(1), run(2)], [run(3)]


BASE = parse_config({}, {}).engine


@pytest.mark.parametrize("kind", ["tangent", "covariance", "raw"])
def test_every_feature_kind_learns_the_rhythm(split, kind: str) -> None:
    train, test = split
    acc = analyses.held_out_accuracy(train, test, BASE, analyses.Setting(kind=kind, band=(8.0, 13.0)))
    assert acc > 0.8


def test_band_without_the_rhythm_is_near_chance(split) -> None:
    train, test = split
    acc = analyses.held_out_accuracy(train, test, BASE, analyses.Setting(band=(20.0, 40.0)))
    assert acc < 0.7


def test_regions_without_c3_c4_do_not_separate(split) -> None:
    train, test = split
    table = analyses.region_table(train, test, BASE, {"central": ("C3", "Cz", "C4"), "parietal": ("P3", "Pz", "P4")})
    assert table["central"] > 0.8 and table["parietal"] < 0.7


def test_mdm_through_its_live_evaluator(split) -> None:
    train, test = split
    assert analyses.held_out_accuracy(train, test, BASE, analyses.Setting(classifier="mdm", band=(8.0, 13.0))) > 0.8


def test_probability_curve_aligns_on_cues() -> None:
    rec = run(4, n_trials=4)
    seq = np.arange(rec.n_samples)
    p_right = np.full(rec.n_samples, 0.5)
    for e in rec.events:  # a perfect detector 1 s after each cue
        p_right[e.onset + 160 : e.onset + e.duration] = 1.0 if e.label == "right" else 0.0
    t, p = analyses.probability_curve(p_right, seq, rec, before_s=2.0, after_s=5.0)
    assert np.allclose(p[(t >= 1.0) & (t < 4.0)], 1.0) and np.allclose(p[(t < 1.0)], 0.5)


def test_markdown_and_html() -> None:
    md = "# T\n\n" + md_table(["a", "b"], [["x", 0.5]]) + "\n\n![p](p.png)\n"
    assert "| x | 0.500 |" in md
    page = html_of(md)
    assert "<h1>T</h1>" in page and "<td>0.500</td>" in page and "<img src='p.png'>" in page


def test_training_table_gives_the_models_choices_and_its_live_figures(tmp_path: Path) -> None:
    """The report's "what intentd train chooses" on a model trained as `intentd train` does: its
    CV choices, and test figures equal to the live engine's through `intentd evaluate`'s own
    streaming (self-paced, the report replays the policy; the real-data acceptance checks the same
    against `intentd evaluate` itself: tests/test_offline_realdata.py)."""
    from daemon.apps.report_app import operating_plot, training_table
    from daemon.core.decision import Mode
    from daemon.datasets import Recording
    from daemon.offline.evaluation import score, stream_run
    from daemon.offline.outcomes import OutcomeMode, recording_outcomes
    from daemon.offline.training import train_subject
    from tests.test_rest_stage import CHANNELS, FS, calibration_runs, rest_events, small_search

    train = calibration_runs()
    x, events = rest_events(n_trials=8, seed=3)
    test = Recording(x, FS, list(CHANNELS), events, "S000", "synthetic:3")
    space, grid = small_search()
    model = train_subject(train, parse_config({}, {}).engine, space, policy_grid=grid).result.model
    args = Namespace(stride=8, train_runs="1,2", data_path=str(tmp_path))
    out = training_table(model, "m.npz", train, [test], args, lambda *a: None)
    assert out["model_id"] == model.model_id and out["prior"] == []
    assert [c["windows"] for c in out["rest_stage"]] == ["labelled", "whole", "whole"]
    assert sum(c["chosen"] for c in out["rest_stage"]) == 1
    keys = ("directive_accuracy", "false_directives_per_min", "directive_latency_s_median")
    for mode, live in ((OutcomeMode.SELF_PACED, Mode.SELF_PACED), (OutcomeMode.CUED, Mode.CUED)):
        run = stream_run(model, test, decision=model.engine.decision.model_copy(update={"mode": live}))
        o = recording_outcomes(run.events(), test, mode)
        assert [out["test"][mode.value][k] for k in keys] == [o[k] for k in keys], mode
    assert out["test"]["sample_accuracy"] == score(run.samples, test, (0.0, 0.0))["sample_accuracy"]
    assert out["test"]["decision_accuracy"] == score(run.study, test, (0.0, 0.0))["decision_accuracy"]
    assert out["decision"]["threshold"] == model.engine.decision.threshold
    assert [q["threshold"] for q in out["thresholds"]] == [0.5, 0.55, 0.6, 0.65, 0.7, 0.8]
    assert out["test"]["self-paced"]["directive_accuracy"] > 0  # the synthetic intentions are found
    # the operating curve is this model's: at its own commit level, its self-paced outcome
    point = next(q for q in out["operating"] if q["commit"] == out["decision"]["best"]["commit"])
    assert [point[k] for k in keys[:2]] == [out["test"]["self-paced"][k] for k in keys[:2]]
    operating_plot({"S000": out["operating"]}, tmp_path / "operating_curve.png")
    assert (tmp_path / "operating_curve.png").stat().st_size > 0


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.skipif(not (DATA / "MNE-eegbci-data/files/eegmmidb/1.0.0/S001/S001R11.edf").is_file(),
                    reason="../shared/data absent")
def test_report_on_real_data(tmp_path: Path) -> None:
    """`intentd report --models` on a model `intentd train` wrote (a one-point grid, the prior of
    S002-S004 chosen by CV, no rest stage, to keep it short: training_table's two-stage figures are checked
    above): every table and figure of a binary model, and what its training chose."""
    models = tmp_path / "models"
    train = subprocess.run([sys.executable, "-m", "daemon", "train", "--subject", "1", "--runs", "3,7", "--data-path",
                            str(DATA), "--out", str(models / "S001.npz"), "--channel-sets", "sensorimotor",
                            "--windows", "320", "--bands", "8-30", "--shifts", "0.5", "--C", "1", "--gammas", "0.3",
                            "--no-rest", "--prior-subjects", "2,3,4"], capture_output=True, text=True, timeout=3000)
    assert train.returncode == 0, train.stderr
    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, "-m", "daemon", "report", "--subjects", "1", "--data-path", str(DATA),
                           "--out", str(out), "--quick", "--stride", "96", "--models", str(models)],
                          capture_output=True, text=True, timeout=3000)
    assert proc.returncode == 0, proc.stderr
    for name in ("report.md", "report.html", "report.json", "table1_grid.png", "table2_features.png",
                 "table3_classifiers.png", "regions.png", "baselines.png", "fig4_probability.png"):
        assert (out / name).stat().st_size > 0
    assert not (out / "operating_curve.png").exists()  # a binary model has no rest stage to sweep
    assert not (out / "S001.npz").exists()  # the given model is reported, not trained again
    assert "\r" not in proc.stderr  # no progress bar in a pipe (tests/test_progress.py: on a TTY)
    report = json.loads((out / "report.json").read_text())
    rows = report["candidates"]["S001"]
    assert [r["name"] for r in rows] == ["ts_8-30_logreg", "ts_8-30_svm", "ts_8-30_logreg_1-2-3s", "fb5_logreg"]
    assert sum(r["chosen"] for r in rows) == 1
    assert all(0.0 < r["cv_accuracy"] < 1.0 and 0.0 < r["test_accuracy"] < 1.0 for r in rows)
    md = (out / "report.md").read_text()
    assert "## Candidates" in md and "| S001 | fb5_logreg |" in md
    # what `intentd train` chose: the one grid point, the prior's candidates, never the subject itself
    training = report["training"]["S001"]
    assert training["model"] == str(models / "S001.npz")
    assert training["model_id"] == json.loads((models / "S001.npz.report.json").read_text())["model_id"]
    assert (training["search"]["channels"], training["search"]["window"]) == ("sensorimotor", 320)
    assert training["prior_subjects"] == ["S002", "S003", "S004"]
    prior = training["prior"]
    assert [(q["weight"], q["C"]) for q in prior] == [(w, c) for w in (None, 1.0, 3.0) for c in (0.1, 1.0, 10.0)]
    assert sum(q["chosen"] for q in prior) == 1
    assert all(0.0 < q["cv_accuracy"] < 1.0 and 0.0 < q["test_accuracy"] < 1.0 for q in prior)
    assert "## What `intentd train` chooses" in md and "| S001 | none | 0.100 |" in md
    assert "rest_stage" not in training and "self-paced" not in training["test"]
    # The report's test figures are `intentd evaluate`'s on the same model and run, to the digit.
    ev = subprocess.run([sys.executable, "-m", "daemon", "evaluate", "--model", str(models / "S001.npz"),
                         "--dataset", "eegmmidb", "--subject", "1", "--runs", "11", "--data-path", str(DATA),
                         "--mode", "cued", "--json"], capture_output=True, text=True, timeout=3000)
    assert ev.returncode == 0, ev.stderr
    ev = json.loads(ev.stdout)
    got = training["test"]
    assert got["sample_accuracy"] == ev["cue_span"]["sample_accuracy"]
    assert got["decision_accuracy"] == ev["decision_accuracy"]
    assert got["cued"] == {k: ev[k] for k in ("directive_accuracy", "false_directives_per_min",
                                              "directive_latency_s_median")}
    assert 0.5 < got["sample_accuracy"] < 1.0 and 0.0 < got["cued"]["directive_accuracy"] <= 1.0
    # The prior's weight is the best by cross-validation (its test accuracy is shown, never used).
    best = next(q for q in prior if q["chosen"])
    assert best["cv_accuracy"] == max(q["cv_accuracy"] for q in prior)


def test_baselines_learn_the_rhythm(split) -> None:
    from daemon.offline.baselines import evaluate_baselines

    train, test = split
    acc = evaluate_baselines(train, test)
    assert set(acc) == {"ts_svm_moabb", "csp_lda", "mdm"}
    assert all(v > 0.8 for v in acc.values()), acc


def test_models_must_be_trained_on_the_reports_training_runs(tmp_path: Path) -> None:
    import dataclasses

    from daemon.apps.report_app import shipped_model
    from daemon.core.model import save_model
    from tests.tiny_model import tiny_model

    train = [Recording(np.zeros((10, 1)), 160.0, ["C3"], [], "S001", f"eegmmidb:S001R0{r}") for r in (3, 7)]
    args = Namespace(models=str(tmp_path))
    with pytest.raises(SystemExit, match="--models: .*S001.npz"):  # absent
        shipped_model(1, train, None, args, None, tmp_path)
    m = tiny_model()
    for source, ok in (("eegmmidb:S001R03+eegmmidb:S001R07", True), ("eegmmidb:S001R04+eegmmidb:S001R08", False)):
        save_model(dataclasses.replace(m, provenance={**m.provenance, "source": source}), tmp_path / "S001.npz")
        if ok:
            model, path = shipped_model(1, train, None, args, None, tmp_path)
            assert model.provenance["source"] == source and path == str(tmp_path / "S001.npz")
        else:
            with pytest.raises(SystemExit, match="trained on 'eegmmidb:S001R04"):
                shipped_model(1, train, None, args, None, tmp_path)
