"""The monitor's picture of the bus: what it has read, bounded, and what the page is sent.

:class:`MonitorState` takes raw messages (key, payload) from any thread-free caller, decodes
them with the wire decoders, and keeps per stream the last EEG window (for signal quality),
the probabilities and events of the last ``history_s`` seconds, the last status and which
daemon serves it; besides, the daemons' memberships and the robot. A message that does not
decode is counted under its key's kind and dropped. Nothing here touches the bus or the clock:
``received``/``now`` are given, so the same calls replay in tests and in the fuzz target.
"""

from __future__ import annotations

import json
import math
import warnings
from collections import Counter, deque
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from daemon.config.monitor import MonitorConfig
from daemon.monitor.quality import Quality, Thresholds, channel_quality
from daemon.wire import (
    Calibration,
    Decision,
    Directive,
    EStop,
    Marker,
    RobotState,
    Status,
    StreamInfo,
    WireError,
    decode_chunk,
    decode_json,
)
from daemon.wire.daemon_status import DaemonStreams
from daemon.wire.keys import stream_of, valid_stream_name


class Leaf(StrEnum):
    """The keys the monitor reads (``<prefix>/<stream>/<leaf>``, ``<prefix>/daemon/...``, ``<prefix>/robot/...``)."""

    EEG = "eeg"
    INFO = "info"
    MARKERS = "markers"
    DECISION = "decision"
    DIRECTIVE = "directive"
    STATUS = "status"
    CALIBRATION = "calibration"
    DAEMON = "daemon"  # a liveliness token <prefix>/daemon/<id>
    DAEMON_STREAMS = "daemon_streams"
    ROBOT_STATE = "robot_state"
    ROBOT_ESTOP = "robot_estop"


class Outcome(StrEnum):
    OK = "ok"
    NEED_INFO = "need_info"  # an EEG chunk of a stream whose description is unknown or changed
    IGNORED = "ignored"  # a key the monitor does not read, or a stream over the bound


STREAM_LEAVES = {Leaf.EEG, Leaf.INFO, Leaf.MARKERS, Leaf.DECISION, Leaf.DIRECTIVE, Leaf.STATUS, Leaf.CALIBRATION}
MAX_DAEMONS = 256
MAX_EVENTS = 200  # per stream
MAX_FETCHES = 50
VARIANCE_HISTORY = 30  # windows behind each channel's own median variance
EVICT_AFTER_S = 300.0  # a stream with nothing for this long is forgotten (frees its place)


@dataclass
class StreamView:
    """One stream as the monitor sees it."""

    name: str
    created: float
    info: StreamInfo | None = None
    buffer: np.ndarray | None = None  # (window, n_channels) ring of microvolts
    written: int = 0  # samples written into the ring since the description
    expected_seq: int | None = None
    chunks: int = 0
    gaps: int = 0
    lost_samples: int = 0
    last_chunk: float | None = None
    dirty: bool = False  # samples arrived since the last quality figure
    quality: Quality | None = None
    quality_t: float = 0.0
    variances: np.ndarray | None = None  # (VARIANCE_HISTORY, n_channels)
    n_variances: int = 0
    trace: deque = field(default_factory=deque)  # (i, t_source, p_right, p_rest, label, reason)
    events: deque = field(default_factory=lambda: deque(maxlen=MAX_EVENTS))
    status: dict | None = None
    status_t: float | None = None
    decision: dict | None = None
    decision_t: float | None = None
    served_by: tuple[str, ...] = ()
    calibration: dict | None = None  # intentd calibrate's last message
    last_seen: float = 0.0


