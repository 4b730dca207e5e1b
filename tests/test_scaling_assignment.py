"""Rendezvous assignment (pure) and the membership state that feeds it; the shard migration."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.config import ConfigError, parse_config
from daemon.service.assignment import assign, moved, owner, shares, weight
from daemon.service.membership import Membership

STREAMS = [f"subject{i:03d}" for i in range(3000)]


def test_weight_distinguishes_long_names():
    a, b = "x" * 64 + "a", "x" * 64 + "b"  # differ only beyond the 64-byte key
    assert weight(a, "d0") != weight(b, "d0")


def test_weight_is_pinned():
    """Every daemon of a deployment must compute the same weights (in every process, on every
    machine: ``hash()`` would not): changing the hash is a wire-level change."""
    assert weight("s1", "d0") == 0x539CC0B685988024


def test_owner_does_not_depend_on_member_order():
    members = [f"d{k}" for k in range(5)]
    for s in STREAMS[:200]:
        assert owner(s, members) == owner(s, reversed(members)) == owner(s, set(members))
    assert owner("s", []) is None


def test_balance_over_many_streams():
    members = ["host-a-w0", "host-a-w1", "host-b-w0", "host-c-w0"]
    counts = np.array(list(shares(assign(STREAMS, members), members).values()))
    fair = len(STREAMS) / len(members)
    # Binomial(3000, 1/4): sd ~ 24 streams; 4.5 sd either side.
    assert np.all(np.abs(counts - fair) < 110), counts


def test_balance_24_streams_3_daemons_is_binomial():
    """Stateless hashing balances like balls in bins: over many id sets, the largest share of
    24 streams on 3 daemons exceeds 1.5x the fair share (12) in about 8 % of them."""
    streams = STREAMS[:24]
    over = [max(shares(assign(streams, [f"h{k}-{i}" for i in range(3)])).values()) > 12 for k in range(400)]
    assert 0.02 < np.mean(over) < 0.16


@pytest.mark.parametrize("n", [2, 3, 5])
def test_join_moves_only_to_the_joiner_and_leave_only_from_the_leaver(n):
    members = [f"d{k}" for k in range(n)]
    before = assign(STREAMS, members)
    after_join = assign(STREAMS, [*members, "new"])
    mv = moved(before, after_join)
    assert mv and all(after_join[s] == "new" for s in mv)
    assert mv == {s for s, m in after_join.items() if m == "new"}
    # ... about its fair share of them.
    assert abs(len(mv) - len(STREAMS) / (n + 1)) < 5 * np.sqrt(len(STREAMS) / (n + 1))
    after_leave = assign(STREAMS, members[1:])
    assert moved(before, after_leave) == {s for s, m in before.items() if m == members[0]}
    # Rejoin under the same id: exactly the streams it had come back.
    assert assign(STREAMS, members) == before


def test_membership_follows_tokens_and_keeps_itself():
    m = Membership("me", "intentd")
    assert m.members == {"me"} and all(m.serves(s) for s in STREAMS[:50])
    assert m.apply("intentd/daemon/other", True)
    assert not m.apply("intentd/daemon/other", True)  # repeated put: no change
    assert not m.apply("intentd/daemon/me", False)  # our own token never leaves our view
    assert not m.apply("intentd/robot/x", True) and not m.apply("other/daemon/x", True)
    assert m.members == {"me", "other"}
    ours = {s for s in STREAMS[:200] if m.serves(s)}
    assert ours == {s for s in STREAMS[:200] if owner(s, ["me", "other"]) == "me"}
    assert 50 < len(ours) < 150
    assert m.apply("intentd/daemon/other", False) and m.members == {"me"} and m.changes == 2


def test_old_shard_setting_is_refused_with_the_migration():
    for tree, env in (({"service": {"shard": 1, "workers": 2}}, {}), ({}, {"INTENTD__SERVICE__SHARD": "0"})):
        with pytest.raises(ConfigError, match="service.shard was removed.*scaling.md"):
            parse_config(tree, env)
    assert parse_config({"service": {"workers": 2}}, {}).service.workers == 2


def test_daemon_id_is_one_key_chunk():
    with pytest.raises(ConfigError, match="service.daemon_id"):
        parse_config({"service": {"daemon_id": "a/b"}}, {})


def test_lease_and_keep_alive_reach_the_zenoh_config():
    """Failover detection of a lost host is one lease: the bus settings must reach Zenoh."""
    import json

    from daemon.bus import zenoh_config
    from daemon.config import BusConfig

    conf = zenoh_config(BusConfig(lease_ms=1500, keep_alive=3))
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1500
    assert json.loads(conf.get_json("transport/link/tx/keep_alive")) == 3
    assert json.loads(zenoh_config(BusConfig()).get_json("transport/link/tx/lease")) == 1000
