"""Opening Zenoh sessions from :class:`BusConfig` (peer, client or router mode)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager

import zenoh

from daemon.config.bus import BusConfig

_log_initialised = False

# Reconnection after a router restart (verified in tests/test_hardening_faults.py): Zenoh client
# and peer sessions keep retrying their ``connect`` endpoints and re-declare subscribers,
# publishers and liveliness tokens on the new link. Zenoh's default retry starts at 1 s and
# backs off to 4 s; we start at 100 ms and cap at 1 s so a restarted router is found within
# ~1 s. Applied only where the user's JSON5 file leaves ``connect/retry`` unset.
RECONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2.0}


def zenoh_config(bus: BusConfig) -> zenoh.Config:
    """Build a zenoh.Config: the optional JSON5 file first, then our keys on top."""
    conf = zenoh.Config.from_file(bus.zenoh_config_file) if bus.zenoh_config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(bus.mode))
    if bus.connect:
        conf.insert_json5("connect/endpoints", json.dumps(bus.connect))
    if bus.listen:
        conf.insert_json5("listen/endpoints", json.dumps(bus.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast_scouting))
    # Liveliness of a peer that vanishes without closing its link (host lost, frozen) ends
    # when the lease expires: 1 s instead of Zenoh's 10 s, so failover fits in ~3 s.
    conf.insert_json5("transport/link/tx/lease", json.dumps(bus.lease_ms))
    conf.insert_json5("transport/link/tx/keep_alive", json.dumps(bus.keep_alive))
    if json.loads(conf.get_json("connect/retry")) is None:
        conf.insert_json5("connect/retry", json.dumps(RECONNECT_RETRY))
    return conf


def open_session(bus: BusConfig) -> zenoh.Session:
    """Open a session; the caller closes it (or use :func:`session_scope`)."""
    global _log_initialised
    if not _log_initialised:
        zenoh.init_log_from_env_or("error")
        _log_initialised = True
    return zenoh.open(zenoh_config(bus))


@contextmanager
def session_scope(bus: BusConfig) -> Iterator[zenoh.Session]:
    session = open_session(bus)
    try:
        yield session
    finally:
        session.close()
