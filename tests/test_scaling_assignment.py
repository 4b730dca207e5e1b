"""Rendezvous assignment with bounded loads (pure) and the membership state that feeds it; the
shard migration."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.config import ConfigError, parse_config
from daemon.service.assignment import (
    LOAD_EPS,
    assign,
    capacity,
    moved,
    owner,
    placement_order,
    rendezvous,
    shares,
    weight,
)
from daemon.service.membership import Membership

STREAMS = [f"subject{i:03d}" for i in range(3000)]


def test_weight_distinguishes_long_names():
    a, b = "x" * 64 + "a", "x" * 64 + "b"  # differ only beyond the 64-byte key
    assert weight(a, "d0") != weight(b, "d0")


def test_weight_is_pinned():
    """Every daemon of a deployment must compute the same weights (in every process, on every
    machine: ``hash()`` would not): changing the hash is a wire-level change."""
    assert weight("s1", "d0") == 0x539CC0B685988024


def test_placement_is_pinned():
    """The placement order and the bounded assignment are part of what every daemon must agree
    on, like the weights: a change is a wire-level change."""
    assert placement_order("s1").hex() == "8822d6d64477fee2"
    assert assign(["a", "b", "c", "d", "e"], ["x", "y"]) == {"a": "x", "b": "x", "c": "y", "d": "x", "e": "y"}


def test_owner_does_not_depend_on_member_order():
    members = [f"d{k}" for k in range(5)]
    for s in STREAMS[:200]:
        assert owner(s, members) == owner(s, reversed(members)) == owner(s, set(members))
    assert owner("s", []) is None


def test_balance_over_many_streams():
    members = ["host-a-w0", "host-a-w1", "host-b-w0", "host-c-w0"]
    counts = np.array(list(shares(rendezvous(STREAMS, members), members).values()))
    fair = len(STREAMS) / len(members)
    # Binomial(3000, 1/4): sd ~ 24 streams; 4.5 sd either side.
    assert np.all(np.abs(counts - fair) < 110), counts


def test_balance_24_streams_3_daemons_is_binomial():
    """Plain hashing balances like balls in bins: over many id sets, the largest share of
    24 streams on 3 daemons exceeds 1.5x the fair share (12) in about 8 % of them."""
    streams = STREAMS[:24]
    over = [max(shares(rendezvous(streams, [f"h{k}-{i}" for i in range(3)])).values()) > 12 for k in range(400)]
    assert 0.02 < np.mean(over) < 0.16


@pytest.mark.parametrize("n", [2, 3, 5])
def test_plain_join_moves_only_to_the_joiner_and_leave_only_from_the_leaver(n):
    members = [f"d{k}" for k in range(n)]
    before = rendezvous(STREAMS, members)
    after_join = rendezvous(STREAMS, [*members, "new"])
    mv = moved(before, after_join)
    assert mv and all(after_join[s] == "new" for s in mv)
    assert mv == {s for s, m in after_join.items() if m == "new"}
    # ... about its fair share of them.
    assert abs(len(mv) - len(STREAMS) / (n + 1)) < 5 * np.sqrt(len(STREAMS) / (n + 1))
    after_leave = rendezvous(STREAMS, members[1:])
    assert moved(before, after_leave) == {s for s, m in before.items() if m == members[0]}
    # Rejoin under the same id: exactly the streams it had come back.
    assert rendezvous(STREAMS, members) == before


# -- bounded loads ------------------------------------------------------------------------------
@pytest.mark.parametrize(("n_streams", "n_members"), [(24, 3), (100, 5), (7, 3), (1, 4), (3000, 4), (50, 7)])
@pytest.mark.parametrize("eps", [LOAD_EPS, 0.05, 0.5])
def test_bounded_loads_respect_the_bound_and_place_every_stream(n_streams, n_members, eps):
    streams = STREAMS[:n_streams]
    for k in range(20 if n_streams < 1000 else 2):
        members = [f"b{k}-{i}" for i in range(n_members)]
        a = assign(streams, members, eps)
        assert set(a) == set(streams) and set(a.values()) <= set(members)
        cap = capacity(n_streams, n_members, eps)
        assert cap == -(-int(round((1 + float(eps)) * n_streams * 1000)) // (n_members * 1000))
        assert max(shares(a, members).values()) <= cap


def test_default_bound_meets_the_scaleout_figures():
    """ceil(1.2 x the mean): max / mean share <= 1.25 at 3 x 24 and at 5 x 100 for any ids,
    where plain hashing often exceeds it."""
    for n_streams, n_members in ((24, 3), (100, 5)):
        mean = n_streams / n_members
        worst = worst_plain = 0.0
        for k in range(100):
            members = [f"f{k}-{i}" for i in range(n_members)]
            worst = max(worst, max(shares(assign(STREAMS[:n_streams], members)).values()) / mean)
            worst_plain = max(worst_plain, max(shares(rendezvous(STREAMS[:n_streams], members)).values()) / mean)
        assert worst <= 1.25 < worst_plain


def test_bounded_assignment_is_a_pure_function_of_the_two_sets():
    rng = np.random.default_rng(3)
    streams, members = STREAMS[:200], [f"m{k}" for k in range(6)]
    want = assign(streams, members)
    for _ in range(5):
        s, m = list(rng.permutation(streams)), list(rng.permutation(members))
        assert assign(s, m) == want
        assert assign(set(s) | set(s[:10]), (x for x in m)) == want  # duplicates, any iterable
    assert assign(streams, []) == {} and assign([], members) == {}


def test_bounded_equals_plain_rendezvous_when_the_bound_never_binds():
    members = [f"d{k}" for k in range(5)]
    # cap = ceil(5 * n / 5) = n: no member is ever full.
    assert assign(STREAMS[:500], members, eps=len(members) - 1) == rendezvous(STREAMS[:500], members)
    # Where plain hashing overloads a member, the default bound binds.
    streams, three = STREAMS[:24], members[:3]
    assert max(shares(rendezvous(streams, three)).values()) > capacity(24, 3)
    assert assign(streams, three) != rendezvous(streams, three)


@pytest.mark.parametrize(("n_streams", "n_members"), [(24, 3), (100, 5)])
def test_bounded_loads_move_few_streams_on_join_and_leave(n_streams, n_members):
    """A join moves about the joiner's share (it is the only member that gains much); a leave
    moves the leaver's streams and a few more (the bound rises, spilled streams may return)."""
    streams = STREAMS[:n_streams]
    join, to_joiner, leave_extra, add = [], [], [], []
    for k in range(60):
        members = [f"j{k}-{i}" for i in range(n_members)]
        before = assign(streams, members)
        after = assign(streams, [*members, "new"])
        mv = moved(before, after)
        join.append(len(mv))
        to_joiner.append(sum(after[s] == "new" for s in mv))
        gone = {s for s, m in before.items() if m == members[0]}
        leave_extra.append(len(moved(before, assign(streams, members[1:])) - gone))
        add.append(len(moved(before, assign([*streams, "extra"], members))))
        assert assign(streams, members) == before  # a rejoin restores every stream's owner
    fair_join = n_streams / (n_members + 1)
    assert np.mean(join) <= 1.2 * fair_join
    assert np.sum(to_joiner) >= 0.85 * np.sum(join)
    assert np.mean(leave_extra) <= 0.05 * n_streams
    assert np.mean(add) <= 1.0  # a new stream moves less than one other on average


