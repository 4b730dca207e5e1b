"""Directives: one per commit, none in the refractory period; cued mode one per cue and nothing else."""

import numpy as np
import pytest

from daemon.config.engine import DecisionConfig
from daemon.core.decision import DecisionPolicy, EvidencePolicy, Reason, Side, cue_kind
from daemon.core.engine import StreamEngine
from tests.tiny_model import synthetic, tiny_model

FS = 160.0


def feed(policy, p_right, p_rest=0.0, t0=0.0):
    """Step a policy through constant-probability samples; return the directives."""
    out = []
    for k, pr in enumerate(np.broadcast_to(p_right, np.shape(p_right))):
        rest = p_rest if np.isscalar(p_rest) else p_rest[k]
        _, d = policy.step(np.array([1 - pr, pr]), rest, None, k, t0 + k / FS)
        out.extend(d)
    return out


def test_evidence_commits_once_per_rise_and_not_in_refractory():
    cfg = DecisionConfig(policy="evidence", tau_s=0.25, reject=0.3, commit=1.0, rest_gate=10.0, dwell_s=0.2,
                         refractory_s=2.0)
    pol = DecisionPolicy(cfg, FS, has_rest=True)
    # 3 s of a confident right intention: one directive, not one per sample.
    d = feed(pol, np.full(480, 0.95))
    assert [x.side for x in d] == [Side.RIGHT]
    assert d[0].evidence >= 1.0 and d[0].rise_s >= 0.2 and d[0].probability == pytest.approx(0.95)
    # Rest drains the evidence (the side re-arms); a left intention after the refractory period
    # (2 s after the commit near 0.3 s) commits once.
    d2 = feed(pol, np.full(160, 0.5), p_rest=0.95)
    assert d2 == []
    d3 = feed(pol, np.full(480, 0.05))
    assert [x.side for x in d3] == [Side.LEFT]


def test_refractory_blocks_a_second_commit():
    cfg = DecisionConfig(policy="evidence", tau_s=0.1, reject=0.3, commit=1.0, rest_gate=10.0, dwell_s=0.0,
                         refractory_s=5.0)
    pol = DecisionPolicy(cfg, FS, has_rest=True)
    # Right, rest, left within 5 s: the left rise comes inside the refractory period.
    seq = np.concatenate([np.full(160, 0.95), np.full(80, 0.5), np.full(320, 0.05)])
    rest = np.concatenate([np.zeros(160), np.full(80, 0.99), np.zeros(320)])
    d = feed(pol, seq, rest)
    assert [x.side for x in d] == [Side.RIGHT]
    # The same stream with a short refractory period commits both.
    cfg2 = cfg.model_copy(update={"refractory_s": 0.5})
    d = feed(DecisionPolicy(cfg2, FS, has_rest=True), seq, rest)
    assert [x.side for x in d] == [Side.RIGHT, Side.LEFT]


def test_rest_probability_drains_evidence():
    # A confident side with a high p(rest): the side evidence stays below commit, and the rest
    # gate holds it back even at a low commit level.
    for commit, gate in ((1.0, 10.0), (0.2, 0.0)):
        ev = EvidencePolicy(FS, tau_s=0.25, reject=0.1, commit=commit, dwell_s=0.0, refractory_s=0.0, rest_gate=gate)
        for k in range(320):
            _, d = ev.step(np.array([0.02, 0.98]), 0.9, None, k, None)
            assert d is None
    # The same probabilities without rest commit at once.
    ev = EvidencePolicy(FS, tau_s=0.25, reject=0.1, commit=1.0, dwell_s=0.0, refractory_s=0.0, rest_gate=0.0)
    got = [ev.step(np.array([0.02, 0.98]), 0.05, None, k, None)[1] for k in range(320)]
    assert [d.side for d in got if d is not None] == [Side.RIGHT]


