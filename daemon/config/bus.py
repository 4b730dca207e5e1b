"""Zenoh deployment: mode, endpoints, scouting, key prefix."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from pydantic import Field

from daemon.config.base import Section


class BusConfig(Section):
    mode: Literal["peer", "client", "router"] = Field(
        "peer", description="Zenoh mode: peer (single machine, no router), client (to routers), router"
    )
    connect: list[str] = Field(
        default_factory=list,
        description="endpoints to connect to, e.g. tcp/192.168.1.10:7447 (routers in client mode)",
    )
    listen: list[str] = Field(
        default_factory=list, description="endpoints to listen on, e.g. tcp/127.0.0.1:7447"
    )
    multicast_scouting: bool = Field(
        True, description="discover peers/routers on the LAN by UDP multicast"
    )
    prefix: str = Field(
        "intentd", min_length=1, pattern=r"^[^*$?#\s]+$", description="first chunks of every key expression"
    )
    lease_ms: int = Field(
        1000, ge=100, le=600_000,
        description="Zenoh link lease announced to peers (transport/link/tx/lease): a silent link is closed after "
        "this long, so a lost host's liveliness tokens vanish (failover detection, docs/scaling.md); Zenoh's "
        "default is 10000",
    )
    keep_alive: int = Field(
        4, ge=1, le=64,
        description="keep-alive messages per lease period (transport/link/tx/keep_alive) on an idle link",
    )
    zenoh_config_file: str | None = Field(
        None, description="path to a full Zenoh JSON5 config (ACL, TLS); the keys above override it"
    )

    def with_overrides(self, connect: Sequence[str] = (), mode: str | None = None) -> BusConfig:
        """This section with command-line overrides: extra ``connect`` endpoints, another ``mode``."""
        tree = self.model_dump()
        if connect:
            tree["connect"] = [*self.connect, *connect]
        if mode:
            tree["mode"] = mode
        return BusConfig.model_validate(tree)
