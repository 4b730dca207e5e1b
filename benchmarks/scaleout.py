"""Scale-out and failover: N daemon processes share M streams by membership; one is SIGKILLed and restarted.

    python benchmarks/scaleout.py                        # 3 daemons x 24 streams (the acceptance run)
    python benchmarks/scaleout.py --streams 9 --no-robot # the CI version (tests/test_scaling_failover.py)
    python benchmarks/scaleout.py --daemons 5 --streams 100 --no-robot --settle-timeout-s 120

A real router process (``intentd router``) and ``--daemons`` real daemon processes
(``intentd run``, ids ``node-0`` ...) on loopback; this process publishes every stream in real
time (4 channels, 160 Hz, chunks of 16: a decision per chunk), receives every decision and every
``<prefix>/daemon/<id>/streams`` status, and runs the robot adapter (MuJoCo, ruckig) on one
stream of the daemon that is killed. Phases:

1. settle: every stream decided by exactly one daemon; a 4 s window counts duplicates;
2. failover: SIGKILL (``--fault freeze``: SIGSTOP, a lost host) the daemon whose share is closest to
   the fair share while the robot fetches;
   each moved stream's time to its first decision from a survivor (``warmup``) and to its first
   full-window one (``failover_s``); decisions missing on the other streams; the robot's halt;
3. rejoin: the same id restarts; the streams that move back, decision gaps, chunks left undecided.

Prints one JSON object (stdout); logs on stderr. Timing is wall clock on one host; the robot's
stop times are simulated time (the adapter runs in step with the wall clock).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adapters.robot.adapter import RobotAdapter  # noqa: E402
from adapters.sources.publisher import StreamPublisher, make_stream_info  # noqa: E402
from daemon.bus import free_port, open_session  # noqa: E402
from daemon.config import BusConfig, IntentdConfig, RobotConfig  # noqa: E402
from daemon.core.model import save_model  # noqa: E402
from daemon.service.assignment import LOAD_EPS, assign, moved, rendezvous, shares  # noqa: E402
from tests.hardening_fixtures import start_router, stop_router  # noqa: E402
from tests.tiny_model import synthetic, tiny_model  # noqa: E402

SFREQ = 160.0
CHUNK = 16
CHANNELS = ("C3", "C4", "CZ", "PZ")


def log(msg: str) -> None:
    print(f"[scaleout {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def streams_of(assignment: dict[str, str], members: list[str]) -> dict[str, list[str]]:
    """``{member: its streams, sorted}`` of a ``{stream: owner}`` assignment."""
    return {m: sorted(s for s, o in assignment.items() if o == m) for m in members}


def held(owners: dict[str, set[str]], members: list[str]) -> dict[str, list[str]]:
    """``{member: the streams only it decided, sorted}`` from the daemons seen deciding each stream."""
    return {m: sorted(s for s, o in owners.items() if o == {m}) for m in members}


def balance_monte_carlo(n_streams: int, n_daemons: int, trials: int = 500) -> dict:
    """Over random daemon-id sets, bounded loads (the service's assignment) against plain
    rendezvous hashing: the largest share over the mean, how often it exceeds 1.25x and 1.5x,
    and the streams moved when a daemon joins (optimum: streams / (daemons + 1)), when one leaves
    beyond the leaver's own, and when one more stream appears."""
    streams = [f"p{i:02d}" for i in range(n_streams)]
    mean = n_streams / n_daemons
    out: dict[str, dict] = {}
    for name, fn in (("bounded", assign), ("plain", rendezvous)):
        worst, over_125, over_15, join, leave_extra, add = [], 0, 0, [], [], []
        for k in range(trials):
            ids = [f"mc{k}-{j}" for j in range(n_daemons)]
            a = fn(streams, ids)
            top = max(shares(a).values()) / mean
            worst.append(top)
            over_125 += top > 1.25
            over_15 += top > 1.5
            join.append(len(moved(a, fn(streams, [*ids, f"mc{k}-new"]))))
            own = {s for s, m in a.items() if m == ids[0]}
            leave_extra.append(len(moved(a, fn(streams, ids[1:])) - own))
            add.append(len(moved(a, fn([*streams, "extra"], ids))))
        out[name] = {"max_share_over_mean_worst": round(max(worst), 3),
                     "p_over_1_25x": over_125 / trials, "p_over_1_5x": over_15 / trials,
                     "moved_on_join_mean": round(float(np.mean(join)), 2),
                     "moved_on_leave_beyond_leaver_mean": round(float(np.mean(leave_extra)), 2),
                     "moved_per_new_stream_mean": round(float(np.mean(add)), 3),
                     "moved_per_new_stream_max": int(max(add))}
    out["trials"] = trials
    out["moved_on_join_optimum"] = round(n_streams / (n_daemons + 1), 2)
    return out


class Bench:
    def __init__(self, args, port: int, cfg_path: Path) -> None:
        self.args = args
        self.port = port
        self.cfg_path = cfg_path
        self.ids = [f"node-{k}" for k in range(args.daemons)]
        self.names = [f"p{i:02d}" for i in range(args.streams)]
        self.procs: dict[str, subprocess.Popen] = {}
        # (t_recv, stream, daemon, seq, reason)
        self.decisions: list[tuple[float, str, str, int, str]] = []
        self.published: list[tuple[float, str, int]] = []  # (t_put, stream, seq of the chunk's last sample)
        self.status: dict[str, dict] = {}  # daemon -> last DaemonStreams
        self.tokens: set[str] = set()
        self.publisher_lag_s = 0.0  # how far the real-time publishing loop fell behind, at most

    def start_daemon(self, daemon_id: str) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "INTENTD__SERVICE__DAEMON_ID": daemon_id,
               "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        self.procs[daemon_id] = subprocess.Popen(
            [sys.executable, "-m", "daemon", "run", "--config", str(self.cfg_path)], cwd=ROOT, env=env,
            stderr=None if self.args.verbose else subprocess.DEVNULL)

    async def wait(self, cond, timeout: float, what: str) -> float:
        t0 = time.monotonic()
        while not cond():
            if time.monotonic() - t0 > timeout:
                raise RuntimeError(f"timed out after {timeout} s waiting for {what}")
            await asyncio.sleep(0.02)
        return time.monotonic() - t0

    async def publish(self, client, stop: asyncio.Event) -> None:
        pubs = [StreamPublisher(client, "intentd", make_stream_info(n, list(CHANNELS), SFREQ, source="scaleout"))
                for n in self.names]
        data = [synthetic(seed=i, channels=CHANNELS).data.astype(np.float32) for i in range(len(self.names))]
        start, k = time.monotonic(), 0
        try:
            while not stop.is_set():
                for name, pub, x in zip(self.names, pubs, data, strict=True):
                    i = (k * CHUNK) % (len(x) - CHUNK)
                    seq = pub.seq
                    pub.publish(x[i : i + CHUNK], 1000.0 + seq / SFREQ)
                    self.published.append((time.time(), name, seq + CHUNK - 1))
                k += 1
                delay = start + k * CHUNK / SFREQ - time.monotonic()
                self.publisher_lag_s = max(self.publisher_lag_s, -delay)
                await asyncio.sleep(max(0.0, delay))
        finally:
            for pub in pubs:
                pub.close()

    # -- measures over the records ---------------------------------------------------------
    def window(self, t0: float, t1: float) -> list[tuple[float, str, str, int, str]]:
        return [d for d in self.decisions if t0 <= d[0] < t1]

    def owners(self, t0: float, t1: float) -> dict[str, set[str]]:
        out: dict[str, set[str]] = defaultdict(set)
        for _, s, daemon, _, _ in self.window(t0, t1):
            out[s].add(daemon)
        return out

    def duplicates(self, t0: float, t1: float) -> int:
        seen: dict[tuple[str, int], int] = defaultdict(int)
        for _, s, _, seq, _ in self.window(t0, t1):
            seen[(s, seq)] += 1
        return sum(n - 1 for n in seen.values() if n > 1)

    def undecided(self, streams: set[str], t0: float, t1: float) -> int:
        """Chunks of ``streams`` put in [t0, t1) for which no daemon published a decision."""
        decided = {(s, seq) for _, s, _, seq, _ in self.decisions}
        return sum(1 for t, s, seq in self.published if t0 <= t < t1 and s in streams and (s, seq) not in decided)

    def max_gap(self, streams: set[str], t0: float, t1: float) -> float:
        times: dict[str, list[float]] = defaultdict(list)
        for t, s, _, _, _ in self.window(t0, t1):
            if s in streams:
                times[s].append(t)
        gaps = [np.diff([t0, *ts, t1]).max() for s in streams for ts in [times.get(s, [])]]
        return float(max(gaps)) if gaps else float("nan")

    # -- the run ----------------------------------------------------------------------------
    async def run(self) -> dict:
        loop = asyncio.get_running_loop()
        bus = BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{self.port}"], multicast_scouting=False)
        client = open_session(bus)
        robot_z = open_session(bus)

        def on_decision(payload: bytes) -> None:
            d = json.loads(payload)
            self.decisions.append((time.time(), d["stream"], d["daemon"], d["seq"], d["reason"]))

        def on_status(payload: bytes) -> None:
            s = json.loads(payload)
            self.status[s["daemon"]] = s

        def on_token(key: str, alive: bool) -> None:
            (self.tokens.add if alive else self.tokens.discard)(key.rsplit("/", 1)[-1])

        subs = [
            client.declare_subscriber("intentd/*/decision", lambda s: loop.call_soon_threadsafe(
                on_decision, s.payload.to_bytes())),
            client.declare_subscriber("intentd/daemon/*/streams", lambda s: loop.call_soon_threadsafe(
                on_status, s.payload.to_bytes())),
            client.liveliness().declare_subscriber("intentd/daemon/*", lambda s: loop.call_soon_threadsafe(
                on_token, str(s.key_expr), str(s.kind).endswith("PUT")), history=True),
        ]
        stop_pub = asyncio.Event()
        stop_robot = asyncio.Event()
        publisher = robot_task = adapter = None
        out: dict = {"fault": self.args.fault, "daemons": self.args.daemons, "streams": self.args.streams, "channels": len(CHANNELS),
                     "sfreq": SFREQ, "chunk": CHUNK, "ids": self.ids}
        try:
            for i in self.ids:
                self.start_daemon(i)
            await self.wait(lambda: self.tokens >= set(self.ids), 60, "every daemon's token")
            publisher = asyncio.create_task(self.publish(client, stop_pub))
            settled = lambda: set(self.names) <= {s for _, s, _, _, r in self.decisions if r != "warmup"}  # noqa: E731
            await self.wait(settled, self.args.settle_timeout_s, "full-window decisions on every stream")
            log("settled; measuring the assignment")
            await asyncio.sleep(1.0)
            t0 = time.time()
            await asyncio.sleep(4.0)
            t1 = time.time()
            owners = self.owners(t0, t1)
            per = {d: sorted(s for s, o in owners.items() if o == {d}) for d in self.ids}
            out["streams_per_daemon"] = {d: len(v) for d, v in per.items()}
            out["status_streams_per_daemon"] = {d: len(self.status[d]["streams"]) for d in self.ids}
            # Which streams, not only how many: from the decisions, and as each daemon's status lists them.
            out["streams_of_daemon"] = per
            out["status_streams_of_daemon"] = {d: sorted(self.status[d]["streams"]) for d in self.ids}
            out["exclusive"] = all(len(owners[s]) == 1 for s in self.names)
            out["max_share_over_fair"] = round(max(out["streams_per_daemon"].values())
                                               / (len(self.names) / len(self.ids)), 3)
            out["duplicate_decisions"] = self.duplicates(t0, t1)
            expected = assign(self.names, self.ids)
            out["load_eps"] = float(LOAD_EPS)
            out["assignment_expected"] = shares(expected, self.ids)
            out["assignment_expected_streams"] = streams_of(expected, self.ids)
            out["assignment_as_expected"] = all(owners[s] == {expected[s]} for s in self.names)
            plain = shares(rendezvous(self.names, self.ids), self.ids)
            out["plain_hrw_shares"] = plain
            out["plain_hrw_max_share_over_fair"] = round(max(plain.values()) / (len(self.names) / len(self.ids)), 3)
            out["random_ids"] = balance_monte_carlo(len(self.names), len(self.ids))

            # -- failover ---------------------------------------------------------------------
            fair = len(self.names) / len(self.ids)
            victim = min(self.ids, key=lambda d: (abs(len(per[d]) - fair), d))
            moved_set = set(per[victim])
            survivors_view = assign(self.names, set(self.ids) - {victim})
            # Bounded loads: the leaver's streams move, and a few of the others (the bound rises).
            shuffled = moved(expected, survivors_view) - moved_set
            others = set(self.names) - moved_set - shuffled
            out["victim"], out["victim_streams"] = victim, len(moved_set)
            out["others_moved_on_leave_expected"] = len(shuffled)
            if not self.args.no_robot:
                rstream = sorted(moved_set)[0]
                adapter = RobotAdapter(IntentdConfig(bus=bus, robot=RobotConfig(stream=rstream)), robot_z,
                                       telemetry=True)
                robot_task = asyncio.create_task(adapter.run(stop_robot))
                sim = adapter.sim
                await self.wait(lambda: bool(sim.fetches) and moving(adapter), 60, "the robot to fetch")
                i_kill = len(sim.telemetry.t)
            t_kill = time.time()
            if self.args.fault == "freeze":
                # SIGSTOP: the process and its links stay, nothing is sent: a lost host, as the others
                # see it. Its token goes when the lease (bus.lease_ms) expires.
                os.kill(self.procs[victim].pid, signal.SIGSTOP)
            else:
                self.procs[victim].kill()
                self.procs[victim].wait()
            log(f"{self.args.fault} {victim} serving {len(moved_set)} streams")
            if adapter is not None:
                # Read from the per-tick telemetry, not the current state: on a loaded machine the
                # control loop catches up in batches, and a hold shorter than one poll is still a hold.
                halts = lambda: (h for h in sim.telemetry.halt[i_kill:] if h is not None)  # noqa: E731
                await self.wait(lambda: next(halts(), None) is not None, 5, "the robot to halt")
                halt_reason = next(halts())
                survivors = set(self.ids) - {victim}
                t_acc = await self.wait(lambda: sim.safety.daemon in survivors and sim.halt is None, 10,
                                        "the robot to accept a survivor's decisions")
            await asyncio.sleep(max(0.0, t_kill + self.args.after_s - time.time()))
            t2 = time.time()
            if self.args.fault == "freeze":
                self.procs[victim].kill()
                self.procs[victim].wait()
            first_any, first_full = {}, {}
            for t, s, daemon, _, reason in self.window(t_kill, t2):
                if s in moved_set and daemon != victim:
                    first_any.setdefault(s, t - t_kill)
                    if reason != "warmup":
                        first_full.setdefault(s, t - t_kill)
            fo = [first_full.get(s, float("inf")) for s in moved_set]
            out["failover_s_p50"] = round(float(np.median(fo)), 3)
            out["failover_s_max"] = round(float(np.max(fo)), 3)
            out["first_decision_s_max"] = round(max(first_any.get(s, float("inf")) for s in moved_set), 3)
            # Chunks of the last 2 s may still be on their way (a loaded machine stalls for a second).
            out["missed_other_streams"] = self.undecided(others, t_kill - 1.0, t2 - 2.0)
            out["other_max_gap_s"] = round(self.max_gap(others, t_kill - 1.0, t2), 3)
            out["missed_others_moved_on_leave"] = self.undecided(shuffled, t_kill - 1.0, t2 - 2.0)
            after = self.owners(t2 - 2.0, t2)
            out["exclusive_after_failover"] = all(len(after[s]) == 1 for s in self.names)
            out["assignment_as_expected_after_failover"] = all(after[s] == {survivors_view[s]} for s in self.names)
            alive = sorted(set(self.ids) - {victim})
            out["streams_of_daemon_after_failover"] = held(after, alive)
            out["assignment_expected_streams_after_failover"] = streams_of(survivors_view, alive)
            out["others_moved_on_leave"] = sum(after[s] != owners[s] for s in self.names if s not in moved_set)
            out["duplicate_decisions"] += self.duplicates(t2 - 2.0, t2)
            out["handover_duplicates"] = self.duplicates(t_kill, t2 - 2.0)
            if adapter is not None:
                if not await wait_ok(self, lambda: moving(adapter), 20):
                    resumed = None
                else:
                    resumed = round(time.time() - t_kill, 3)
                tl = sim.telemetry.arrays()
                i_halt = i_kill + next(i for i, h in enumerate(tl["halt"][i_kill:]) if h is not None)
                i_free = i_halt + next(i for i, h in enumerate(tl["halt"][i_halt:]) if h is None)
                out["robot"] = {
                    "stream": rstream, "halt_reason": halt_reason,
                    "kill_to_halt_sim_s": round(float(tl["t"][i_halt] - tl["t"][i_kill]), 3),
                    "held_sim_s": round(float(tl["t"][i_free] - tl["t"][i_halt]), 3),
                    **hold_figures(tl, i_halt, i_free),
                    "accepts_survivor_after_s": round(t_acc, 3),
                    "following": sim.safety.daemon,
                    "moving_again_after_kill_s": resumed,
                }

            # -- rejoin -----------------------------------------------------------------------
            before = {s: max(self.owners(t2 - 2.0, t2)[s]) for s in self.names}
            t_join = time.time()
            self.start_daemon(victim)
            await self.wait(lambda: victim in self.tokens, 60, "the restarted daemon's token")
            t_tok = time.time()
            await asyncio.sleep(self.args.after_s)
            t3 = time.time()
            final = self.owners(t3 - 2.0, t3)
            out["exclusive_after_rejoin"] = all(len(final[s]) == 1 for s in self.names)
            now_owner = {s: max(final[s]) if final[s] else None for s in self.names}
            back = {s for s in self.names if now_owner[s] != before[s]}
            out["moved_on_join"] = len(back)
            out["moved_on_join_expected"] = len(moved(survivors_view, expected))
            out["moved_on_join_to_joiner"] = sum(now_owner[s] == victim for s in back)
            out["moved_back_are_its_old_streams"] = {s for s in back if now_owner[s] == victim} == moved_set
            out["assignment_as_expected_after_rejoin"] = all(final[s] == {expected[s]} for s in self.names)
            out["streams_of_daemon_after_rejoin"] = held(final, self.ids)
            out["join_max_gap_s"] = round(self.max_gap(set(self.names), t_tok - 1.0, t3), 3)
            out["undecided_chunks_on_join"] = self.undecided(set(self.names), t_tok - 1.0, t3 - 2.0)
            if out["undecided_chunks_on_join"]:
                decided = {(d[1], d[3]) for d in self.decisions}
                lost = [(round(t - t_tok, 3), st, q) for t, st, q in self.published
                        if t_tok - 1.0 <= t < t3 - 2.0 and (st, q) not in decided]
                firsts = {st: min((round(d[0] - t_tok, 3) for d in self.decisions if d[1] == st and d[2] == victim
                                   and d[0] > t_join), default=None) for st in moved_set}
                log(f"undecided on join (s after the token, stream, seq): {lost}; joiner's first: {firsts}")
            out["handover_duplicates_on_join"] = self.duplicates(t_tok - 1.0, t3 - 2.0)
            out["duplicate_decisions"] += self.duplicates(t3 - 2.0, t3)
            out["daemons_alive_at_end"] = sum(p.poll() is None for p in self.procs.values())
            out["join_start_s"] = round(t_tok - t_join, 3)
            out["publisher_max_lag_s"] = round(self.publisher_lag_s, 3)  # > 0: data came faster than real time
        finally:
            stop_pub.set()
            stop_robot.set()
            for task in (publisher, robot_task):
                if task is not None:
                    await task
            for p in self.procs.values():
                if p.poll() is None:
                    p.terminate()
            for p in self.procs.values():
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            for s in subs:
                s.undeclare()
            robot_z.close()
            client.close()
        return out


