"""JSON messages of wire v1: stream description, marker, decision, directive, status, robot state, e-stop.

Each message is a pydantic model; ``decode_*`` turns bytes into a validated model or raises
:class:`WireError`; ``encode`` is ``model.model_dump_json()``. Unknown fields are ignored so
that a newer minor producer does not break an older consumer; an unknown ``version`` is refused.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from daemon.wire.eeg import DTYPE_NAMES, MAX_CHANNELS
from daemon.wire.errors import WireError

VERSION = 1
MAX_JSON_BYTES = 1 << 20

Finite = Annotated[float, Field(allow_inf_nan=False)]
Prob = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]


class _Message(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)
    version: Literal[1] = 1

    def encode(self) -> bytes:
        return self.model_dump_json().encode()


class StreamInfo(_Message):
    type: Literal["stream_info"] = "stream_info"
    stream: str = Field(min_length=1, max_length=128)
    channels: list[Annotated[str, Field(min_length=1, max_length=64)]] = Field(
        min_length=1, max_length=MAX_CHANNELS
    )
    sfreq: Annotated[float, Field(gt=0, le=100_000, allow_inf_nan=False)]
    dtype: Literal["float32", "float64", "int16", "int32"] = "float32"
    units: Literal["V", "mV", "uV"] = "uV"
    scale: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    desc_id: int = Field(ge=0, le=2**32 - 1)
    source: str = ""
    subject: str = ""

    @field_validator("channels")
    @classmethod
    def _unique(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError("channel names must be unique")
        return v

    @property
    def dtype_code(self) -> int:
        return DTYPE_NAMES[self.dtype]

    @property
    def to_microvolts(self) -> float:
        """Factor from raw values to microvolts."""
        return self.scale * {"V": 1e6, "mV": 1e3, "uV": 1.0}[self.units]


class Marker(_Message):
    type: Literal["marker"] = "marker"
    label: str = Field(min_length=1, max_length=64)
    t: Finite
    seq: int | None = Field(default=None, ge=0)
    duration: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None


DecisionLabel = Literal["left", "right", "none"]
DecisionReason = Literal[
    "ok", "below_threshold", "no_majority", "warmup", "artifact", "invalid_window", "late"
]


class Decision(_Message):
    type: Literal["decision"] = "decision"
    stream: str = Field(min_length=1, max_length=128)
    label: DecisionLabel
    p_left: Prob | None
    p_right: Prob | None
    reason: DecisionReason
    votes_left: int = Field(ge=0)
    votes_right: int = Field(ge=0)
    seq: int = Field(ge=0)
    t_source: Finite
    t_published: Finite
    model_id: str = ""
    daemon: str = ""
    p_rest: Prob | None = None  # p(rest) of a model with a rest stage, else null

    @field_validator("p_right")
    @classmethod
    def _sum_to_one(cls, v: float | None, info) -> float | None:
        p_left = info.data.get("p_left")
        if (v is None) != (p_left is None):
            raise ValueError("p_left and p_right are both null or both numbers")
        if v is not None and p_left is not None and not math.isclose(v + p_left, 1.0, abs_tol=1e-6):
            raise ValueError("p_left + p_right must be 1")
        return v


DirectiveSide = Literal["left", "right", "none"]
DirectiveMode = Literal["self_paced", "cued"]
DIRECTIVE_ID = r"^[0-9a-f]{32}$"  # uuid4().hex: unique across daemons, so a failover cannot collide


class Directive(_Message):
    """One committed intention: published once, acted on once (by ``id``).

    ``side`` ``none`` is cued mode's explicit "no decision" for a cue, never sent self-paced.
    ``probability`` is null when no prediction lay behind it (a robot does not act on that).
    """

    type: Literal["directive"] = "directive"
    id: str = Field(pattern=DIRECTIVE_ID)
    stream: str = Field(min_length=1, max_length=128)
    side: DirectiveSide
    probability: Prob | None
    evidence: Finite
    rise_s: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
    mode: DirectiveMode = "self_paced"
    seq: int = Field(ge=0)
    t_source: Finite
    t_published: Finite
    cue: str | None = Field(default=None, min_length=1, max_length=64)
    t_cue: Finite | None = None
    model_id: str = ""
    daemon: str = ""

    @model_validator(mode="after")
    def _cue_consistent(self) -> Directive:
        if (self.cue is None) != (self.t_cue is None):
            raise ValueError("cue and t_cue are both null or both set")
        if self.mode == "cued" and self.cue is None:
            raise ValueError("a cued directive names its cue")
        if self.mode == "self_paced" and (self.cue is not None or self.side == "none"):
            raise ValueError("a self-paced directive has a side and no cue")
        return self


class Status(_Message):
    type: Literal["status"] = "status"
    stream: str
    state: Literal["waiting_info", "running", "stale", "error"]
    samples_in: int = 0
    samples_dropped: dict[str, int] = Field(default_factory=dict)
    chunks_rejected: dict[str, int] = Field(default_factory=dict)
    gaps: int = 0
    predictions: int = 0
    decisions: int = 0
    directives: int = 0
    directives_late: int = 0
    cues: int = 0
    abstained: dict[str, int] = Field(default_factory=dict)
    latency_ms: dict[str, float | None] = Field(default_factory=dict)
    model_id: str = ""
    error: str | None = None
    last_rejection: str | None = None
    t: float = 0.0


FetchOutcome = Literal["running", "delivered", "dropped", "grasp_failed", "aborted"]


class RobotFetch(BaseModel):
    """The robot's latest fetch: its number (1, 2, ... since the adapter started), side and outcome."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    n: int = Field(ge=1)
    side: Literal["left", "right"]
    outcome: FetchOutcome
    t_start: Finite  # wall clock (Unix s)


