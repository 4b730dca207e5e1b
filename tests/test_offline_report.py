"""The study's analyses on synthetic data with a known answer, the report page, and (slow) the
full `intentd report` on real EEGMMIDB."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from daemon.apps.report_app import html_of, md_table
from daemon.config import parse_config
from daemon.core.model import load_model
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


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.skipif(not (DATA / "MNE-eegbci-data/files/eegmmidb/1.0.0/S001/S001R11.edf").is_file(),
                    reason="../shared/data absent")
def test_report_on_real_data(tmp_path: Path) -> None:
    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, "-m", "daemon", "report", "--subjects", "1", "--data-path",
                           str(DATA), "--out", str(out), "--quick", "--stride", "48"], capture_output=True, text=True, timeout=3000)
    assert proc.returncode == 0, proc.stderr
    for name in ("report.md", "report.html", "report.json", "table1_grid.png", "table2_features.png",
                 "table3_classifiers.png", "regions.png", "baselines.png", "fig4_probability.png",
                 "operating_curve.png"):
        assert (out / name).stat().st_size > 0
    assert "\r" not in proc.stderr  # no progress bar in a pipe (tests/test_progress.py: on a TTY)
    curve = json.loads((out / "report.json").read_text())["operating_curve"]["S001"]
    assert len(curve) == 7 and all(0 <= q["directive_accuracy"] <= 1 for q in curve)
    # a higher commit level never makes more false directives in this sweep's lowest vs highest level
    assert curve[-1]["false_directives_per_min"] <= curve[0]["false_directives_per_min"]
    rows = json.loads((out / "report.json").read_text())["candidates"]["S001"]
    assert [r["name"] for r in rows] == ["ts_8-30_logreg", "ts_8-30_svm", "ts_8-30_logreg_1-2-3s", "fb5_logreg"]
    assert sum(r["chosen"] for r in rows) == 1
    assert all(0.0 < r["cv_accuracy"] < 1.0 and 0.0 < r["test_accuracy"] < 1.0 for r in rows)
    md = (out / "report.md").read_text()
    assert "## Candidates" in md and "| S001 | fb5_logreg |" in md
    # what the default `intentd train` chose: the prior's candidates, never the subject itself
    training = json.loads((out / "report.json").read_text())["training"]["S001"]
    assert training["search"]["channels"] == "sensorimotor" and training["search"]["window"] == 320
    assert "S001" not in training["prior_subjects"] and len(training["prior_subjects"]) >= 1
    prior = training["prior"]
    assert [(q["weight"], q["C"]) for q in prior] == [(w, c) for w in (None, 1.0, 3.0) for c in (0.1, 1.0, 10.0)]
    assert sum(q["chosen"] for q in prior) == 1
    assert all(0.0 < q["cv_accuracy"] < 1.0 and 0.0 < q["test_accuracy"] < 1.0 for q in prior)
    assert "## What `intentd train` chooses" in md and "| S001 | none | 0.100 |" in md
    # ... and how its rest stage learns, chosen by CV: the three candidates, one chosen
    stages = training["rest_stage"]
    assert [(c["windows"], c["rest_window_s"]) for c in stages] == [("labelled", None), ("whole", None), ("whole", 1.0)]
    assert sum(c["chosen"] for c in stages) == 1
    # the report's figures are the saved model's, as `intentd evaluate` gives them (self-paced:
    # there the live engine's directives, here the policy replayed over its probabilities)
    model = out / training["model"]
    assert load_model(model).model_id == training["model_id"]
    ev = subprocess.run([sys.executable, "-m", "daemon", "evaluate", "--model", str(model), "--subject", "1", "--runs",
                         "11", "--data-path", str(DATA), "--json"], capture_output=True, text=True, timeout=600)
    assert ev.returncode == 0, ev.stderr
    live = json.loads(ev.stdout)
    sp = training["test"]["self-paced"]
    assert (sp["directive_accuracy"], sp["false_directives_per_min"]) == (
        live["directive_accuracy"], live["false_directives_per_min"])
    assert training["test"]["sample_accuracy"] == live["cue_span"]["sample_accuracy"]
    # the operating curve is that model's: at its own commit level it gives its self-paced outcome
    point = next(q for q in curve if q["commit"] == training["decision"]["best"]["commit"])
    assert (point["directive_accuracy"], point["false_directives_per_min"]) == (
        sp["directive_accuracy"], sp["false_directives_per_min"])


def test_baselines_learn_the_rhythm(split) -> None:
    from daemon.offline.baselines import evaluate_baselines

    train, test = split
    acc = evaluate_baselines(train, test)
    assert set(acc) == {"ts_svm_moabb", "csp_lda", "mdm"}
    assert all(v > 0.8 for v in acc.values()), acc