def test_abstentions_age_evidence_out():
    ev = EvidencePolicy(FS, tau_s=0.25, reject=0.0, commit=1.0, dwell_s=0.0, refractory_s=0.0)
    for k in range(160):
        ev.step(np.array([0.02, 0.98]), 0.0, None, k, None)
    high = ev.e
    for k in range(160):
        out, d = ev.step(None, 0.0, Reason.ARTIFACT, k, None)
        assert d is None and out.reason == "artifact"
    assert 0 < ev.e < 0.05 * high


def test_batch_commits_equal_the_live_steps():
    """The offline searches' batch replay commits where the live steps do, with the same state,
    in one call or several (each continues from the state the last left)."""
    rng = np.random.default_rng(3)
    n = 4000
    # Slow drifts of intention and rest with noise, and runs of abstentions.
    p_right = np.clip(0.5 + 0.45 * np.sin(np.arange(n) / 170.0) + rng.normal(0, 0.15, n), 0.0, 1.0)
    p_rest = np.clip(0.5 + 0.5 * np.cos(np.arange(n) / 90.0) + rng.normal(0, 0.1, n), 0.0, 1.0)
    p = np.column_stack([1.0 - p_right, p_right])
    p[rng.random(n) < 0.02] = np.nan
    p[1200:1300] = np.nan
    state = ("e", "r", "n", "armed", "held", "rise", "last_commit", "ready")
    levels = [(0.4, 0.5, 0.0, 0.1, 1.0), (0.8, 0.5, 1.0, 0.1, 1.0), (1.5, 0.5, np.inf, 0.1, 1.0),
              (0.6, 1.0, np.inf, 0.0, 0.0), (0.6, 0.0, 0.5, 0.25, 3.0), (0.3, 0.3, np.inf, 0.0, 0.5)]
    for commit, ratio, gate, dwell, refractory in levels:
        args = dict(tau_s=0.3, reject=ratio * commit, commit=commit, dwell_s=dwell, refractory_s=refractory,
                    rest_gate=gate)
        live, batch, pieces = EvidencePolicy(FS, **args), EvidencePolicy(FS, **args), EvidencePolicy(FS, **args)
        stepped = []
        for k in range(n):
            ok = bool(np.isfinite(p[k, 0]))
            _, d = live.step(p[k] if ok else None, float(p_rest[k]), None if ok else Reason.INVALID_WINDOW, k, None)
            if d is not None:
                stepped.append((k, d.side))
        assert len(stepped) >= 3  # the stream commits, so the comparison means something
        assert batch.commits(p, p_rest) == stepped
        assert [getattr(batch, k) for k in state] == [getattr(live, k) for k in state]
        cuts = [0, 1, 517, 1250, 1251, 2900, n]
        got = [(a + j, side) for a, b in zip(cuts[:-1], cuts[1:], strict=True)
               for j, side in pieces.commits(p[a:b], p_rest[a:b])]
        assert got == stepped
        assert [getattr(pieces, k) for k in state] == [getattr(live, k) for k in state]


def test_cue_vocabulary():
    assert cue_kind("go") == "go" and cue_kind("LEFT") == "left" and cue_kind("right") == "right"
    assert cue_kind("rest") is None and cue_kind("T0") is None


@pytest.mark.parametrize("policy", ["evidence", "study"])
def test_cued_mode_one_directive_per_cue_and_nothing_else(policy):
    model = tiny_model("svm")
    data = synthetic(n_trials=8, seed=3)
    cfg = DecisionConfig(policy=policy, mode="cued", cue_span_s=(0.5, 2.0))
    eng = StreamEngine(model, 160.0, cfg)
    onsets = [int(np.flatnonzero(data.trials == k)[0]) for k in range(8)]
    cues = {a: ("left" if data.labels[a] == 0 else "right") for a in onsets}
    got, n = [], 0
    for a in range(0, len(data.data), 16):
        for c in [c for c in cues if a <= c < a + 16]:
            assert eng.cue(cues[c], c / 160.0)
        assert not eng.cue("rest", a / 160.0)  # rest markers are no cues
        r = eng.process(data.data[a : a + 16], t0=a / 160.0)
        for d in r.directives:
            # issued by the first output past the span's end, never later
            assert r.t[d.position] > d.t_cue + 2.0
            assert d.position == 0 or r.t[d.position - 1] <= d.t_cue + 2.0
        got.extend(r.directives)
        n += r.n
    assert [d.cue for d in got] == [cues[c] for c in onsets]
    assert [d.t_cue for d in got] == [c / 160.0 for c in onsets]
    # The synthetic trials are easy: the answers name the cued side.
    assert sum(d.side == d.cue for d in got) >= 7