def hold_figures(tl: dict, i_halt: int, i_free: int) -> dict:
    """The arm during the hold [i_halt, i_free): time until it is at rest (|qd| < 1e-2 rad/s and
    the reference at 1e-6) or, if a survivor's decision ended the hold first, the hold's length;
    and the reference speed at the end of the hold relative to the halt (jerk-limited braking:
    it may rise for a few ticks before it falls)."""
    t = tl["t"]

    def rest(qd: np.ndarray, eps: float) -> float:
        moving = np.max(np.abs(qd[i_halt:i_free]), axis=1) >= eps
        if not moving.any():
            return 0.0
        last = int(np.nonzero(moving)[0][-1])
        return float(t[min(i_halt + last + 1, i_free)] - t[i_halt])

    speed = np.max(np.abs(tl["qd_ref"][i_halt:i_free]), axis=1)
    return {"reference_at_rest_or_taken_over_s": round(rest(tl["qd_ref"], 1e-6), 3),
            "arm_at_rest_or_taken_over_s": round(rest(tl["qd"], 1e-2), 3),
            "speed_end_of_hold_over_halt": round(float(speed[-1] / max(speed[0], 1e-12)), 3)}


def moving(adapter: RobotAdapter, eps: float = 0.05) -> bool:
    qd = adapter.sim.telemetry.qd_ref
    return bool(qd) and float(np.max(np.abs(qd[-1]))) > eps


