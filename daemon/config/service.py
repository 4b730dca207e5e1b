"""The long-running service: streams, models, status, systemd."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from daemon.config.base import Section


class ServiceConfig(Section):
    model_dir: str = Field("models", description="directory of model artifacts <stream>.npz / <subject>.npz")
    default_model: str | None = Field(
        None, description="model used when no per-stream/per-subject file exists (path)"
    )
    stale_after_s: float = Field(1.0, gt=0, le=3600, description="a stream with no chunk for this long is stale")
    max_data_age_s: float = Field(
        1.0, gt=0, le=3600,
        description="a decision whose newest sample arrived longer ago than this (a stalled daemon working off a "
        "backlog) is published as label none, reason late, and counted",
    )
    close_after_s: float = Field(30.0, gt=0, le=86400, description="a stale stream session is closed after this long")
    status_hz: float = Field(1.0, gt=0, le=100, description="status messages per second per stream")
    queue_chunks: int = Field(
        1024, ge=1, le=1_000_000, description="bound of the per-stream chunk queue (excess is dropped and counted)"
    )
    max_streams: int = Field(256, ge=1, le=65536, description="streams served at once (more are refused and counted)")
    workers: int = Field(
        1, ge=1, le=64,
        description="worker processes on this machine; each joins the daemon membership and streams are shared "
        "by rendezvous hashing over all daemons of all machines (docs/scaling.md)",
    )
    model_poll_s: float = Field(
        1.0, ge=0, le=3600,
        description="how often the model file of each served stream is checked (path, size, mtime); a changed "
        "file is loaded and served without a restart, a bad one refused with its reason on the status "
        "(last_rejection); 0: only on SIGHUP",
    )
    watchdog: bool = Field(True, description="send WATCHDOG=1 to systemd when WATCHDOG_USEC is set")
    blas_threads: int = Field(1, ge=1, le=256, description="BLAS threads of the live path (1: scale with processes)")
    fast_mode: bool = Field(
        False, description="float32 kernel products and the incremental tangent projection (measured error "
        "bound, see docs/performance.md); off = exact mode"
    )
    daemon_id: str | None = Field(
        None, pattern=r"^[^/*$?#\s]+$",
        description="id of this daemon (liveliness token <prefix>/daemon/<id>, the key of its share of streams); "
        "default host-pid; set a stable one so that a restarted daemon takes back the same streams",
    )
    log_level: Literal["debug", "info", "warning", "error"] = Field("info", description="log level")
    cue_markers: list[Literal["go", "left", "right"]] = Field(
        ["go", "left", "right"], min_length=1,
        description="decision.mode cued: marker labels that are cues (only [go] when the source also "
        "publishes go cues after its left/right instructions)",
    )