def test_membership_assigns_the_streams_it_has_seen():
    m = Membership("me", "intentd")
    m.apply("intentd/daemon/a", True)
    m.apply("intentd/daemon/b", True)
    for s in STREAMS[:30]:
        assert m.see(s, 0.0) is True
    assert m.see(STREAMS[0], 1.0) is False  # known: no change
    assert m.owners() == assign(STREAMS[:30], ["me", "a", "b"])
    assert {s for s in STREAMS[:30] if m.serves(s)} == {s for s, o in m.owners().items() if o == "me"}
    # A stream not seen yet (its description came first) is placed as if it were known.
    assert m.owner("late") == assign([*STREAMS[:30], "late"], ["me", "a", "b"])["late"]
    assert "late" not in m.streams
    # Streams silent for longer than the bound leave the assignment.
    m.see(STREAMS[1], 10.0)
    assert sorted(m.forget(10.0, 5.0)) == sorted(set(STREAMS[:30]) - {STREAMS[1]})
    assert m.owners() == assign([STREAMS[1]], ["me", "a", "b"])
    assert m.forget(10.0, 5.0) == []


def test_membership_follows_tokens_and_keeps_itself():
    m = Membership("me", "intentd")
    assert m.members == {"me"} and all(m.serves(s) for s in STREAMS[:50])
    assert m.apply("intentd/daemon/other", True)
    assert not m.apply("intentd/daemon/other", True)  # repeated put: no change
    assert not m.apply("intentd/daemon/me", False)  # our own token never leaves our view
    assert not m.apply("intentd/robot/x", True) and not m.apply("other/daemon/x", True)
    assert m.members == {"me", "other"}
    for s in STREAMS[:200]:
        m.see(s, 0.0)
    ours = {s for s in STREAMS[:200] if m.serves(s)}
    assert ours == {s for s, o in assign(STREAMS[:200], ["me", "other"]).items() if o == "me"}
    assert 80 <= len(ours) <= 120  # bounded: at most ceil(1.2 * 100)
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
