"""Fuzz targets: every decoder that reads bytes from the bus, plus config and model loading.

Each target takes arbitrary bytes and returns an outcome label: ``"ok"`` or
``"rejected:<kind>"`` (the typed error the decoder is specified to raise). Anything else it
raises is a crash. The first byte picks a mode so one input stream covers both raw bytes and
*structured* inputs (a valid message with fields deleted or replaced by fuzzed JSON values,
a chunk header with fuzzed fields), which reach the deep validation paths.
"""

from __future__ import annotations

import io
import json
import math
import os
import struct
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from daemon.config import ConfigError, RobotConfig, load_config
from daemon.core.model import ArtifactError, load_model
from daemon.core.model.artifact import _content_id, _sha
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
from daemon.wire.eeg import HEADER

TMP = Path(os.environ.get("INTENTD_FUZZ_TMP") or ("/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()))


class Bytes:
    """A tiny consumer of fuzz bytes (like atheris.FuzzedDataProvider, without atheris)."""

    def __init__(self, data: bytes) -> None:
        self.data, self.i = data, 0

    def byte(self) -> int:
        if self.i >= len(self.data):
            return 0
        self.i += 1
        return self.data[self.i - 1]

    def take(self, n: int) -> bytes:
        out = self.data[self.i : self.i + n]
        self.i += len(out)
        return out

    def rest(self) -> bytes:
        return self.take(len(self.data))

    def int_(self) -> int:
        return int.from_bytes(self.take(8).ljust(8, b"\0"), "little", signed=True) >> (self.byte() % 64)

    def float_(self) -> float:
        return struct.unpack("<d", self.take(8).ljust(8, b"\0"))[0]

    def text(self) -> str:
        return self.take(self.byte() % 48).decode("utf-8", "replace")

    def value(self, depth: int = 0) -> Any:
        k = self.byte() % (9 if depth < 3 else 6)
        if k == 0:
            return None
        if k == 1:
            return bool(self.byte() & 1)
        if k == 2:
            return self.int_()
        if k == 3:
            return self.float_()  # includes nan/inf: json writes NaN/Infinity
        if k == 4:
            return self.text()
        if k == 5:
            return [0.1, 0.9, 0.5, 1.0, 0.0, -1.0, 1e308, 2**32, 2**64][self.byte() % 9]
        if k == 6:
            return [self.value(depth + 1) for _ in range(self.byte() % 6)]
        if k == 7:
            return {self.text(): self.value(depth + 1) for _ in range(self.byte() % 4)}
        return [self.text() for _ in range(self.byte() % 70)]


def mutate_fields(b: Bytes, template: dict[str, Any]) -> dict[str, Any]:
    obj = dict(template)
    for key in list(obj) + ["extra"]:
        op = b.byte() % 4
        if op == 1:
            obj.pop(key, None)
        elif op == 2:
            obj[key] = b.value()
    return obj


def json_input(b: Bytes, template: dict[str, Any]) -> bytes:
    mode = b.byte() % 4
    if mode == 0:
        return b.rest()
    if mode == 3:
        return json.dumps(b.value()).encode()
    obj = mutate_fields(b, template)
    text = json.dumps(obj)
    if mode == 2:  # and then a few raw byte edits
        raw = bytearray(text.encode())
        for _ in range(b.byte() % 4):
            if raw:
                raw[b.byte() * 257 % len(raw)] = b.byte()
        return bytes(raw)
    return text.encode()


EXAMPLES: dict[str, tuple[type, dict[str, Any]]] = {
    "info": (StreamInfo, {"version": 1, "type": "stream_info", "stream": "s01", "channels": ["C3", "Cz", "C4"],
                          "sfreq": 160.0, "dtype": "float32", "units": "uV", "scale": 1.0, "desc_id": 7,
                          "source": "fuzz", "subject": "S001"}),
    "marker": (Marker, {"version": 1, "type": "marker", "label": "left", "t": 1.5, "seq": 12, "duration": 4.1}),
    "decision": (Decision, {"version": 1, "type": "decision", "stream": "s01", "label": "right", "p_left": 0.12,
                            "p_right": 0.88, "reason": "ok", "votes_left": 2, "votes_right": 5, "seq": 48320,
                            "t_source": 1.0, "t_published": 1.002, "model_id": "sha256:x", "daemon": "d1"}),
    "directive": (Directive, {"version": 1, "type": "directive", "id": "0f" * 16, "stream": "s01", "side": "left",
                              "probability": 0.91, "evidence": 3.2, "rise_s": 0.7, "mode": "cued", "seq": 48320,
                              "t_source": 1.0, "t_published": 1.002, "cue": "go", "t_cue": 0.4,
                              "model_id": "sha256:x", "daemon": "d1"}),
    "estop": (EStop, {"version": 1, "type": "estop", "engage": True, "reason": "operator"}),
    "robot_state": (RobotState, {"version": 1, "type": "robot_state", "t": 1.0, "task": "reach", "target": "right",
                                 "ee_pos": [0.5, -0.3, 0.2], "q": [0.0] * 7, "qd": [0.0] * 7, "holding": False,
                                 "stopped": False, "reason": None}),
    "status": (Status, {"version": 1, "type": "status", "stream": "s01", "state": "running", "samples_in": 5,
                        "samples_dropped": {"gap": 0}, "chunks_rejected": {}, "latency_ms": {"p50": 0.9}}),
    "calibration": (Calibration, {"version": 1, "type": "calibration", "stream": "s01", "state": "done",
                                  "trials_done": 40, "trials": 40, "model_id": "sha256:x", "cv_accuracy": 0.7,
                                  "settings": {"channels": "sensorimotor", "band": [5.0, 15.0], "rest_stage": True,
                                               "threshold": None},
                                  "expected": {"cued_directive_accuracy": 0.6, "study_decision_accuracy": None},
                                  "error": None, "t": 1.0}),
}


def _json_target(name: str) -> Callable[[bytes], str]:
    model, template = EXAMPLES[name]

    def target(data: bytes) -> str:
        payload = json_input(Bytes(data), template)
        try:
            msg = decode_json(payload, model)
        except WireError as exc:
            return f"rejected:{exc.kind}"
        # What was accepted must survive its own encoding (the daemon re-publishes messages).
        again = decode_json(msg.encode(), model)
        assert again == msg, (msg, again)
        return "ok"

    return target


def chunk_target(data: bytes) -> str:
    b = Bytes(data)
    mode = b.byte() % 3  # 0: header from typical values, 1: header from raw fields, 2: raw bytes
    if mode == 2:
        payload = b.rest()
    else:
        magic = b"IEEG" if b.byte() % 8 != 7 else b.take(4).ljust(4, b"\0")
        version = 1 if b.byte() % 8 != 7 else b.byte()
        code = 1 + b.byte() % 5  # 5 is unknown
        if mode == 0:
            n_ch = [8, 1, 64, 512, 513, 0, 65535][b.byte() % 7]
            n_s = [16, 1, 32, 65536, 65537, 0][b.byte() % 6]
        else:
            n_ch = int.from_bytes(b.take(2).ljust(2, b"\0"), "little")
            n_s = int.from_bytes(b.take(4).ljust(4, b"\0"), "little")
        t0 = [0.0, 1.7e9, math.nan, math.inf, -math.inf, -1.0][b.byte() % 6]
        seq = int.from_bytes(b.take(8).ljust(8, b"\0"), "little")
        header = HEADER.pack(magic, version, code, n_ch, n_s, b.byte(), seq, t0)
        itemsize = {1: 4, 2: 8, 3: 2, 4: 4}.get(code, 4)
        body_len = min(n_ch * n_s * itemsize, 1 << 16)
        extra = [0, 0, -1, 1, -2][b.byte() % 5]  # exact, truncated or over-long
        n = max(0, body_len + extra)
        payload = header + b.rest()[:n].ljust(n, b"\x7f")
    try:
        chunk = decode_chunk(payload)
    except WireError as exc:
        return f"rejected:{exc.kind}"
    assert len(payload) == 32 + chunk.data.nbytes and chunk.data.shape == (chunk.n_samples, chunk.n_channels)
    assert math.isfinite(chunk.t0)
    return "ok"


def robot_commands_target(data: bytes) -> str:
    """Decisions, directives and e-stops through the robot adapter's safety gate (never raises).

    A new gate for each input, so its outcome depends on that input alone (a finding replays
    from its bytes, and one input's accepted sequence number cannot refuse the next)."""
    from adapters.robot.safety import SafetyMonitor

    mon = SafetyMonitor(RobotConfig())
    b = Bytes(data)
    kind = b.byte() % 3
    before = sum(mon.refused.values())
    if kind == 0:
        payload = json_input(b, {**EXAMPLES["decision"][1], "t_published": 1000.0})
        mon.on_decision(payload, now=0.0, wall=1000.0 + (b.byte() - 128) / 32.0)
    elif kind == 2:
        payload = json_input(b, {**EXAMPLES["directive"][1], "t_published": 1000.0})
        out = mon.on_directive(payload, wall=1000.0 + (b.byte() - 128) / 32.0)
        if out is not None:
            mon.actionable(out)
    else:
        mon.on_estop(json_input(b, EXAMPLES["estop"][1]))
        mon.estop = None
    refused = sum(mon.refused.values()) - before
    return f"rejected:{('decision', 'estop', 'directive')[kind]}" if refused else "ok"


def config_target(data: bytes) -> str:
    """A config.yaml of fuzzed (UTF-8) text: valid or ConfigError."""
    b = Bytes(data)
    if b.byte() % 2:
        tree = {s: mutate_fields(b, {"mode": "client", "prefix": "intentd", "queue_chunks": 8, "threshold": 0.6,
                                     "stale_after_s": 0.5})
                for s in ("bus", "service", "engine", "robot")[: b.byte() % 5]}
        text = json.dumps(tree)  # JSON is YAML
    else:
        text = b.rest().decode("utf-8", "replace")
    return _load_config(text.encode("utf-8"))


def config_bytes_target(data: bytes) -> str:
    """A config file of arbitrary bytes (not necessarily UTF-8)."""
    return _load_config(data)


def _load_config(raw: bytes) -> str:
    p = TMP / f"intentd-fuzz-{os.getpid()}.yaml"
    p.write_bytes(raw)
    try:
        load_config(p, {})
    except ConfigError:
        return "rejected:config"
    return "ok"


_GOOD_MODEL: dict[str, np.ndarray] | None = None


def good_model_arrays() -> dict[str, np.ndarray]:
    """A small valid model artifact (logistic regression, 3 channels), built once."""
    global _GOOD_MODEL
    if _GOOD_MODEL is None:
        from daemon.config import parse_config
        from daemon.core.model import Model, save_model

        engine = parse_config({"engine": {"classifier": {"kind": "logreg"}}}, {}).engine
        m = Model(("C3", "CZ", "C4"), engine, np.eye(3) * 2.0, "logreg",
                  {"coef": np.linspace(-1, 1, 6), "intercept": np.array([0.1]), "scale": np.array([1.0, -0.5])})
        p = TMP / f"intentd-fuzz-good-{os.getpid()}.npz"
        from daemon.core.classifier import PARAM_SCHEMA

        m = Model(m.channels, m.engine, m.reference, m.classifier,
                  {k: (np.ones(6) if nd == 1 else np.ones((6, 1))) if k not in m.params else m.params[k]
                   for k, nd in PARAM_SCHEMA["logreg"].items()})
        save_model(m, p)
        with np.load(p, allow_pickle=False) as z:
            _GOOD_MODEL = {k: z[k] for k in z.files}
        p.unlink()
    return _GOOD_MODEL


def _npz(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def model_input(data: bytes) -> bytes | None:
    """A model file: raw bytes, a valid file with byte edits, or a *forged* file whose metadata
    and arrays are fuzzed but whose manifest and id are recomputed (so checks go deep)."""
    b = Bytes(data)
    mode = b.byte() % 3  # 0: forged (zero bytes keep the valid file), 1: byte edits, 2: raw bytes
    good = good_model_arrays()
    if mode == 2:
        raw = b.rest()
    elif mode == 1:
        raw = bytearray(_npz(good))
        for _ in range(1 + b.byte() % 8):
            raw[(b.byte() << 8 | b.byte()) * 31 % len(raw)] = b.byte()
        raw = bytes(raw[: len(raw) - (b.byte() % 3) * b.byte()])
    else:
        meta = json.loads(good["__meta__"].tobytes())
        meta.pop("model_id")
        for key in ("channels", "classifier", "engine", "format_version"):
            if b.byte() % 3 == 1:
                meta[key] = b.value()
        arrays = {k: v for k, v in good.items() if k != "__meta__"}
        for key in list(arrays):
            op = b.byte() % 6
            if op == 1:
                del arrays[key]
            elif op == 2:
                k = 1 + b.byte() % 12
                arrays[key] = np.frombuffer(b.take(8 * k).ljust(8 * k, b"\0"), "<f8")
            elif op == 3:
                shape = (b.byte() % 5, b.byte() % 5)
                arrays[key] = np.full(shape, b.float_())
        meta["arrays"] = {k: {"shape": list(a.shape), "dtype": a.dtype.str, "sha256": _sha(a)} for k, a in arrays.items()}
        meta["model_id"] = _content_id(meta, arrays)
        raw = _npz({"__meta__": np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays})
    return raw


def _model_path(data: bytes) -> Path:
    p = TMP / f"intentd-fuzz-{os.getpid()}.npz"
    p.write_bytes(model_input(data))
    return p


def model_file_target(data: bytes) -> str:
    """``daemon.core.model.load_model`` itself: ArtifactError is the only specified refusal."""
    try:
        load_model(_model_path(data))
    except ArtifactError:
        return "rejected:artifact"
    return "ok"


def model_registry_target(data: bytes) -> str:
    """The daemon's model loading path (ModelRegistry.resolve, as on stream start and SIGHUP)."""
    from daemon.config import ServiceConfig
    from daemon.service.models import ModelRegistry

    p = _model_path(data)
    model, reason = ModelRegistry(ServiceConfig(default_model=str(p)), TMP).resolve("fuzz")
    return "ok" if model is not None else "rejected:model"


MONITOR_KEYS = {  # leaf -> (key, template of a valid message, or None for an EEG chunk)
    "eeg": ("intentd/s01/eeg", None),
    "info": ("intentd/s01/info", EXAMPLES["info"][1]),
    "markers": ("intentd/s01/markers", EXAMPLES["marker"][1]),
    "decision": ("intentd/s01/decision", {**EXAMPLES["decision"][1], "p_rest": 0.2}),
    "directive": ("intentd/s01/directive", EXAMPLES["directive"][1]),
    "status": ("intentd/s01/status", EXAMPLES["status"][1]),
    "daemon_streams": ("intentd/daemon/d1/streams", {"version": 1, "type": "daemon_streams", "daemon": "d1",
                                                     "members": ["d1"], "streams": ["s01"], "t": 1.0}),
    "robot_state": ("intentd/robot/state", {**EXAMPLES["robot_state"][1],
                                            "fetch": {"n": 1, "side": "left", "outcome": "running", "t_start": 2.0}}),
    "estop": ("intentd/robot/estop", EXAMPLES["estop"][1]),
    "calibration": ("intentd/s01/calibration", EXAMPLES["calibration"][1]),
    "token": ("intentd/daemon/d1", None),
}


def monitor_target(data: bytes) -> str:
    """Every key the monitor reads through ``MonitorState.ingest``, then the page's view: the
    ingest never raises, and the view always encodes as strict JSON (no NaN) for the browser."""
    from daemon.config.monitor import MonitorConfig
    from daemon.monitor.state import MonitorState
    from daemon.wire import encode_chunk

    # A new state per input (the stream described), so that an outcome depends on its input alone.
    state = MonitorState(MonitorConfig(quality_window_s=0.5, max_streams=4))
    state.ingest(*MONITOR_KEYS["info"][:1], json.dumps(EXAMPLES["info"][1]).encode())
    b = Bytes(data)
    leaf = list(MONITOR_KEYS)[b.byte() % len(MONITOR_KEYS)]
    key, template = MONITOR_KEYS[leaf]
    kind = "put"
    if leaf == "token":
        kind = "put" if b.byte() & 1 else "delete"
        payload = b""
    elif template is not None:
        payload = json_input(b, template)
    elif b.byte() % 2:  # a chunk of the described stream (3 channels, desc_id 7), values fuzzed
        n = 1 + b.byte() % 96
        body = np.frombuffer(b.take(12 * n).ljust(12 * n, b"\0"), "<f4").reshape(n, 3)
        payload = encode_chunk(body, int.from_bytes(b.take(2).ljust(2, b"\0"), "little"), 0.0, 7)
    else:
        payload = b.rest()
    outcome = state.ingest(key, payload, kind, received=float(b.byte()))
    state.tick(1000.0)
    json.dumps(state.snapshot(1000.0), allow_nan=False)
    return "ok" if outcome in ("ok", "need_info", "ignored") else outcome


TARGETS: dict[str, Callable[[bytes], str]] = {
    "chunk": chunk_target,
    **{name: _json_target(name) for name in EXAMPLES},
    "robot_commands": robot_commands_target,
    "config": config_target,
    "config_bytes": config_bytes_target,
    "model_file": model_file_target,
    "model_registry": model_registry_target,
    "monitor": monitor_target,
}
