"""The study's analyses on held-out data, all through the engine's one implementation of the math.

Each analysis trains on the training recordings and scores window-wise on the test recordings
(windows whose newest sample lies in a cue span, every ``stride``-th window). Training labels
span ``[cue + shift, end + shift]`` (default shift 0.5 s, see docs/offline.md); every
classifier is one of :mod:`daemon.core.classifier` and is scored through its live evaluator.

- :func:`grid` (Table I): window x band,
- :func:`feature_table` (Table II): raw / covariance / tangent, with and without derivative,
- :func:`classifier_table` (Table III): svm / logreg / mlp / forest / mdm,
- :func:`region_table`: channel subsets (frontal, central, parietal, occipital, ...),
- :func:`probability_curve` (Fig. 4): mean probability of the true class around the cue.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pyriemann.geometry.mean import mean_riemann

from daemon.config.engine import ClassifierConfig, EngineConfig
from daemon.core.classifier import fit_classifier, make_evaluator
from daemon.core.engine import features, make_chain
from daemon.core.features import TangentSpace
from daemon.offline.regions import REGIONS, select
from daemon.offline.windows import all_windows, trial_blocks, window_labels, with_dsp

RAW_DECIMATE = 4  # raw windows keep every 4th sample (40 Hz) to bound the vector size


@dataclass(frozen=True)
class Setting:
    """What one analysis cell varies; the rest comes from the base engine."""

    window: int = 320
    band: tuple[float, float] = (8.0, 30.0)
    derivative: bool = True
    kind: str = "tangent"  # tangent | covariance | raw
    classifier: str = "svm"
    channels: tuple[str, ...] | None = None


def engine_of(base: EngineConfig, s: Setting) -> EngineConfig:
    e = with_dsp(base, s.window, s.band)
    return e.model_copy(update={"dsp": e.dsp.model_copy(update={"derivative": s.derivative})})


def _raw(recordings: Sequence, w, engine: EngineConfig) -> np.ndarray:
    """Flattened band-passed windows (the chain's output) ending at each window's sample."""
    out = np.empty((len(w.sample), engine.features.window // RAW_DECIMATE * recordings[0].n_channels))
    for k, rec in enumerate(recordings):
        y = make_chain(engine, rec.n_channels, rec.sfreq).process(rec.data)
        m = np.flatnonzero(w.recording == k)
        win = engine.features.window
        for i in m:
            end = int(round(w.sample[i] * engine.dsp.sfreq / rec.sfreq))
            out[i] = y[end - win + 1 : end + 1 : RAW_DECIMATE].ravel()
    return out


def _vectors(kind: str, covs: np.ndarray, tangent: TangentSpace | None, raw: np.ndarray | None) -> np.ndarray:
    if kind == "raw":
        assert raw is not None
        return raw
    x, valid = features(covs, kind, tangent)
    if not valid.all():
        raise ValueError("windows that are not positive definite")
    return x


def held_out_accuracy(
    train: Sequence, test: Sequence, base: EngineConfig, s: Setting, stride: int = 8, shift: float = 0.5
) -> float:
    """Window-wise accuracy on ``test`` (cue span) of ``s`` trained on ``train``."""
    train = [select(r, s.channels) for r in train]
    test = [select(r, s.channels) for r in test]
    engine = engine_of(base, s)
    wtr, wte = all_windows(train, engine, stride), all_windows(test, engine, stride)
    ytr, gtr = window_labels(train, wtr, -shift, shift)
    yte, _ = window_labels(test, wte, 0.0, 0.0)
    ktr, kte = ytr >= 0, yte >= 0
    tangent = TangentSpace(mean_riemann(wtr.covs[ktr])) if s.kind == "tangent" else None
    raw_tr = _raw(train, wtr, engine)[ktr] if s.kind == "raw" else None
    raw_te = _raw(test, wte, engine)[kte] if s.kind == "raw" else None
    xtr = _vectors(s.kind, wtr.covs[ktr], tangent, raw_tr)
    xte = _vectors(s.kind, wte.covs[kte], tangent, raw_te)
    gamma = 0.3 / (xtr.shape[1] * xtr.var())
    cfg = ClassifierConfig(kind=s.classifier, C=1.0, gamma=float(gamma))
    trained = fit_classifier(cfg, xtr, ytr[ktr], trial_blocks(gtr[ktr], 6), covs=wtr.covs[ktr])
    ev = make_evaluator(s.classifier, trained.params)
    p = ev.predict_proba(wte.covs[kte] if ev.input_kind == "matrix" else xte)
    return float(np.mean(np.argmax(p, axis=1) == yte[kte]))


WINDOWS = (160, 320, 480)
BANDS = ((5.0, 15.0), (8.0, 13.0), (13.0, 30.0), (8.0, 30.0), (5.0, 30.0))


def grid(train, test, base, channels, windows=WINDOWS, bands=BANDS, progress=None, stride: int = 8) -> dict:
    """Table I: accuracy for each window (rows) x band (columns)."""
    table = {}
    for i, w in enumerate(windows):
        for j, b in enumerate(bands):
            table[(w, b)] = held_out_accuracy(train, test, base, Setting(window=w, band=b, channels=channels), stride)
            if progress:
                progress(f"Table I {w} x {b[0]:g}-{b[1]:g}", i * len(bands) + j + 1, len(windows) * len(bands))
    return table


def feature_table(train, test, base, channels, progress=None, stride: int = 8) -> dict:
    """Table II: raw / covariance / tangent, with and without derivative."""
    cells = [(k, d) for k in ("raw", "covariance", "tangent") for d in (False, True)]
    out = {}
    for i, (k, d) in enumerate(cells):
        out[(k, d)] = held_out_accuracy(train, test, base, Setting(kind=k, derivative=d, channels=channels), stride)
        if progress:
            progress(f"Table II {k} derivative={d}", i + 1, len(cells))
    return out


def classifier_table(train, test, base, channels, progress=None, stride: int = 8) -> dict:
    """Table III: every classifier of :mod:`daemon.core.classifier` on tangent vectors (MDM on matrices)."""
    kinds = ("svm", "logreg", "mlp", "forest", "mdm")
    out = {}
    for i, k in enumerate(kinds):
        out[k] = held_out_accuracy(train, test, base, Setting(classifier=k, channels=channels), stride)
        if progress:
            progress(f"Table III {k}", i + 1, len(kinds))
    return out


def region_table(
    train, test, base, sets: dict[str, tuple[str, ...] | None] | None = None, progress=None, stride: int = 8
) -> dict:
    """Accuracy per channel subset (the study's four regions by default)."""
    sets = sets or dict(REGIONS)
    out = {}
    for i, (name, chans) in enumerate(sets.items()):
        out[name] = held_out_accuracy(train, test, base, Setting(channels=chans), stride)
        if progress:
            progress(f"regions {name}", i + 1, len(sets))
    return out


def probability_curve(p_right: np.ndarray, seq: np.ndarray, recording, before_s: float = 2.0,
                      after_s: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Fig. 4: mean probability of the true class vs time from each left/right cue.

    ``p_right``/``seq`` are per-sample outputs of a streaming run on ``recording``. Returns
    (times (T,), mean probability (T,)) averaged over trials (NaN where no trial has a value).
    """
    fs = recording.sfreq
    grid_ = np.arange(-int(before_s * fs), int(after_s * fs))
    by_seq = np.full(recording.n_samples, np.nan)
    by_seq[np.clip(seq, 0, recording.n_samples - 1)] = p_right
    rows = []
    for e in recording.events:
        if e.label not in ("left", "right"):
            continue
        idx = e.onset + grid_
        ok = (idx >= 0) & (idx < recording.n_samples)
        row = np.full(len(grid_), np.nan)
        p = by_seq[idx[ok]]
        row[ok] = p if e.label == "right" else 1.0 - p
        rows.append(row)
    return grid_ / fs, _nanmean(np.array(rows))


def _nanmean(a: np.ndarray) -> np.ndarray:
    n = np.isfinite(a).sum(axis=0)
    s = np.where(np.isfinite(a), a, 0.0).sum(axis=0)
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


# -- the rejection/commit operating curve ----------------------------------------------------

COMMIT_LEVELS = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)


def stream_probabilities(model, recording, chunk: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, [p_left, p_right], p_rest) of every output of the live engine over a recording."""
    from daemon.core.engine import StreamEngine

    eng = StreamEngine(model, recording.sfreq)
    outs = [eng.process(recording.data[a : a + chunk]) for a in range(0, recording.n_samples, chunk)]
    t = np.concatenate([o.t for o in outs])
    p = np.concatenate([o.proba for o in outs])
    pr = np.concatenate([o.p_rest if o.p_rest is not None else np.zeros(o.n) for o in outs])
    return t, p, pr


def replayed_outcomes(model, recording, streamed: tuple[np.ndarray, np.ndarray, np.ndarray],
                      decision=None) -> dict:
    """Self-paced outcomes of the evidence policy (the live code, ``decision``'s levels, default
    the model's) replayed over ``streamed`` = :func:`stream_probabilities` of ``recording``."""
    from daemon.core.decision import EvidencePolicy, effective
    from daemon.offline.outcomes import Event, recording_outcomes

    t, p, pr = streamed
    d = effective(decision or model.engine.decision)
    pol = EvidencePolicy(model.engine.dsp.sfreq, d.tau_s, d.reject, d.commit, d.dwell_s, d.refractory_s, d.rest_gate)
    return recording_outcomes([Event(float(t[i]), side) for i, side in pol.commits(p, pr)], recording)


def operating_curve(model, recording, commits: Sequence[float] = COMMIT_LEVELS, reject_ratio: float = 0.3,
                    chunk: int = 16, streamed: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> list[dict]:
    """Self-paced directive accuracy and false directives per minute for each commit level.

    The recording streams once through the live engine (or ``streamed`` gives its
    :func:`stream_probabilities`); the evidence policy (the live code, the model's other levels)
    then replays its probabilities at each commit level, with the rejection level at
    ``reject_ratio`` x commit (as the training's search).
    """
    from daemon.core.decision import effective

    streamed = streamed or stream_probabilities(model, recording, chunk)
    d = effective(model.engine.decision)
    out = []
    for c in commits:
        o = replayed_outcomes(model, recording, streamed, d.model_copy(update={"commit": c, "reject": reject_ratio * c}))
        out.append({"commit": float(c), "directive_accuracy": o["directive_accuracy"],
                    "false_directives_per_min": o["false_directives_per_min"]})
    return out
