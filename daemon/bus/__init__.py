"""Bus layer: Zenoh sessions and the hand-off from Zenoh threads into asyncio. Knows wire, not features."""

from daemon.bus.handoff import (
    Backlog,
    Received,
    declare_loop_liveliness_subscriber,
    declare_loop_subscriber,
    query_to_loop,
)
from daemon.bus.ports import free_port
from daemon.bus.session import open_session, session_scope, zenoh_config

__all__ = [
    "Backlog",
    "Received",
    "declare_loop_liveliness_subscriber",
    "declare_loop_subscriber",
    "free_port",
    "open_session",
    "query_to_loop",
    "session_scope",
    "zenoh_config",
]
