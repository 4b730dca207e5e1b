"""The per-stream engine: DSP -> incremental covariance -> features -> classifier -> decision.

Pure math with state (no I/O, no clocks). The live daemon, the evaluation and the training
all go through the same objects: training calls :func:`batch_covariances` (the streaming
objects fed a whole recording) and :func:`features`; the live path calls
:meth:`StreamEngine.process` chunk by chunk.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from daemon.config.adaptation import AdaptationConfig, ArtifactConfig
from daemon.config.engine import DecisionConfig, EngineConfig
from daemon.core.adaptation import LiveAdaptation
from daemon.core.classifier import make_evaluator
from daemon.core.classifier.staged import TwoStageEvaluator
from daemon.core.decision import DecisionOutput, DecisionPolicy, Directive, Reason
from daemon.core.dsp import SignalChain
from daemon.core.dsp.bank import ChainBank
from daemon.core.features import (
    IncrementalTangent,
    SlidingCovariance,
    TangentSpace,
    positive_definite,
    regularize,
    ridge,
    upper,
)
from daemon.core.features.filterbank import (
    CovarianceBank,
    TangentBank,
    branch_columns,
    branch_sources,
)
from daemon.core.model import Model

FLAT_RATIO = 1e-6  # a channel whose variance is below this fraction of the mean is flat (dead)


def make_chain(engine: EngineConfig, n_channels: int, fs_in: float) -> SignalChain | ChainBank:
    """The stream's DSP: one chain, or a filter bank (output (m, n_bands, n)) when the engine
    has several branches."""
    d = engine.dsp
    if is_bank(engine):
        return ChainBank(n_channels, fs_in, d.sfreq, d.bands, d.order, d.derivative)
    return SignalChain(n_channels, fs_in, d.sfreq, tuple(d.band), d.order, d.derivative)


def make_covariance(engine: EngineConfig, n_channels: int) -> SlidingCovariance | CovarianceBank:
    f = engine.features
    if is_bank(engine):
        branches = engine.branches
        return CovarianceBank(n_channels, [w for _, w in branches], branch_sources(engine.dsp.bands, branches),
                              f.refresh_every)
    return SlidingCovariance(n_channels, f.window, f.refresh_every)


def is_bank(engine: EngineConfig) -> bool:
    """Several (band, window) branches: covariances are (n_branches, n, n) stacks."""
    return len(engine.branches) > 1


def make_tangent(model: Model) -> TangentSpace | TangentBank | None:
    """The model's tangent projection: at its reference, or one per branch of a filter bank."""
    if model.engine.features.kind != "tangent":
        return None
    return TangentBank(model.reference) if is_bank(model.engine) else TangentSpace(model.reference)


def model_evaluator(model: Model, fast: bool = False):
    """The model's classifier, or its two stages (rest, then left/right), each on its own branches' columns."""
    intent = make_evaluator(model.classifier, model.params, fast=fast)
    if model.rest is None:
        return intent
    n, nb = model.n_channels, len(model.engine.branches)
    own, rest = model.engine.stage_branches
    return TwoStageEvaluator(intent, make_evaluator(model.rest.classifier, model.rest.params, fast=fast),
                             branch_columns(n, own, nb), branch_columns(n, rest, nb))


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
    With a filter bank (:func:`is_bank`) covs are (K, n_branches, n, n) stacks.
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
            pos = t + np.arange(len(y))
            on_stride = pos % stride == 0
            c, complete = cov.update(y, None if stride == 1 else on_stride)
            out.append(c[complete])
            idx.append(pos[on_stride][complete])
            t += len(y)
    stack = (len(engine.branches),) if is_bank(engine) else ()
    covs = np.concatenate(out) if out else np.zeros((0, *stack, n, n))
    return regularized(covs, engine), (np.concatenate(idx) if idx else np.zeros(0, dtype=np.int64))


def regularized(covs: np.ndarray, engine: EngineConfig) -> np.ndarray:
    f = engine.features
    return regularize(covs, f.regularization, f.eps, f.shrinkage)


def degenerate(covs: np.ndarray) -> np.ndarray:
    """Windows with a flat channel (dead electrode) or a non-finite entry (a filter-bank stack
    (K, n_branches, n, n) is degenerate when any of its branches is)."""
    if covs.ndim == 4:
        return degenerate(covs.reshape(-1, *covs.shape[-2:])).reshape(covs.shape[:2]).any(axis=1)
    diag = np.diagonal(covs, axis1=-2, axis2=-1)
    finite = np.all(np.isfinite(covs.reshape(len(covs), -1)), axis=1)
    mean = np.where(finite, diag.mean(axis=-1), 1.0)
    return ~finite | np.any(diag <= FLAT_RATIO * mean[:, None], axis=-1) | (mean <= 0)