@pytest.mark.parametrize(("rule", "side"), [("mean_log_odds", Side.RIGHT), ("vote", Side.LEFT)])
def test_cue_rule_answers_by_log_odds_or_by_vote(rule, side):
    # In the span: a quarter of the samples very sure of right, the rest slightly favouring left.
    cfg = DecisionConfig(policy="evidence", mode="cued", cue_span_s=(0.0, 1.0), cue_rule=rule)
    pol = DecisionPolicy(cfg, FS, has_rest=True)
    assert pol.cue("go", 0.0)
    p = np.where(np.arange(200) % 4 == 0, 0.99, 0.4)
    d = feed(pol, p)
    assert [x.side for x in d] == [side]
    want = np.mean(np.log(p[:161] / (1 - p[:161]))) if rule == "mean_log_odds" else 1 - 2 * np.mean(p[:161] > 0.5)
    assert d[0].evidence == pytest.approx(abs(want))


def test_self_paced_study_directives_on_label_change():
    model = tiny_model("svm")
    data = synthetic(n_trials=6, seed=7)
    eng = StreamEngine(model, 160.0)
    labels, dirs = [], []
    for a in range(0, len(data.data), 16):
        r = eng.process(data.data[a : a + 16])
        before = len(labels)
        labels.extend(o.label for o in r.decisions)
        for d in r.directives:
            k = before + d.position
            assert labels[k] == d.side and k > 0 and labels[k - 1] != d.side
        dirs.extend(r.directives)
    runs = sum(1 for i, lab in enumerate(labels) if lab != "none" and (i == 0 or labels[i - 1] != lab))
    assert len(dirs) == runs > 0


def test_output_times_follow_t0_or_count_input_samples():
    model = tiny_model("svm")
    x = synthetic(n_trials=2, seed=1).data[:800]
    offline, live = StreamEngine(model, 160.0), StreamEngine(model, 160.0)
    assert not offline.cue("left", 1.0)  # self-paced: markers are no cues
    for a in range(0, 800, 50):
        r = offline.process(x[a : a + 50])
        np.testing.assert_allclose(r.t, (a + r.index) / 160.0, rtol=0, atol=1e-12)
        s = live.process(x[a : a + 50], t0=1000.0 + a / 160.0)
        np.testing.assert_allclose(s.t, 1000.0 + (a + s.index) / 160.0, rtol=0, atol=1e-9)
        assert [d.side for d in s.directives] == [d.side for d in r.directives]


def test_unset_threshold_and_levels_are_the_models_else_the_defaults():
    """``null`` in the config takes the model's own (CV-chosen) threshold and levels; a set value
    wins; with neither, the built-in defaults (the study's delta 0.6)."""
    model = DecisionConfig(threshold=0.55, commit=0.75, cue_span_s=(0.0, 4.0))
    pol = DecisionPolicy(DecisionConfig(), FS, has_rest=True, model_decision=model)
    assert (pol.stage.threshold, pol.config.commit, pol.span) == (0.55, 0.75, (0.0, 4.0))
    pol = DecisionPolicy(DecisionConfig(threshold=0.7), FS, has_rest=True, model_decision=model)
    assert (pol.stage.threshold, pol.config.commit) == (0.7, 0.75)
    pol = DecisionPolicy(DecisionConfig(), FS, has_rest=False)
    assert (pol.stage.threshold, pol.config.commit, pol.span) == (0.6, 1.0, (0.5, 2.0))