class RobotState(_Message):
    type: Literal["robot_state"] = "robot_state"
    t: Finite
    task: str
    target: str | None = None
    ee_pos: list[Finite]
    q: list[Finite]
    qd: list[Finite]
    holding: bool = False
    stopped: bool = False
    reason: str | None = None
    fetch: RobotFetch | None = None


Setting = Annotated[str, Field(max_length=256)] | Finite | bool | list[Finite] | None


class Calibration(_Message):
    """``intentd calibrate``'s progress and result on ``<prefix>/<stream>/calibration``."""

    type: Literal["calibration"] = "calibration"
    stream: str = Field(min_length=1, max_length=128)
    state: Literal["recording", "training", "done", "failed"]
    trials_done: int = Field(ge=0)
    trials: int = Field(ge=1)
    model_id: str = Field("", max_length=128)
    cv_accuracy: Prob | None = None
    settings: dict[Annotated[str, Field(max_length=64)], Setting] = Field(default_factory=dict, max_length=32)
    expected: dict[Annotated[str, Field(max_length=64)], Finite | None] = Field(default_factory=dict, max_length=32)
    error: str | None = Field(None, max_length=1024)
    t: Finite


class EStop(_Message):
    type: Literal["estop"] = "estop"
    engage: bool
    reason: str = ""


M = TypeVar("M", bound=_Message)


def decode_json(payload: bytes | bytearray | memoryview, model: type[M]) -> M:
    """Parse and validate one JSON message of type ``model``; raise WireError naming the fault."""
    raw = bytes(payload)
    if len(raw) > MAX_JSON_BYTES:
        raise WireError("size", f"JSON message of {len(raw)} bytes exceeds {MAX_JSON_BYTES}")
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise WireError("malformed", f"not UTF-8 JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise WireError("malformed", "JSON message must be an object")
    if obj.get("version") != VERSION:
        raise WireError("version", f"unknown message version {obj.get('version')!r} (expected {VERSION})")
    expected_type = model.model_fields["type"].default
    if obj.get("type") != expected_type:
        raise WireError("type", f"message type {obj.get('type')!r}, expected {expected_type!r}")
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        raise WireError("value", f"{expected_type}: {where}: {first['msg']}") from None
