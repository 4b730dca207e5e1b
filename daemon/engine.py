"""The per-stream engine: DSP -> incremental covariance -> features -> classifier -> decision.

Pure math with state (no I/O, no clocks). The live daemon, the evaluation and the training
all go through the same objects: training calls :func:`batch_covariances` (the streaming
objects fed a whole recording) and :func:`features`; the live path calls
:meth:`StreamEngine.process` chunk by chunk.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from daemon.classifier import make_evaluator
from daemon.config.engine import DecisionConfig, EngineConfig
from daemon.decision import DecisionOutput, DecisionStage
from daemon.dsp import SignalChain
from daemon.features import SlidingCovariance, TangentSpace, regularize, upper
from daemon.model import Model

FLAT_RATIO = 1e-6  # a channel whose variance is below this fraction of the mean is flat (dead)


def make_chain(engine: EngineConfig, n_channels: int, fs_in: float) -> SignalChain:
    d = engine.dsp
    return SignalChain(n_channels, fs_in, d.sfreq, tuple(d.band), d.order, d.derivative)


def make_covariance(engine: EngineConfig, n_channels: int) -> SlidingCovariance:
    f = engine.features
    return SlidingCovariance(n_channels, f.window, f.refresh_every)


def finite_runs(x: np.ndarray) -> Iterator[tuple[int, int, bool]]:
    """(start, stop, finite) runs of rows of ``x``."""
    ok = np.all(np.isfinite(x), axis=1)
    if ok.size == 0:
        return
    edges = np.flatnonzero(np.diff(ok.astype(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [ok.size]])
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        yield int(a), int(b), bool(ok[a])


def batch_covariances(
    data: np.ndarray, fs_in: float, engine: EngineConfig, stride: int = 1, chunk: int = 1024
) -> tuple[np.ndarray, np.ndarray]:
    """Regularised covariances of every ``stride``-th complete window of a recording.

    ``data`` (n_samples, n_channels) at ``fs_in``. Returns (covs (K, n, n), index (K,)) where
    ``index`` is the sample (at the model rate) that ends each window. Same code as the live path.
    Non-finite rows restart the signal chain (as in the live path).
    """
    n = data.shape[1]
    chain, cov = make_chain(engine, n, fs_in), make_covariance(engine, n)
    out, idx = [], []
    t = 0  # output sample counter at the model rate
    for a, b, finite in finite_runs(data):
        if not finite:
            chain.reset()
            cov.reset()
            continue
        for s in range(a, b, chunk):
            y = chain.process(data[s : min(b, s + chunk)])
            c, complete = cov.update(y)
            pos = t + np.arange(len(y))
            keep = complete & (pos % stride == 0)
            out.append(c[keep])
            idx.append(pos[keep])
            t += len(y)
    covs = np.concatenate(out) if out else np.zeros((0, n, n))
    return regularized(covs, engine), (np.concatenate(idx) if idx else np.zeros(0, dtype=np.int64))


def regularized(covs: np.ndarray, engine: EngineConfig) -> np.ndarray:
    f = engine.features
    return regularize(covs, f.regularization, f.eps, f.shrinkage)


def degenerate(covs: np.ndarray) -> np.ndarray:
    """Windows with a flat channel (dead electrode) or a non-finite entry."""
    diag = np.diagonal(covs, axis1=-2, axis2=-1)
    finite = np.all(np.isfinite(covs.reshape(len(covs), -1)), axis=1)
    mean = np.where(finite, diag.mean(axis=-1), 1.0)
    return ~finite | np.any(diag <= FLAT_RATIO * mean[:, None], axis=-1) | (mean <= 0)


def features(covs: np.ndarray, kind: str, tangent: TangentSpace | None) -> tuple[np.ndarray, np.ndarray]:
    """Feature vectors of regularised covariances and a validity mask."""
    if kind == "covariance":
        return upper(covs), np.ones(len(covs), dtype=bool)
    if tangent is None:
        raise ValueError("tangent features need a reference")
    return tangent.transform(covs)


@dataclass
class ChunkResult:
    """Per model-rate sample of one chunk: probabilities (NaN when abstaining) and decisions."""

    proba: np.ndarray  # (m, 2)
    decisions: list[DecisionOutput]
    index: np.ndarray  # (m,) input-sample position (within the chunk) of the newest input used

    @property
    def n(self) -> int:
        return len(self.decisions)


@dataclass
class EngineCounters:
    predictions: int = 0
    abstained: dict[str, int] = field(default_factory=dict)
    nonfinite_samples: int = 0
    flat_windows: int = 0
    not_spd_windows: int = 0

    def abstain(self, reason: str, k: int = 1) -> None:
        self.abstained[reason] = self.abstained.get(reason, 0) + k


class StreamEngine:
    """Stateful engine of one stream (channels already in the model's order, microvolts).

    ``process(x)`` takes (B, n) samples at ``fs_in`` and returns one prediction and one
    decision per output sample at the model rate (160 per second).
    """

    def __init__(
        self, model: Model, fs_in: float, decision: DecisionConfig | None = None, fast: bool = False
    ) -> None:
        self.model = model
        self.engine = model.engine
        self.fs_in = fs_in
        n = model.n_channels
        self.chain = make_chain(self.engine, n, fs_in)
        self.cov = make_covariance(self.engine, n)
        self.tangent = TangentSpace(model.reference) if self.engine.features.kind == "tangent" else None
        self.evaluator = make_evaluator(model.classifier, model.params, fast=fast)
        d = decision or self.engine.decision
        self.stage = DecisionStage(d.threshold, d.queue, d.majority)
        self.counters = EngineCounters()

    def reset(self) -> None:
        """Start over (after a gap): the window refills before predictions resume."""
        self.chain.reset()
        self.cov.reset()
        self.stage.reset()

    def replace_decision(self, decision: DecisionConfig) -> None:
        """New threshold/queue (config reload) without losing the signal state."""
        self.stage = DecisionStage(decision.threshold, decision.queue, decision.majority)

    def predict_covs(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, n, n) window covariances -> (K, 2) proba, valid mask, flat mask.

        Flat channels are judged before regularisation (the ridge would hide a dead electrode).
        """
        proba = np.full((len(raw), 2), np.nan)
        flat = degenerate(raw)
        covs = regularized(raw, self.engine)
        ok = ~flat
        if not ok.any():
            return proba, ok, flat
        if self.evaluator.input_kind == "matrix":
            c = covs[ok]
            valid = np.linalg.eigvalsh(c)[:, 0] > 0
            sel = np.flatnonzero(ok)[valid]
            if sel.size:
                proba[sel] = self.evaluator.predict_proba(c[valid])
        else:
            x, valid = features(covs[ok], self.engine.features.kind, self.tangent)
            sel = np.flatnonzero(ok)[valid]
            if sel.size:
                proba[sel] = self.evaluator.predict_proba(x[valid])
        good = np.zeros(len(covs), dtype=bool)
        good[sel] = True
        return proba, good, flat

    def process(self, x: np.ndarray) -> ChunkResult:
        x = np.asarray(x, dtype=np.float64)
        probas, decisions, index = [], [], []
        for a, b, finite in finite_runs(x):
            if not finite:
                self.counters.nonfinite_samples += b - a
                self.reset()
                continue
            y = self.chain.process(x[a:b])
            if len(y) == 0:
                continue
            covs, complete = self.cov.update(y)
            proba = np.full((len(y), 2), np.nan)
            good = np.zeros(len(y), dtype=bool)
            flat = np.zeros(len(y), dtype=bool)
            if complete.any():
                p, g, fl = self.predict_covs(covs[complete])
                proba[complete], good[complete], flat[complete] = p, g, fl
            self.counters.flat_windows += int(flat.sum())
            self.counters.not_spd_windows += int((complete & ~good & ~flat).sum())
            for i in range(len(y)):
                if not complete[i]:
                    out = self.stage.step(None, "warmup")
                elif not good[i]:
                    out = self.stage.step(None, "invalid_window")
                else:
                    out = self.stage.step(proba[i])
                    self.counters.predictions += 1
                if out.reason in ("warmup", "invalid_window"):
                    self.counters.abstain(out.reason)
                decisions.append(out)
            probas.append(proba)
            # Newest input sample behind each output: exact at pass-through, else the run's last.
            index.append(np.arange(a, b) if self.chain.resampler.passthrough else np.full(len(y), b - 1))
        return ChunkResult(
            proba=np.concatenate(probas) if probas else np.zeros((0, 2)),
            decisions=decisions,
            index=np.concatenate(index) if index else np.zeros(0, dtype=np.int64),
        )