async def wait_ok(bench: Bench, cond, timeout: float) -> bool:
    try:
        await bench.wait(cond, timeout, "")
    except RuntimeError:
        return False
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--daemons", type=int, default=3)
    ap.add_argument("--streams", type=int, default=24)
    ap.add_argument("--after-s", type=float, default=6.0, help="observation time after the kill and the rejoin")
    ap.add_argument("--no-robot", action="store_true", help="skip the robot adapter (faster)")
    ap.add_argument("--fault", choices=["kill", "freeze"], default="kill",
                    help="SIGKILL the daemon (process lost) or SIGSTOP it (host lost: detected by the lease)")
    ap.add_argument("--verbose", action="store_true", help="show the daemons' logs")
    ap.add_argument("--settle-timeout-s", type=float, default=30.0,
                    help="longest wait for a full-window decision on every stream (raise it for 5 x 100 on a small machine)")
    args = ap.parse_args()
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        save_model(tiny_model(channels=CHANNELS), tmp_path / "tiny.npz")
        cfg = {
            "bus": {"mode": "client", "connect": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False},
            "service": {"model_dir": str(tmp_path), "default_model": str(tmp_path / "tiny.npz"),
                        "log_level": "info" if args.verbose else "warning", "status_hz": 2.0},
            "engine": {"decision": {"threshold": 0.55, "queue": 8}},
        }
        (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
        router = start_router(port)
        try:
            out = asyncio.run(Bench(args, port, tmp_path / "config.yaml").run())
        finally:
            stop_router(router)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
