"""The operator's console (``intentd monitor``): where it listens, who may reach it, what it tracks."""

from __future__ import annotations

import ipaddress

from pydantic import Field, model_validator

from daemon.config.base import Section


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1 or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class MonitorConfig(Section):
    host: str = Field(
        "127.0.0.1", min_length=1,
        description="address the web page listens on; anything but loopback needs monitor.token (docs/security.md)",
    )
    port: int = Field(8090, ge=0, le=65535, description="TCP port of the page (0: any free port, printed at start)")
    token: str | None = Field(
        None, min_length=16,
        description="shared secret a browser must present (?token=... once, then a cookie); required when host "
        "is not loopback; set it by INTENTD__MONITOR__TOKEN rather than in a shared file",
    )
    push_hz: float = Field(10.0, ge=1, le=60, description="updates pushed to each open page per second")
    max_streams: int = Field(32, ge=1, le=1024, description="streams tracked at once (more are refused and counted)")
    max_clients: int = Field(8, ge=1, le=256, description="pages connected at once (more are refused)")
    history_s: float = Field(30.0, ge=5, le=600, description="seconds of probabilities and events kept per stream")
    quality_window_s: float = Field(2.0, ge=0.5, le=30, description="EEG seconds each signal-quality figure is computed on")
    quality_hz: float = Field(2.0, gt=0, le=20, description="signal-quality updates per stream per second")
    flat_uv: float = Field(0.5, gt=0, description="a channel whose standard deviation is below this (uV) is flat")
    rail_uv: float = Field(
        5000.0, gt=0,
        description="a channel reaching this absolute value (uV), or sitting at its own extreme for clip_fraction "
        "of the window, is railed/clipped",
    )
    clip_fraction: float = Field(0.05, gt=0, le=1, description="fraction of samples at the window's extreme that means clipped")
    line_ratio: float = Field(
        1.0, gt=0,
        description="power within 1 Hz of 50 or 60 Hz over the power of 1-40 Hz above which a channel has line noise",
    )
    variance_ratio: float = Field(
        20.0, gt=1,
        description="a channel whose variance is this many times above or below the median of all channels, or of "
        "its own recent windows, is marked deviant",
    )
    stale_after_s: float = Field(2.0, gt=0, le=3600, description="a stream or robot silent this long is shown stale")

    @model_validator(mode="after")
    def _token_off_loopback(self) -> MonitorConfig:
        if not is_loopback(self.host) and self.token is None:
            raise ValueError(f"monitor.host {self.host!r} is not loopback: set monitor.token (the page would be "
                             "open to the network without one)")
        return self