def features(covs: np.ndarray, kind: str, tangent: TangentSpace | TangentBank | None) -> tuple[np.ndarray, np.ndarray]:
    """Feature vectors of regularised covariances and a validity mask."""
    if kind == "covariance":
        return upper(covs), np.ones(len(covs), dtype=bool)
    if tangent is None:
        raise ValueError("tangent features need a reference")
    return tangent.transform(covs)


@dataclass
class ChunkResult:
    """Per model-rate sample of one chunk: probabilities (NaN when abstaining) and decisions.

    ``proba`` is [p_left, p_right] given an intention; ``p_rest`` p(rest) for a model with a rest
    stage (None without one); ``t`` the time of each output's newest input sample (the chunk's
    ``t0`` clock, or input samples / fs_in offline); ``directives`` the commits of this chunk.
    """

    proba: np.ndarray  # (m, 2)
    decisions: list[DecisionOutput]
    index: np.ndarray  # (m,) input-sample position (within the chunk) of the newest input used
    directives: list[Directive] = field(default_factory=list)
    t: np.ndarray | None = None  # (m,)
    p_rest: np.ndarray | None = None  # (m,)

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

    ``artifact`` / ``adaptation`` override the model's ``engine.artifact`` / ``engine.adaptation``
    (every branch gets its own potato and reference). With both disabled the live path is the
    plain engine's, bit for bit. Their state lives in ``self.live``, which travels with
    ``self.cov``: an engine given another engine's ``cov`` (a model hot reload keeping the
    signal state) adopts that state only when the model (``model_id``) and these settings are
    the same; otherwise it starts afresh.
    """

    def __init__(
        self, model: Model, fs_in: float, decision: DecisionConfig | None = None, fast: bool = False,
        *, artifact: ArtifactConfig | None = None, adaptation: AdaptationConfig | None = None,
    ) -> None:
        self.model = model
        self.engine = model.engine
        self.fs_in = fs_in
        n = model.n_channels
        art = artifact if artifact is not None else self.engine.artifact
        ada = adaptation if adaptation is not None else self.engine.adaptation
        self.evaluator = model_evaluator(model, fast=fast)  # with a rest stage, p(rest) too
        self.live: LiveAdaptation | None = None
        if art.enabled or ada.enabled:
            refused = self.engine.adaptation_refusal(art, ada)
            if refused:
                raise ValueError(refused)
            self.live = LiveAdaptation(model.reference, model.channels, model.model_id, art, ada,
                                       self.engine.dsp.sfreq)
        self.chain = make_chain(self.engine, n, fs_in)
        self.cov = make_covariance(self.engine, n)
        self.tangent = make_tangent(model)
        f = self.engine.features
        self.incremental = (
            IncrementalTangent(self.tangent, f.window, ridge(np.eye(n)[None], f.regularization, f.eps, f.shrinkage)[0],
                               f.eig_refresh_every)
            if fast and isinstance(self.tangent, TangentSpace) and self.live is None and f.eig_refresh_every > 1
            and self.evaluator.input_kind == "vector" else None
        )
        self.cov.record_factors = self.incremental is not None
        self.n_outputs = int(getattr(self.evaluator, "n_outputs", 2))  # 3: [p_left, p_right, p_rest]
        self.has_rest = self.n_outputs == 3
        self.policy = DecisionPolicy(decision or self.engine.decision, self.engine.dsp.sfreq, self.has_rest,
                                     self.engine.decision)
        self.counters = EngineCounters()
        self.samples_in = 0  # input samples seen (the offline clock when process() gets no t0)
        # Observer of every directive as it is issued (evaluation, recording); must not block.
        self.on_directive: Callable[[Directive], None] | None = None

    @property
    def cov(self) -> SlidingCovariance:
        return self._cov

    @cov.setter
    def cov(self, cov: SlidingCovariance) -> None:
        self._cov = cov
        cov.record_factors = getattr(self, "incremental", None) is not None
        if self.live is None:
            return
        old = getattr(cov, "live_adaptation", None)
        if isinstance(old, LiveAdaptation) and old.matches(self.model.model_id, self.live.artifact,
                                                           self.live.adaptation):
            self.live = old
        cov.live_adaptation = self.live

    def reset(self) -> None:
        """Start over (after a gap): the window refills before predictions resume."""
        self.chain.reset()
        self.cov.reset()
        self.policy.reset()

    @property
    def stage(self):
        """The study's threshold/queue/majority stage (kept for readers of its votes)."""
        return self.policy.stage

    def replace_decision(self, decision: DecisionConfig) -> None:
        """New decision settings (config reload) without losing the signal state or the cues
        waiting for an answer (dropped if the new settings are not cued)."""
        pending = self.policy.pending_cues()
        self.policy = DecisionPolicy(decision, self.engine.dsp.sfreq, self.has_rest, self.engine.decision)
        self.take_cues(pending)

    def pending_cues(self) -> list[tuple[float, str]]:
        """Cued mode: the cues registered and not yet answered, as (t, label)."""
        return self.policy.pending_cues()

    def take_cues(self, pending: list[tuple[float, str]]) -> None:
        """Take over the :meth:`pending_cues` of the policy or engine this one replaces."""
        for t, label in pending:
            self.cue(label, t)

    def cue(self, label: str, t: float) -> bool:
        """Cued mode: a cue marker at source time ``t`` (see :class:`~daemon.core.decision.DecisionPolicy`).

        Returns whether it counts as a cue (``go``/``left``/``right`` in cued mode); its directive
        comes out of the :meth:`process` call that passes the end of its span.
        """
        return self.policy.cue(label, t)

    def predict_covs(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, n, n) window covariances -> (K, 2) proba, valid mask, flat mask.

        Flat channels are judged before regularisation (the ridge would hide a dead electrode).
        """
        proba = np.full((len(raw), self.n_outputs), np.nan)
        flat = degenerate(raw)
        covs = regularized(raw, self.engine)
        ok = ~flat
        if not ok.any():
            return proba, ok, flat
        if self.evaluator.input_kind == "matrix":
            c = covs[ok]
            valid = positive_definite(np.linalg.eigvalsh(c))
            sel = np.flatnonzero(ok)[valid]
            if sel.size:
                proba[sel] = self.evaluator.predict_proba(c[valid])
        elif self.incremental is not None and self._steps_of(raw) is not None:
            x, valid = self._incremental_features(raw, covs, ok)
            sel = np.flatnonzero(ok)[valid]
            if sel.size:
                proba[sel] = self.evaluator.predict_proba(x[valid])
        else:
            x, valid = features(covs[ok], self.engine.features.kind, self.tangent)
            sel = np.flatnonzero(ok)[valid]
            if sel.size:
                proba[sel] = self.evaluator.predict_proba(x[valid])
        good = np.zeros(len(covs), dtype=bool)
        good[sel] = True
        return proba, good, flat

    def _steps_of(self, raw: np.ndarray):
        """The covariance's rank-two steps for ``raw`` when it is the last update's complete rows."""
        st = self.cov.steps
        if st is None or len(raw) == 0 or len(raw) > len(st.full) or not np.array_equal(raw[-1], st.last):
            return None
        return st

    def _incremental_features(self, raw: np.ndarray, covs: np.ndarray, ok: np.ndarray):
        """Tangent vectors of ``covs[ok]`` by the incremental projection (same values as ``features``)."""
        st = self._steps_of(raw)
        k = len(raw)
        f = self.engine.features
        _, shift = ridge(raw[ok], f.regularization, f.eps, f.shrinkage)
        rows = np.flatnonzero(ok) + len(st.full) - k  # skipped (flat) windows break the chain
        return self.incremental.transform(covs[ok], shift, st.centred[rows], st.full[rows], st.serial[rows],
                                          (id(self.cov), self.cov.resets))

    def process(self, x: np.ndarray, t0: float | None = None) -> ChunkResult:
        """Samples (B, n) at ``fs_in`` -> one prediction and decision per output sample.

        ``t0`` is the source time of the chunk's first sample (None: input samples / fs_in).
        """
        x = np.asarray(x, dtype=np.float64)
        base = t0 if t0 is not None else self.samples_in / self.fs_in
        self.samples_in += len(x)
        probas, reasons, index, resets = [], [], [], []
        m = 0
        for a, b, finite in finite_runs(x):
            if not finite:
                self.counters.nonfinite_samples += b - a
                self.chain.reset()
                self.cov.reset()
                resets.append(m)  # the decision state restarts at this output
                continue
            y = self.chain.process(x[a:b])
            if len(y) == 0:
                continue
            covs, complete = self.cov.update(y)
            if self.live is not None:
                self._process_live(covs, complete, probas, reasons)
            else:
                proba, why = self._predict(covs, complete)
                probas.append(proba)
                reasons.extend(why)
            # Newest input sample behind each output: exact at pass-through, else the run's last.
            index.append(np.arange(a, b) if self.chain.resampler.passthrough else np.full(len(y), b - 1))
            m += len(y)
        proba = np.concatenate(probas) if probas else np.zeros((0, self.n_outputs))
        idx = np.concatenate(index) if index else np.zeros(0, dtype=np.int64)
        t = base + idx / self.fs_in
        p_rest = proba[:, 2] if self.has_rest else None
        decisions, directives = [], []
        for i in range(len(idx)):
            if i in resets:
                self.policy.reset()
            r = reasons[i]
            if r is None:
                self.counters.predictions += 1
            else:
                self.counters.abstain(r)
            out, dirs = self.policy.step(
                None if r is not None else proba[i, :2], 0.0 if p_rest is None or r is not None else float(p_rest[i]),
                r, i, float(t[i]))
            decisions.append(out)
            directives.extend(dirs)
        if len(idx) in resets:
            self.policy.reset()
        if self.on_directive is not None:
            for d in directives:
                self.on_directive(d)
        return ChunkResult(proba[:, :2], decisions, idx, directives, t, p_rest)

    def _predict(self, covs: np.ndarray, complete: np.ndarray) -> tuple[np.ndarray, list[Reason | None]]:
        """Plain path: probabilities and the abstention reason (None: a prediction) per output."""
        m = len(covs)
        proba = np.full((m, self.n_outputs), np.nan)
        good = np.zeros(m, dtype=bool)
        flat = np.zeros(m, dtype=bool)
        if complete.any():
            p, g, fl = self.predict_covs(covs[complete])
            proba[complete], good[complete], flat[complete] = p, g, fl
        self.counters.flat_windows += int(flat.sum())
        self.counters.not_spd_windows += int((complete & ~good & ~flat).sum())
        why = [None if g else (Reason.INVALID_WINDOW if c else Reason.WARMUP)
               for c, g in zip(complete.tolist(), good.tolist(), strict=True)]
        return proba, why

    # -- potato and re-centring (one of each per branch) --------------------------------------
    def _process_live(self, raw: np.ndarray, complete: np.ndarray, probas: list, why: list) -> None:
        live = self.live
        start = 0
        while start < len(raw):
            # the rest of the current block: its windows are judged with the state at its start
            stop = start + min(len(raw) - start, live.every - live.position % live.every)
            p, reasons = self._live_block(raw[start:stop], complete[start:stop])
            probas.append(p)
            why.extend(reasons)
            live.advance(stop - start)  # the state learns when the block ends
            start = stop

    def _live_block(self, raw: np.ndarray, complete: np.ndarray) -> tuple[np.ndarray, list[Reason | None]]:
        b = len(raw)
        proba = np.full((b, self.n_outputs), np.nan)
        reasons: list[Reason | None] = [Reason.WARMUP] * b
        sel = np.flatnonzero(complete)
        if sel.size == 0:
            return proba, reasons
        flat = degenerate(raw[sel])
        self.counters.flat_windows += int(flat.sum())
        ok = sel[~flat]
        for i in sel[flat]:
            reasons[i] = Reason.INVALID_WINDOW
        if ok.size == 0:
            return proba, reasons
        p, valid, artifact = self.live.predict(regularized(raw[ok], self.engine), self.evaluator)
        self.counters.not_spd_windows += int((~valid).sum())
        proba[ok] = p
        for i, v, a in zip(ok.tolist(), valid.tolist(), artifact.tolist(), strict=True):
            reasons[i] = Reason.INVALID_WINDOW if not v else Reason.ARTIFACT if a else None
        return proba, reasons


def adapted_batch(model: Model, covs: np.ndarray, index: np.ndarray, artifact: ArtifactConfig,
                  adaptation: AdaptationConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The potato and re-centring over a whole recording's windows at once (the batch path).

    ``covs``, ``index``: :func:`batch_covariances` with stride 1 (regularised; windows with a flat
    channel are the caller's to drop). Returns probabilities (K, n_outputs; NaN where invalid or
    an artifact), valid and artifact masks: what :class:`StreamEngine` gives at the same windows,
    whatever its chunks.
    """
    refused = model.engine.adaptation_refusal(artifact, adaptation)
    if refused:
        raise ValueError(refused)
    live = LiveAdaptation(model.reference, model.channels, model.model_id, artifact, adaptation,
                          model.engine.dsp.sfreq)
    return live.run(covs, index, model_evaluator(model))
