"""Real EEGMMIDB (subjects 1-4): `intentd train` on runs 3+7, `intentd evaluate` on run 11
through the daemon's per-stream code at full speed (and, for S001, through Zenoh to an
in-process daemon).

The eight commands are CPU-bound and not timing-bound, and the serial phase's other tests (the
demo, the soak, failover) leave most of a core idle. So they run in the background at the
lowest CPU priority (nice 19), started as soon as the session's tests are collected
(``start_in_background``, called by tests/conftest.py), and the checks below run last and wait
for them: the timing-bound tests keep the CPU whenever they want it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
ACCEPTANCE_SUBJECTS = (1, 2, 3, 4)
HAVE = {s: (DATA / f"MNE-eegbci-data/files/eegmmidb/1.0.0/S{s:03d}/S{s:03d}R11.edf").is_file()
        for s in ACCEPTANCE_SUBJECTS}


# Run 11 of each subject, chance 0.5. Measured 2026-12-18 (this test prints them), the default
# training with the cross-subject prior (the other three subjects, chosen by leave-one-run-out CV
# for S001, S003 and S004): sample accuracy 0.679 / 0.702 / 0.667 / 0.810 (15 trials); without
# the prior (`--prior-subjects none`) 0.701 / 0.702 / 0.481 / 0.675. The floors sit a few points
# under, so a regression fails, and S003's and S004's fail without the prior.
SAMPLE_FLOOR = {1: 0.63, 2: 0.65, 3: 0.60, 4: 0.75}
# The default model has a rest stage and the evidence policy (issue 12): false directives per
# minute of clean rest, measured 1.8 / 1.9 / 0.0 / 1.9 (docs/offline.md); 1.8 / 1.9 / 0.0 / 7.6
# without the prior, and today's binary models (`--no-rest`, study policy) make 21.8 / 15.2 /
# 7.3 / 24.8: a rest stage that stops working fails, and so does S004 without the prior.
FALSE_CEILING = {1: 5.0, 2: 5.0, 3: 3.0, 4: 5.0}
# Self-paced directive accuracy (first directive in the cue span names the cued side, over the 15
# trials), measured 0.67 / 0.67 / 0.00 / 0.80 with the rest stage chosen by CV (for S001-S003 a
# branch of its own one second shorter than the left/right window, on whole windows). With the
# rest stage on every labelled window of the left/right features (the choice before) it was
# 0.47 / 0.00 / 0.00 / 0.80, and on whole windows of those features 0.20 / 0.27 / 0.00 / 0.80:
# both fail S001's or S002's floor. S003 makes no self-paced directive (no floor).
DIRECTIVE_FLOOR = {1: 0.5, 2: 0.5, 4: 0.65}
# Issue 14's floor: the study's per-trial `decision_accuracy` (threshold, queue and vote over the
# live probabilities, the threshold chosen by CV), mean over the four subjects >= 0.80. Measured
# 0.733 / 0.867 / 0.733 / 0.933 (mean 0.817); at the fixed threshold 0.6 it was 0.767, and two
# trials fewer of 60 fail it.
DECISION_MEAN_FLOOR = 0.80


def intentd(*args: str) -> subprocess.CompletedProcess:
    """An intentd command at nice 19 (set as it starts: it forks no workers of its own)."""
    with subprocess.Popen([sys.executable, "-m", "daemon", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True) as proc:
        os.setpriority(os.PRIO_PROCESS, proc.pid, 19)
        try:
            out, err = proc.communicate(timeout=1800)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def train_and_evaluate(subject: int, tmp_path: Path, grid: list[str]) -> dict:
    model = tmp_path / f"s{subject}.npz"
    # The prior of the floors below: the other subjects of S001-S004, named, so that the
    # acceptance measures the same training however many subjects the data folder holds (the
    # default, `auto`, takes every other subject there: tests/test_prior.py).
    others = [s for s in ACCEPTANCE_SUBJECTS if HAVE[s] and s != subject]
    t = intentd("train", "--dataset", "eegmmidb", "--subject", str(subject), "--runs", "3,7",
                "--data-path", str(DATA), "--out", str(model), "--prior-subjects", ",".join(map(str, others)),
                *grid)
    assert t.returncode == 0, t.stderr
    assert model.is_file() and Path(str(model) + ".report.json").is_file()
    # the prior's candidates are the named subjects, never this one
    prior = json.loads(Path(str(model) + ".report.json").read_text())["prior_cv"]
    assert prior["subjects"] == [f"S{s:03d}" for s in others]
    zenoh = ["--zenoh", "--speed", "40"] if subject == ZENOH_SUBJECT else []
    e = intentd("evaluate", "--model", str(model), "--dataset", "eegmmidb", "--subject", str(subject),
                "--runs", "11", "--data-path", str(DATA), "--json", *zenoh)
    assert e.returncode == 0, e.stderr
    assert "\r" not in e.stderr  # no progress bar in a pipe; JSON alone on stdout
    return json.loads(e.stdout)


# Through Zenoh once: the CLI's --zenoh path on real data (tests/test_service_realdata.py checks
# the daemon's decisions over Zenoh against the batch path for another model).
ZENOH_SUBJECT = 1
_RUNS: dict[int, Future] = {}
_POOL: list[ThreadPoolExecutor] = []
_ROOT: list[Path] = []


def start_in_background(items: list[pytest.Item]) -> dict[int, Future]:
    """Start the commands of the subjects that ``items`` (this module's selected tests) check
    and that are present, two at a time (each is one single-threaded process; the machine has
    two cores), at nice 19. Once per session: later calls return the same runs."""
    if not _POOL:
        pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="acceptance")
        _POOL.append(pool)
        root = Path(tempfile.mkdtemp(prefix="intentd-acceptance-"))
        _ROOT.append(root)
        for s in sorted({item.callspec.params["subject"] for item in items if hasattr(item, "callspec")}):
            if HAVE[s]:
                (root / f"s{s}").mkdir()
                _RUNS[s] = pool.submit(train_and_evaluate, s, root / f"s{s}", [])
    return _RUNS


def check(summary: dict) -> None:
    for key in ("sample_accuracy", "decision_accuracy", "n_trials", "n_predictions"):
        assert key in summary
    assert summary["n_trials"] == 15
    assert summary["n_predictions"] > 19000  # every sample after the first window
    assert sum(map(sum, summary["confusion"]["matrix"])) == summary["n_scored_samples"]
    if "zenoh" not in summary:
        return
    # The same chunks through Zenoh and a real daemon give exactly the full-speed decisions.
    z, p = summary["zenoh"], summary["published"]
    assert z["n_outputs"] == p["n_outputs"]
    assert 20000 // summary["chunk"] - 30 <= p["n_outputs"] <= 20000 // summary["chunk"]  # <= warm-up
    assert z["sample_accuracy"] == p["sample_accuracy"]
    assert z["decision_accuracy"] == p["decision_accuracy"]
    assert z["confusion"] == p["confusion"]


@pytest.fixture(scope="session")
def full_grid_runs(request):
    """The acceptance commands of the selected subjects (started by the session's collection,
    or here when this module runs on an xdist worker)."""
    yield start_in_background([item for item in request.session.items if item.module is sys.modules[__name__]])
    for pool in _POOL:
        pool.shutdown(wait=True, cancel_futures=True)
    for root in _ROOT:
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.serial  # two training processes of its own, one per core
@pytest.mark.background  # started at collection, at nice 19; checked last (tests/conftest.py)
@pytest.mark.parametrize("subject", [1, 2, 3, 4])
def test_full_grid_exact_commands(subject: int, full_grid_runs) -> None:
    if not HAVE[subject]:
        pytest.skip(f"../shared/data (EEGMMIDB S{subject:03d}) absent")
    summary = full_grid_runs[subject].result()
    check(summary)
    assert ("zenoh" in summary) == (subject == ZENOH_SUBJECT)
    print(f"S{subject:03d}", json.dumps({k: summary[k] for k in (
        "sample_accuracy", "decision_accuracy", "directive_accuracy", "false_directives_per_min")}))
    assert summary["mode"] == "self-paced" and summary["policy"] == "evidence"
    assert summary["sample_accuracy"] > SAMPLE_FLOOR[subject]
    assert summary["false_directives_per_min"] <= FALSE_CEILING[subject]
    if subject in DIRECTIVE_FLOOR:
        assert summary["directive_accuracy"] >= DIRECTIVE_FLOOR[subject]


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.serial
@pytest.mark.background
def test_mean_decision_accuracy_meets_the_issue_floor(full_grid_runs) -> None:
    """The four subjects' acceptance commands (above), their mean `decision_accuracy`."""
    if not all(HAVE.values()) or sorted(full_grid_runs) != [1, 2, 3, 4]:
        pytest.skip("needs the acceptance commands of S001-S004 (../shared/data absent or not selected)")
    got = {s: full_grid_runs[s].result()["decision_accuracy"] for s in (1, 2, 3, 4)}
    print(json.dumps(got))
    assert sum(got.values()) / 4 >= DECISION_MEAN_FLOOR