class MonitorState:
    """Everything the page shows, built from the messages fed to :meth:`ingest`."""

    def __init__(self, cfg: MonitorConfig, prefix: str = "intentd") -> None:
        self.cfg = cfg
        self.prefix = prefix
        self.thresholds = Thresholds(cfg.flat_uv, cfg.rail_uv, cfg.clip_fraction, cfg.line_ratio, cfg.variance_ratio)
        self.streams: dict[str, StreamView] = {}
        self.daemons: dict[str, dict] = {}  # id -> alive, streams, members, t (received)
        self.robot: dict | None = None
        self.robot_t: float | None = None
        self.estop: dict | None = None
        self.fetches: dict[int, dict] = {}
        self.malformed: Counter[str] = Counter()  # "<leaf>:<error kind>"
        self.refused_streams = 0  # messages of streams beyond cfg.max_streams
        self.ignored = 0
        self.dropped: Counter[str] = Counter()  # filled by the bus layer (backlog overflow)
        self._i = 0  # cursor of trace points and events, increasing

    # -- routing ----------------------------------------------------------------------------
    def classify(self, key: str) -> tuple[Leaf, str] | None:
        """(leaf, stream or daemon id) of a key the monitor reads, or None."""
        parts = key.split("/")
        pre = self.prefix.split("/")
        if parts[: len(pre)] != pre:
            return None
        rest = parts[len(pre):]
        if len(rest) == 2 and rest[0] == "daemon" and valid_stream_name(rest[1]):
            return Leaf.DAEMON, rest[1]
        if len(rest) == 3 and rest[0] == "daemon" and rest[2] == "streams" and valid_stream_name(rest[1]):
            return Leaf.DAEMON_STREAMS, rest[1]
        if len(rest) == 2 and rest[0] == "robot" and rest[1] in ("state", "estop"):
            return (Leaf.ROBOT_STATE if rest[1] == "state" else Leaf.ROBOT_ESTOP), ""
        stream = stream_of(key, self.prefix)
        if stream is None or rest[1] not in STREAM_LEAVES:
            return None
        return Leaf(rest[1]), stream

    def ingest(self, key: str, payload: bytes, kind: str = "put", received: float = 0.0) -> str:
        """Decode and keep one message; returns ``ok``, ``need_info``, ``ignored`` or
        ``rejected:<kind>`` (counted in :attr:`malformed`). Never raises on any payload."""
        where = self.classify(key)
        if where is None:
            self.ignored += 1
            return Outcome.IGNORED
        leaf, name = where
        try:
            return self._ingest(leaf, name, payload, kind, received)
        except WireError as exc:
            self.malformed[f"{leaf}:{exc.kind}"] += 1
            return f"rejected:{exc.kind}"

    def _ingest(self, leaf: Leaf, name: str, payload: bytes, kind: str, received: float) -> str:
        if leaf is Leaf.DAEMON:
            return self._on_token(name, kind == "put", received)
        if kind != "put":
            return Outcome.IGNORED
        if leaf is Leaf.DAEMON_STREAMS:
            return self._on_daemon_streams(name, decode_json(payload, DaemonStreams), received)
        if leaf is Leaf.ROBOT_STATE:
            return self._on_robot(decode_json(payload, RobotState), received)
        if leaf is Leaf.ROBOT_ESTOP:
            e = decode_json(payload, EStop)
            self.estop = {"engage": e.engage, "reason": e.reason, "t": received}
            return Outcome.OK
        view = self._view(name, received)
        if view is None:
            return Outcome.IGNORED
        view.last_seen = received
        if leaf is Leaf.EEG:
            return self._on_eeg(view, payload, received)
        if leaf is Leaf.INFO:
            info = decode_json(payload, StreamInfo)
            if info.stream != name:
                raise WireError("value", f"description names stream {info.stream!r} but came on {name!r}")
            self._set_info(view, info)
        elif leaf is Leaf.MARKERS:
            m = decode_json(payload, Marker)
            self._event(view, {"kind": "cue", "label": m.label, "t": m.t, "duration": m.duration})
        elif leaf is Leaf.DECISION:
            self._on_decision(view, self._named(decode_json(payload, Decision), name), received)
        elif leaf is Leaf.DIRECTIVE:
            self._on_directive(view, self._named(decode_json(payload, Directive), name), received)
        elif leaf is Leaf.CALIBRATION:
            view.calibration = json.loads(self._named(decode_json(payload, Calibration), name).model_dump_json())
        elif leaf is Leaf.STATUS:
            # Through pydantic's JSON encoder: a float field such as ``t`` may be NaN, sent as null.
            view.status = json.loads(self._named(decode_json(payload, Status), name).model_dump_json())
            view.status_t = received
        return Outcome.OK

    @staticmethod
    def _named(msg, name: str):
        if msg.stream != name:
            raise WireError("value", f"{msg.type} names stream {msg.stream!r} but came on {name!r}")
        return msg

    def _view(self, name: str, now: float) -> StreamView | None:
        view = self.streams.get(name)
        if view is not None:
            return view
        if len(self.streams) >= self.cfg.max_streams:
            self.refused_streams += 1
            return None
        view = self.streams[name] = StreamView(name, created=now, last_seen=now)
        return view

    # -- per stream ---------------------------------------------------------------------------
    def _set_info(self, view: StreamView, info: StreamInfo) -> None:
        if view.info is not None and view.info.desc_id == info.desc_id and view.info == info:
            return
        n = max(2, round(self.cfg.quality_window_s * info.sfreq))
        view.info = info
        view.buffer = np.full((n, len(info.channels)), np.nan)
        view.written = 0
        view.expected_seq = None
        view.quality = None
        view.variances = np.full((VARIANCE_HISTORY, len(info.channels)), np.nan)
        view.n_variances = 0

    def _on_eeg(self, view: StreamView, payload: bytes, received: float) -> str:
        chunk = decode_chunk(payload)
        info = view.info
        if info is None or chunk.desc_id != info.desc_id or chunk.n_channels != len(info.channels):
            return Outcome.NEED_INFO
        assert view.buffer is not None
        view.chunks += 1
        view.last_chunk = received
        if view.expected_seq is not None and chunk.seq != view.expected_seq:
            if chunk.seq < view.expected_seq:
                return Outcome.OK  # a repeat or a late chunk: its samples are in the window already
            view.gaps += 1
            missing = chunk.seq - view.expected_seq
            view.lost_samples += missing
            self._write(view, np.full((min(missing, len(view.buffer)), chunk.n_channels), np.nan))
        view.expected_seq = chunk.seq + chunk.n_samples
        # A signalling NaN or an out-of-range value becomes a NaN or inf row, which the quality
        # check marks; numpy's warning about it would say nothing the page does not show.
        with np.errstate(invalid="ignore", over="ignore"):
            rows = chunk.data.astype(np.float64) * info.to_microvolts
        self._write(view, rows)
        view.dirty = True
        return Outcome.OK

    @staticmethod
    def _write(view: StreamView, rows: np.ndarray) -> None:
        buf = view.buffer
        assert buf is not None
        n = len(buf)
        rows = rows[-n:]
        start = view.written % n
        first = min(len(rows), n - start)
        buf[start:start + first] = rows[:first]
        buf[: len(rows) - first] = rows[first:]
        view.written += len(rows)

    def _on_decision(self, view: StreamView, d: Decision, received: float) -> None:
        self._i += 1
        view.trace.append((self._i, d.t_source, d.p_right, d.p_rest, d.label, d.reason))
        while view.trace and view.trace[0][1] < d.t_source - self.cfg.history_s:
            view.trace.popleft()
        while len(view.trace) > 100 * self.cfg.history_s:  # a flood of decisions stays bounded
            view.trace.popleft()
        view.decision = {"label": d.label, "reason": d.reason, "p_right": d.p_right, "p_rest": d.p_rest,
                         "votes_left": d.votes_left, "votes_right": d.votes_right, "daemon": d.daemon,
                         "model_id": d.model_id, "latency_ms": _ms(received - d.t_source)}
        view.decision_t = received

    def _on_directive(self, view: StreamView, d: Directive, received: float) -> None:
        if any(e.get("id") == d.id for e in view.events):
            return  # the same directive again (a repeat on the bus)
        self._event(view, {
            "kind": "directive", "id": d.id, "side": d.side, "mode": d.mode, "probability": d.probability,
            "evidence": d.evidence, "t": d.t_source, "cue": d.cue, "daemon": d.daemon,
            "latency_ms": _ms(received - d.t_source),
            "answer_s": None if d.t_cue is None else round(d.t_source - d.t_cue, 3),
        })

    def _event(self, view: StreamView, event: dict) -> None:
        self._i += 1
        view.events.append({"i": self._i, **event})

    # -- daemons and robot --------------------------------------------------------------------
    def _on_token(self, daemon: str, alive: bool, received: float) -> str:
        entry = self.daemons.get(daemon)
        if entry is None:
            if not alive:
                return Outcome.OK
            if len(self.daemons) >= MAX_DAEMONS:
                self._forget_daemons()
                if len(self.daemons) >= MAX_DAEMONS:
                    return Outcome.IGNORED
            entry = self.daemons[daemon] = {"alive": True, "streams": [], "members": [], "t": received}
        entry["alive"] = alive
        entry["t"] = received
        if not alive:
            entry["streams"] = []
        return Outcome.OK

    def _forget_daemons(self) -> None:
        for d in [d for d, e in self.daemons.items() if not e["alive"]]:
            del self.daemons[d]

    def _on_daemon_streams(self, daemon: str, msg: DaemonStreams, received: float) -> str:
        if msg.daemon != daemon:
            raise WireError("value", f"daemon_streams names {msg.daemon!r} but came on {daemon!r}")
        entry = self.daemons.get(daemon)
        if entry is None or not entry["alive"]:
            return Outcome.OK  # no token (yet, or any more): a daemon is live only by its token
        entry.update(streams=list(msg.streams[:self.cfg.max_streams]), members=list(msg.members[:MAX_DAEMONS]),
                     t=received)
        return Outcome.OK

    def _on_robot(self, r: RobotState, received: float) -> str:
        self.robot = {"task": r.task, "target": r.target, "holding": r.holding, "stopped": r.stopped,
                      "reason": r.reason, "t": r.t}
        self.robot_t = received
        if r.fetch is not None:
            self.fetches[r.fetch.n] = r.fetch.model_dump(mode="json")
            while len(self.fetches) > MAX_FETCHES:
                del self.fetches[min(self.fetches)]
        return Outcome.OK

    # -- periodic work and the page's view ----------------------------------------------------
    def tick(self, now: float) -> None:
        """Signal quality of streams with new samples (at most ``quality_hz``), serving daemons,
        and streams silent for :data:`EVICT_AFTER_S` forgotten."""
        period = 1.0 / self.cfg.quality_hz
        for name, view in list(self.streams.items()):
            if now - view.last_seen > EVICT_AFTER_S:
                del self.streams[name]
                continue
            served = tuple(sorted(d for d, e in self.daemons.items() if e["alive"] and name in e["streams"]))
            if served != view.served_by and (view.served_by or served):
                self._event(view, {"kind": "service", "daemons": list(served), "t": now})
            view.served_by = served
            if view.dirty and now - view.quality_t >= period and view.info is not None:
                self._quality(view, now)

    def _quality(self, view: StreamView, now: float) -> None:
        buf, info = view.buffer, view.info
        assert buf is not None and info is not None and view.variances is not None
        if view.written < len(buf):
            return
        start = view.written % len(buf)
        window = np.concatenate([buf[start:], buf[:start]])
        own = None
        if view.n_variances >= 3:
            with warnings.catch_warnings():  # a channel without a finite window yet: NaN, no comparison
                warnings.simplefilter("ignore", RuntimeWarning)
                own = np.nanmedian(view.variances[: view.n_variances], axis=0)
        q = channel_quality(window, info.sfreq, self.thresholds, own)
        view.variances[view.n_variances % VARIANCE_HISTORY] = np.where(q.nonfinite == 0, q.std_uv**2, np.nan)
        view.n_variances += 1
        view.quality, view.quality_t, view.dirty = q, now, False

    @property
    def cursor(self) -> int:
        return self._i

    def snapshot(self, now: float, since: int = 0) -> dict:
        """The page's view: everything current, plus the trace points and events after ``since``."""
        stale = self.cfg.stale_after_s
        streams = {}
        for name, v in sorted(self.streams.items()):
            q = v.quality
            streams[name] = {
                "info": None if v.info is None else {
                    "channels": v.info.channels, "sfreq": v.info.sfreq, "desc_id": v.info.desc_id,
                    "subject": v.info.subject, "source": v.info.source},
                "eeg": {"chunks": v.chunks, "gaps": v.gaps, "lost_samples": v.lost_samples,
                        "age_s": _age(now, v.last_chunk), "stale": _stale(now, v.last_chunk, stale)},
                "quality": None if q is None else {
                    "states": [str(s) for s in q.states], "std_uv": _rounded(q.std_uv, 2),
                    "line_ratio": _rounded(q.line_ratio, 3), "age_s": _age(now, v.quality_t),
                    "bad": int(q.bad.sum())},
                "served_by": list(v.served_by),
                "status": v.status, "status_age_s": _age(now, v.status_t),
                "decision": v.decision, "decision_age_s": _age(now, v.decision_t),
                "calibration": v.calibration,
                "reasons": dict(Counter(p[5] for p in v.trace)),
                "trace": [list(p) for p in v.trace if p[0] > since],
                "events": [e for e in v.events if e["i"] > since],
            }
        return {
            "t": now, "cursor": self._i, "history_s": self.cfg.history_s, "streams": streams,
            "daemons": {d: {**e, "age_s": _age(now, e["t"])} for d, e in sorted(self.daemons.items())},
            "robot": None if self.robot is None else {**self.robot, "age_s": _age(now, self.robot_t),
                                                     "stale": _stale(now, self.robot_t, stale)},
            "estop": self.estop,
            "fetches": [self.fetches[n] for n in sorted(self.fetches)][-20:],
            "counters": {"malformed": dict(self.malformed), "refused_streams": self.refused_streams,
                         "ignored": self.ignored, "dropped": dict(self.dropped)},
        }


def _ms(seconds: float) -> float | None:
    return round(seconds * 1e3, 1) if math.isfinite(seconds) else None


def _age(now: float, t: float | None) -> float | None:
    return None if t is None else round(now - t, 2)


def _stale(now: float, t: float | None, after: float) -> bool:
    return t is None or now - t > after


def _rounded(a: np.ndarray, digits: int) -> list[float | None]:
    return [None if not math.isfinite(x) else round(float(x), digits) for x in a]
