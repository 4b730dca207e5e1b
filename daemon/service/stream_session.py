"""One EEG stream inside the daemon: description, channel map, sequence bookkeeping, engine.

No Zenoh and no asyncio here: the service feeds decoded wire messages in and publishes what
comes out; the offline evaluation drives the very same object. Every sample that is not used
is counted under a reason; no decision is made from corrupt data, and after a gap the window
refills before predictions resume.
"""

from __future__ import annotations

import math
import uuid
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from daemon.config.engine import DecisionConfig
from daemon.core.decision import DecisionOutput
from daemon.core.decision import Directive as Commit
from daemon.core.engine import ChunkResult, StreamEngine
from daemon.core.model import Model
from daemon.service.channels import ChannelMismatch, channel_map
from daemon.service.latency import LatencyWindow
from daemon.wire import Decision, Directive, EegChunk, Marker, Status, StreamInfo
from daemon.wire.eeg import DTYPE_NAMES

# A chunk whose t0 differs from the previous chunk's end by more than this (seconds, source
# clock) while its seq is contiguous is a clock jump: counted and logged; seq keeps the order.
CLOCK_JUMP_S = 0.5


# Cues kept while the stream has no engine yet (description or model still missing).
MAX_EARLY_CUES = 64


@dataclass(frozen=True)
class ChunkOutcome:
    """What one chunk produced: the decision to publish (or None), the directives to publish
    (every one, whatever ``publish_every``) and all per-sample outputs."""

    decision: Decision | None
    proba: np.ndarray  # (m, 2) per model-rate sample, NaN where abstaining
    outputs: list[DecisionOutput]
    directives: tuple[Directive, ...] = ()


