"""The cross-subject prior (daemon.offline.prior): pooling, its CV choice, and that a subject is never its own prior."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from daemon.config import parse_config
from daemon.datasets import Event, Recording
from daemon.offline.prior import Prior, PriorError, choose_prior, eegmmidb_sources, prior_vectors

CHANNELS = ["FC3", "FC4", "C3", "CZ", "C4", "CP3", "CP4"]
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
HAVE_DATA = all((DATA / f"MNE-eegbci-data/files/eegmmidb/1.0.0/S{s:03d}/S{s:03d}R07.edf").is_file() for s in (1, 2))


def run(seed: int, amplitude: float, n_trials: int = 12, swap: bool = False, subject: str = "S000",
        rest: bool = False, fs: float = 160.0) -> Recording:
    """Cued 4 s trials after 4 s rest: a 10 Hz rhythm of ``amplitude`` on C4 (left) or C3 (right)
    over white noise of SD 5 (``swap``: the other way round, a subject the prior would mislead;
    ``rest``: the rest periods marked as rest events too), sampled at ``fs``."""
    rng = np.random.default_rng(seed)
    trial = rest_len = int(4 * fs)
    x = rng.standard_normal((n_trials * (trial + rest_len) + rest_len, len(CHANNELS))) * 5.0
    t = np.arange(len(x)) / fs
    events = []
    for k, side in enumerate(rng.permutation([0, 1] * (n_trials // 2))):
        a = rest_len + k * (trial + rest_len)
        col = CHANNELS.index("C4" if side != swap else "C3")
        x[a:a + trial, col] += amplitude * np.sin(2 * np.pi * 10 * t[a:a + trial])
        events.append(Event(a, trial, "left" if side == 0 else "right"))
        if rest:
            events.append(Event(a - rest_len, rest_len, "rest"))
    return Recording(x, fs, list(CHANNELS), events, subject, f"synthetic:{subject}:{seed}")


def engine():
    e = parse_config({}, {}).engine
    return e.model_copy(update={"dsp": e.dsp.model_copy(update={"band": (8.0, 30.0)}),
                                "classifier": e.classifier.model_copy(update={"gamma": 0.01})})


def test_pooled_rows_weigh_the_new_subject_weight_to_one():
    prior = Prior(np.ones((30, 4)), np.r_[np.zeros(15), np.ones(15)].astype(int), np.repeat([0, 1, 2], 10),
                  ("S002", "S003", "S004"), weight=3.0)
    x, y, g = np.zeros((10, 4)), np.r_[np.zeros(5), np.ones(5)].astype(int), np.repeat([0, 1], 5)
    xp, yp, gp, w = prior.pooled(x, y, g)
    assert xp.shape == (40, 4) and list(yp[:10]) == list(y)
    assert w[:10].sum() == pytest.approx(3 * w[10:].sum()) and w.mean() == pytest.approx(1.0)
    assert list(np.unique(gp[10:])) == [2, 3, 4]  # each source subject is a group after the new subject's
    with pytest.raises(ValueError, match="features"):
        prior.pooled(np.zeros((10, 5)), y, g)


@pytest.fixture(scope="module")
def weak_subject():
    """Two training runs of a subject whose rhythm barely rises above the noise."""
    return [run(1, 2.5), run(2, 2.5)]


def test_cv_takes_a_prior_that_shares_the_pattern_and_refuses_one_that_inverts_it(weak_subject):
    eng = engine()
    alike = prior_vectors([[run(10 + s, 15.0, subject=f"S{s}")] for s in range(3)], ["A", "B", "C"], eng, CHANNELS)
    inverted = prior_vectors([[run(10 + s, 15.0, swap=True, subject=f"S{s}")] for s in range(3)], ["A", "B", "C"],
                             eng, CHANNELS)
    for k in range(3):  # each source re-centred at its own mean: its tangent vectors average to 0
        xk = alike.x[alike.source == k]
        assert np.abs(xk.mean(0)).max() < 1e-6 * xk.std(0).max()
    good, bad = choose_prior(weak_subject, eng, 0.0, alike), choose_prior(weak_subject, eng, 0.0, inverted)
    own = max(np.mean(s) for (w, _), s in good.scores.items() if w is None)
    assert good.weight is not None and np.mean(good.scores[(good.weight, good.C)]) > own + 0.03, good.table()  # +0.046
    assert bad.weight is None, bad.table()
    with pytest.raises(PriorError, match="lacks the channels"):  # a source without the model's channels
        prior_vectors([[run(3, 15.0)]], ["A"], eng, [*CHANNELS, "O1"])
    # every candidate was scored on both held-out runs (leave one run out)
    assert all(len(s) == 2 for s in good.scores.values())


def test_a_model_with_the_prior_runs_live_as_its_estimator(weak_subject):
    from daemon.core.engine import features, make_tangent, model_evaluator
    from daemon.offline.decision_search import PolicyGrid
    from daemon.offline.search import SearchSpace
    from daemon.offline.training import train_subject

    sources = {f"S{s}": [run(10 + s, 15.0, subject=f"S{s}")] for s in range(3)}
    space = SearchSpace(channel_sets=("all",), windows=(320,), bands=((8.0, 30.0),), shifts=(0.0,), Cs=(1.0,),
                        gammas=(0.3,), study_point=False)
    grid = PolicyGrid(commits=(1.0,), rest_gates=(10.0,), taus=(0.5,), dwells=(0.0,), folds=3, stride=8)
    st = train_subject(weak_subject, parse_config({}, {}).engine, space, policy_grid=grid, prior_sources=sources)
    m, res = st.result.model, st.result
    cv = m.provenance["prior_cv"]
    assert cv["subjects"] == ["S0", "S1", "S2"] and cv["chosen_weight"] is not None
    assert m.provenance["prior"]["n_windows"] == cv["n_windows"] and cv["C"] == m.engine.classifier.C
    x, valid = features(res.windows.covs, "tangent", make_tangent(m))
    lr = res.windows.y < 2
    p_live = model_evaluator(m).predict_proba(x[valid & lr])[:, :2]
    p_fit = res.trained.estimator.predict_proba(x[valid & lr])
    assert np.max(np.abs(p_live / p_live.sum(1, keepdims=True) - p_fit)) < 1e-9
    # the prior's windows are in the fit: support vectors come from both subjects' windows
    pv = prior_vectors(list(sources.values()), list(sources), m.engine, list(m.channels), 0.0)
    sv = m.params["support_vectors"]
    from_prior = (np.abs(sv[:, None, :] - pv.x[None]).max(-1) < 1e-12).any(1)
    assert 0 < from_prior.sum() < len(sv)
    plain = train_subject(weak_subject, parse_config({}, {}).engine, space, policy_grid=grid).result.model
    assert "prior_cv" not in plain.provenance and "prior" not in plain.provenance


def test_the_prior_serves_the_left_right_branch_of_a_model_whose_rest_stage_has_its_own_band():
    from daemon.offline.fitting import fit_windows, labelled_from_cues, windows_of

    eng = engine()
    two = eng.model_copy(update={"dsp": eng.dsp.model_copy(update={"rest_band": (20.0, 32.0)})})
    assert len(two.branches) == 2 and two.stage_branches == ((0,), (1,))
    ws = windows_of([labelled_from_cues(r, 0.0, 0.0, 2.0) for r in (run(1, 2.5, rest=True), run(2, 2.5, rest=True))],
                    two)
    prior = prior_vectors([[run(10 + s, 15.0, subject=f"S{s}")] for s in range(3)], ["A", "B", "C"], eng, CHANNELS)
    m = fit_windows(ws, CHANNELS, two, prior=prior).model
    assert m.rest is not None and m.provenance["prior"]["n_windows"] == len(prior.y)
    sv = m.params["support_vectors"]
    assert (np.abs(sv[:, None, :] - prior.x[None]).max(-1) < 1e-12).any(1).sum() > 0


def test_a_subject_is_never_its_own_prior(weak_subject, tmp_path):
    from daemon.offline.training import train_subject

    # the training recordings themselves among the sources: refused, whatever their name
    with pytest.raises(PriorError, match="holds training recordings"):
        train_subject(weak_subject, parse_config({}, {}).engine, prior_sources={"S9": [weak_subject[0]]},
                      space=_tiny_space())
    with pytest.raises(PriorError, match="must not contain"):
        eegmmidb_sources(tmp_path, [3, 7], exclude=4, subjects=[2, 4])
    assert eegmmidb_sources(tmp_path, [3, 7], exclude=4) == {}  # an empty folder: no prior


@pytest.mark.skipif(not HAVE_DATA, reason="../shared/data (EEGMMIDB S001, S002) absent")
def test_train_cli_auto_prior_is_every_other_subject_of_the_data_path():
    from daemon.apps.train_app import add_arguments, prior_sources

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--subject", "2", "--data-path", str(DATA), "--out", "m.npz"])
    sources = prior_sources(args)
    assert "S002" not in sources and "S001" in sources
    assert all(r.source.endswith(("R03", "R07")) for rs in sources.values() for r in rs)
    assert prior_sources(p.parse_args(["--subject", "2", "--data-path", str(DATA), "--out", "m.npz",
                                       "--prior-subjects", "none"])) is None
    with pytest.raises(SystemExit, match="must not contain"):
        prior_sources(p.parse_args(["--subject", "2", "--data-path", str(DATA), "--out", "m.npz",
                                    "--prior-subjects", "1,2"]))


@pytest.mark.skipif(not HAVE_DATA, reason="../shared/data (EEGMMIDB S001, S002) absent")
def test_auto_prior_leaves_out_a_subject_whose_files_cannot_be_read(tmp_path):
    from daemon.datasets import DatasetError, eegmmidb_path

    # S001 and S003 real (S003 with S001's files), S002 a corrupt run 7: auto takes S001 and S003
    # and says S002 is out
    for s in (1, 2, 3):
        for r in (3, 7):
            dst = eegmmidb_path(tmp_path, s, r)
            dst.parent.mkdir(parents=True, exist_ok=True)
            if s == 2 and r == 7:
                dst.write_bytes(b"0       not an EDF header")
            else:
                dst.symlink_to(eegmmidb_path(DATA, 2 if s == 2 else 1, r))
    left_out: list[tuple[str, Exception]] = []
    sources = eegmmidb_sources(tmp_path, [3, 7], exclude=4, skipped=lambda n, e: left_out.append((n, e)))
    assert list(sources) == ["S001", "S003"]
    assert [n for n, _ in left_out] == ["S002"] and isinstance(left_out[0][1], DatasetError)
    assert "S002R07" in str(left_out[0][1])
    # the limit counts the subjects taken: the next one takes the unreadable one's place
    assert list(eegmmidb_sources(tmp_path, [3, 7], exclude=1, limit=1)) == ["S003"]
    # a listed subject must load
    with pytest.raises(DatasetError, match="S002R07"):
        eegmmidb_sources(tmp_path, [3, 7], subjects=[2])


def test_a_subject_recorded_at_128_hz_takes_a_160_hz_prior_and_runs_live():
    """EEGMMIDB recorded a few subjects (S088, S092, S100) at 128 Hz: the subject's runs and the
    prior's may differ in rate, and both are windowed at the model's 160 Hz."""
    from daemon.offline.evaluation import score, stream_run
    from daemon.offline.training import train_subject

    subject = [run(1, 6.0, fs=128.0, rest=True), run(2, 6.0, fs=128.0, rest=True)]
    prior = {"S005": [run(5, 6.0, subject="S005"), run(6, 6.0, subject="S005")]}
    st = train_subject(subject, engine(), space=_tiny_space(), prior_sources=prior)
    assert st.result.model.provenance["prior_cv"]["subjects"] == ["S005"]
    test = run(3, 6.0, fs=128.0)
    out = stream_run(st.result.model, test)
    assert len(out.samples.seq) == test.n_samples * 160 // 128  # the model's rate
    # measured 0.89; 0.41 when the training windows' labels ignore the recording's rate
    assert score(out.samples, test)["sample_accuracy"] > 0.8


def test_train_cli_prior_options_fail_clearly(tmp_path):
    from daemon.apps.train_app import add_arguments, prior_sources

    p = argparse.ArgumentParser()
    add_arguments(p)
    common = ["--subject", "2", "--data-path", str(tmp_path), "--out", "m.npz"]
    with pytest.raises(SystemExit, match="auto, none or subject numbers"):
        prior_sources(p.parse_args([*common, "--prior-subjects", "one,two"]))
    with pytest.raises(SystemExit, match="prior: .*S003R03"):  # a listed subject whose files are missing
        prior_sources(p.parse_args([*common, "--prior-subjects", "3"]))
    with pytest.raises(SystemExit, match="--select grid"):
        prior_sources(p.parse_args([*common, "--prior-subjects", "3", "--select", "pipelines"]))
    with pytest.raises(SystemExit, match="--prior-data-path"):
        prior_sources(p.parse_args(["--dataset", "file", "--file", "x.edf", "--out", "m.npz", "--prior-subjects", "3"]))
    assert prior_sources(p.parse_args(common)) is None  # auto on a folder without other subjects: no prior


def _tiny_space():
    from daemon.offline.search import SearchSpace

    return SearchSpace(channel_sets=("all",), windows=(320,), bands=((8.0, 30.0),), shifts=(0.0,), Cs=(1.0,),
                       gammas=(0.3,), study_point=False)


def test_the_prior_keeps_its_size_whatever_the_number_of_subjects():
    """The prior's budget of windows is shared evenly by its subjects, so pooling every subject of
    a large data folder does not grow the pooled fit."""
    eng = engine()
    sizes = {}
    for n in (2, 5):
        pv = prior_vectors([[run(10 + s, 15.0, subject=f"S{s}")] for s in range(n)], [f"S{s}" for s in range(n)],
                           eng, CHANNELS, budget=200)
        counts = np.bincount(pv.source, minlength=n)
        assert counts.tolist() == [200 // n] * n and set(pv.y.tolist()) == {0, 1}
        for k in range(n):  # still each at its own mean
            assert np.abs(pv.x[pv.source == k].mean(0)).max() < 0.25 * pv.x[pv.source == k].std(0).max()
        sizes[n] = len(pv.y)
    assert sizes == {2: 200, 5: 200}
