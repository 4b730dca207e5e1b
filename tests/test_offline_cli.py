"""`intentd train` / `intentd evaluate` on intentd's own recordings (synthetic, no real data)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from daemon.apps.cli import main
from daemon.core.model import load_model
from daemon.datasets import Recording, save_npz
from tests.tiny_model import lateralised_recording

FS = 160.0
CHANNELS = ["FC3", "FCz", "FC4", "C3", "Cz", "C4", "CP3", "CPz", "CP4"]
GRID = ["--select", "grid", "--channel-sets", "all", "--windows", "320", "--bands", "8-30", "--shifts", "0.5",
        "--C", "1", "--gammas", "0.3", "--folds", "3"]


def synthetic(seed: int, n_trials: int = 12) -> Recording:
    return lateralised_recording(seed, CHANNELS, n_trials, FS)


def test_train_then_evaluate_recordings(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    files = [save_npz(synthetic(s), tmp_path / f"run{s}.npz") for s in (1, 2, 3)]
    model = tmp_path / "m.npz"
    assert main(["train", "--dataset", "recording", "--file", str(files[0]), "--file", str(files[1]),
                 "--out", str(model), *GRID]) == 0
    m = load_model(model)
    assert m.provenance["labelling"] == {"source": "cue", "pre_s": -0.5, "post_s": 0.5}
    report = json.loads(Path(str(model) + ".report.json").read_text())
    assert report["best"]["band"] == [8.0, 30.0]
    assert sorted((c["C"], c["gamma_label"]) for c in report["grid"]) == [(0.1, "study 0.5"), (1.0, "0.3 x scale")]
    capsys.readouterr()
    assert main(["evaluate", "--model", str(model), "--dataset", "recording", "--file", str(files[2]),
                 "--json", "--chunk", "32"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["n_trials"] == 12
    assert summary["sample_accuracy"] > 0.9 and summary["decision_accuracy"] > 0.9
    assert summary["published"]["n_outputs"] == -(-synthetic(3).n_samples // 32)
    assert captured.err.startswith("evaluating ") and "\r" not in captured.err  # no bar off a TTY
    # Outcome metrics (issue 12): a binary model gets the study policy; both modes report the keys.
    assert summary["mode"] == "self-paced" and summary["policy"] == "study"
    assert summary["n_trials"] == 12
    assert summary["decision_stage"]["threshold"] == 0.6  # the delta in use: a binary model's is the default
    assert main(["evaluate", "--model", str(model), "--dataset", "recording", "--file", str(files[2]),
                 "--json", "--chunk", "32", "--mode", "cued"]) == 0
    cued = json.loads(capsys.readouterr().out)
    assert cued["mode"] == "cued" and cued["n_directives"] == 12  # one per cue
    for key in ("directive_accuracy", "directive_wrong_rate", "directive_none_rate", "directive_latency_s_median",
                "false_directives_per_min", "itr_bits_per_min"):
        assert key in cued and key in summary
    assert cued["directive_accuracy"] > 0.8


def test_train_selects_a_pipeline_and_evaluates(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    files = [save_npz(synthetic(s), tmp_path / f"run{s}.npz") for s in (1, 2, 3)]
    model = tmp_path / "m.npz"
    assert main(["train", "--dataset", "recording", "--file", str(files[0]), "--file", str(files[1]),
                 "--out", str(model), "--select", "pipelines", "--pipeline-channels", "all"]) == 0
    m = load_model(model)
    report = json.loads(Path(str(model) + ".report.json").read_text())
    names = [c["name"] for c in report["candidates"]]
    assert names == ["ts_8-30_logreg", "ts_8-30_svm", "ts_8-30_logreg_1-2-3s", "fb5_logreg"]
    assert [c["name"] for c in report["candidates"] if c["chosen"]] == [report["best"]]
    assert m.provenance["selection"]["chosen"] == report["best"] and m.channels == tuple(CHANNELS)
    capsys.readouterr()
    assert main(["evaluate", "--model", str(model), "--dataset", "recording", "--file", str(files[2]),
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["sample_accuracy"] > 0.9 and summary["decision_accuracy"] > 0.9


def test_unknown_run_is_refused(tmp_path: Path) -> None:
    from daemon.datasets import InvalidRequestError

    with pytest.raises(InvalidRequestError):
        main(["train", "--dataset", "eegmmidb", "--runs", "5", "--data-path", str(tmp_path),
              "--out", str(tmp_path / "m.npz")])