class StreamSession:
    """State of one stream. Call :meth:`on_info` with descriptions and :meth:`on_chunk` with chunks."""

    def __init__(
        self,
        stream: str,
        model: Model | None,
        decision: DecisionConfig,
        daemon_id: str = "",
        fast: bool = False,
        publish_every: int = 1,
        engine_factory: Callable[..., StreamEngine] = StreamEngine,
    ) -> None:
        self.stream = stream
        self.engine_factory = engine_factory  # the engine class (benchmarks swap in a baseline)
        self.model = model
        self.decision_cfg = decision
        self.daemon_id = daemon_id
        self.fast = fast
        self.publish_every = publish_every
        self.info: StreamInfo | None = None
        self.engine: StreamEngine | None = None
        self.columns: np.ndarray | None = None
        self.error: str | None = None if model is not None else "no model for this stream"
        self.expected_seq: int | None = None
        self._gaps: deque[tuple[int, int]] = deque(maxlen=64)  # skipped [a, b) ranges
        self._skipped: deque[tuple[int, int]] = deque(maxlen=4096)  # [a, b) already counted
        self.samples_in = 0
        self.dropped: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.late = 0  # decisions withheld because their data was older than service.max_data_age_s
        self.gaps = 0
        self.decisions = 0
        self.directives = 0  # directive messages built (published unless late)
        self.directives_late = 0  # withheld: their data was older than service.max_data_age_s
        self.cues = 0  # cue markers handed to the engine (decision.mode cued)
        self._early_cues: deque[tuple[str, float]] = deque(maxlen=MAX_EARLY_CUES)
        self.chunks = 0
        self.latency = LatencyWindow()
        self.last_chunk_time: float | None = None
        self.stale = False
        self.last_rejection: str | None = None
        self.clock_jumps = 0
        self.resets = 0  # window restarts after silence (service) or by the caller
        self._t_ref: tuple[int, float] | None = None  # (seq, t0) of the last chunk used

    # -- description and model -------------------------------------------------------------
    @property
    def subject(self) -> str:
        """The described stream's subject, which may name its model file ("" before a description)."""
        return self.info.subject if self.info is not None else ""

    def on_info(self, info: StreamInfo) -> None:
        """A (new) description: rebuild the channel map and engine when it changed.

        A repeated description is a no-op; one that differs in anything (even under the same
        ``desc_id``, a publisher bug) rebuilds, so columns never silently mean other channels.
        """
        if self.info is not None and info == self.info and (self.engine is not None or self.error):
            return
        changed = self.info is not None
        self.info = info
        self._build()
        if changed:
            self.expected_seq = None  # a new description restarts the stream
            self._t_ref = None

    def set_model(self, model: Model) -> None:
        """Hot swap (reload). Signal state is kept when the DSP/feature settings are the same;
        cues waiting for an answer are kept either way (answered from the new model's outputs)."""
        old = self.engine
        pending = old.pending_cues() if old is not None else []
        self.model = model
        if old is not None and self.info is not None and old.model.engine.dsp == model.engine.dsp \
                and old.model.engine.features == model.engine.features \
                and old.model.channels == model.channels:
            self.engine = self.engine_factory(model, self.info.sfreq, self.decision_cfg, fast=self.fast)
            # Buffered samples survive; the vote queue starts afresh (votes were the old model's).
            self.engine.chain, self.engine.cov = old.chain, old.cov
            self.engine.take_cues(pending)
            self.error = None
            return
        self.error = None
        self._early_cues.extend((label, t) for t, label in pending)
        self._build()

    def set_decision(self, decision: DecisionConfig, publish_every: int) -> None:
        self.decision_cfg = decision
        self.publish_every = publish_every
        if self.engine is not None:
            self.engine.replace_decision(decision)

    def _build(self) -> None:
        self.engine, self.columns = None, None
        if self.model is None:
            self.error = "no model for this stream"
            return
        if self.info is None:
            return
        try:
            self.columns = channel_map(self.info.channels, self.model.channels)
        except ChannelMismatch as exc:
            self.error = str(exc)
            return
        self.engine = self.engine_factory(self.model, self.info.sfreq, self.decision_cfg, fast=self.fast)
        self.error = None
        while self._early_cues:
            self.engine.cue(*self._early_cues.popleft())

    # -- cues ------------------------------------------------------------------------------
    def on_marker(self, marker: Marker) -> bool:
        """A cue marker (already judged a cue by the caller) at source time ``marker.t``.

        ``t`` must be on the chunks' clock (docs/wire.md). Returns whether the engine took it
        (False in self-paced mode); a cue that arrives before the engine exists waits for it.
        """
        if self.engine is None:
            self._early_cues.append((marker.label, marker.t))
            self.cues += 1
            return True
        taken = self.engine.cue(marker.label, marker.t)
        self.cues += bool(taken)
        return taken

    # -- samples ---------------------------------------------------------------------------
    def reject(self, reason: str, n_samples: int = 0) -> None:
        """Count a refused chunk (and its samples) under ``reason``."""
        self.rejected[reason] += 1
        if n_samples:
            self.dropped[reason] += n_samples

    def _drop(self, reason: str, n: int) -> None:
        if n > 0:
            self.dropped[reason] += n

    def skip(self, chunk: EegChunk, reason: str) -> None:
        """Refuse a decoded chunk before it is processed (e.g. queue overflow): counted under
        ``reason`` once; the hole it leaves is a gap for the window but not counted again."""
        self.reject(reason, chunk.n_samples)
        self._skipped.append((chunk.seq, chunk.seq + chunk.n_samples))

    def _unexplained(self, a: int, b: int) -> int:
        """Samples of the hole [a, b) not already counted by :meth:`skip`."""
        counted = sum(max(0, min(b, y) - max(a, x)) for x, y in self._skipped)
        while self._skipped and self._skipped[0][1] <= b:
            self._skipped.popleft()
        return max(0, (b - a) - counted)

    def restart(self) -> None:
        """Empty the signal window (predictions resume after warm-up)."""
        if self.engine is not None:
            self.engine.reset()
            self.resets += 1

    def on_chunk(self, chunk: EegChunk, received: float, now: float | None = None) -> ChunkOutcome | None:
        """Process one decoded chunk; ``received``/``now`` are wall-clock seconds (for latency)."""
        n = chunk.n_samples
        self.last_chunk_time = received
        self.stale = False
        info = self.info
        if info is None:
            self.reject("no_description", n)
            return None
        if chunk.desc_id != info.desc_id:
            self.reject("description", n)
            return None
        if chunk.n_channels != len(info.channels):
            self.reject("channels", n)
            return None
        if DTYPE_NAMES[info.dtype] != _dtype_code(chunk):
            self.reject("dtype", n)
            return None
        if self.engine is None or self.columns is None:
            self.reject("no_model" if self.model is None else "channel_mismatch", n)
            return None
        data = chunk.data
        seq = chunk.seq
        if self.expected_seq is not None and seq != self.expected_seq:
            if seq > self.expected_seq:
                self.gaps += 1
                self._drop("gap", self._unexplained(self.expected_seq, seq))
                self._gaps.append((self.expected_seq, seq))
                self.engine.reset()
            else:
                overlap = min(n, self.expected_seq - seq)
                late = any(a <= seq < b for a, b in self._gaps)
                self._drop("reordered" if late else "duplicate", overlap)
                if overlap == n:
                    return None
                data, seq = data[overlap:], seq + overlap
        if self._t_ref is not None:
            ref_seq, ref_t0 = self._t_ref
            if abs(chunk.t0 - (ref_t0 + (chunk.seq - ref_seq) / info.sfreq)) > CLOCK_JUMP_S:
                self.clock_jumps += 1
        self._t_ref = (chunk.seq, chunk.t0)
        self.expected_seq = seq + len(data)
        self.samples_in += len(data)
        self.chunks += 1
        x = data[:, self.columns].astype(np.float64) * info.to_microvolts
        before = self.engine.counters.nonfinite_samples
        skipped = len(chunk.data) - len(data)  # leading samples already seen (overlap)
        result = self.engine.process(x, t0=chunk.t0 + skipped / info.sfreq)
        self._drop("nonfinite", self.engine.counters.nonfinite_samples - before)
        now_ = received if now is None else now
        directives = tuple(self._directive(c, result, seq, now_) for c in result.directives)
        self.directives += len(directives)
        if result.n == 0:
            return ChunkOutcome(None, result.proba, result.decisions, directives)
        decision = None
        if self.chunks % self.publish_every == 0:
            last = result.decisions[-1]
            i = int(result.index[-1])
            t_pub = received if now is None else now
            decision = Decision(
                stream=self.stream,
                label=last.label,
                p_left=last.p_left,
                p_right=last.p_right,
                reason=last.reason,
                votes_left=last.votes_left,
                votes_right=last.votes_right,
                seq=seq + i,
                t_source=chunk.t0 + (i + (len(chunk.data) - len(data))) / info.sfreq,
                t_published=t_pub,
                model_id=self.model.model_id if self.model else "",
                daemon=self.daemon_id,
                p_rest=None if result.p_rest is None or last.p_left is None or not np.isfinite(result.p_rest[-1])
                else float(result.p_rest[-1]),
            )
            self.decisions += 1
        return ChunkOutcome(decision, result.proba, result.decisions, directives)

    def _directive(self, c: Commit, result: ChunkResult, seq: int, now: float) -> Directive:
        """The wire message of one commit; ``seq`` is the first sample of the processed data."""
        cued = c.cue is not None
        return Directive(
            id=uuid.uuid4().hex,
            stream=self.stream,
            side=str(c.side),
            probability=c.probability,
            evidence=c.evidence,
            rise_s=max(0.0, c.rise_s),
            mode="cued" if cued else "self_paced",
            seq=seq + int(result.index[c.position]),
            t_source=float(c.t if c.t is not None else result.t[c.position]),
            t_published=now,
            cue=c.cue,
            t_cue=c.t_cue,
            model_id=self.model.model_id if self.model else "",
            daemon=self.daemon_id,
        )

    def withhold_late(self, decision: Decision) -> Decision:
        """The same decision as an abstention (label none, reason late): its data is too old to act on."""
        self.late += 1
        return decision.model_copy(update={"label": "none", "reason": "late", "p_left": None, "p_right": None})

    # -- status ----------------------------------------------------------------------------
    def status(self, t: float) -> Status:
        if self.error:
            state = "error"
        elif self.info is None:
            state = "waiting_info"
        elif self.stale:
            state = "stale"
        else:
            state = "running"
        counters = self.engine.counters if self.engine else None
        abstained = dict(counters.abstained) if counters else {}
        if self.late:
            abstained["late"] = self.late
        return Status(
            stream=self.stream,
            state=state,
            samples_in=self.samples_in,
            samples_dropped=dict(self.dropped),
            chunks_rejected=dict(self.rejected),
            gaps=self.gaps,
            predictions=counters.predictions if counters else 0,
            decisions=self.decisions,
            directives=self.directives - self.directives_late,
            directives_late=self.directives_late,
            cues=self.cues,
            abstained=abstained,
            latency_ms=self.latency.percentiles_ms(),
            model_id=self.model.model_id if self.model else "",
            error=self.error,
            last_rejection=self.last_rejection,
            t=t if math.isfinite(t) else 0.0,
        )


def _dtype_code(chunk: EegChunk) -> int:
    return {"<f4": 1, "<f8": 2, "<i2": 3, "<i4": 4}[chunk.data.dtype.str]
