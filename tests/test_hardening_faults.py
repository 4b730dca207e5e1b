"""Faults with real Zenoh: the router process killed and restarted mid-stream, a flooding
publisher, clock jumps in source timestamps, a channel set that changes mid-run, disk full while
recording. The robot adapter's control-loop faults and old decisions are here too.

Times of the robot are simulated time (the adapter runs it in step with the wall clock), the
same measure as tests/test_robot_zenoh.py; the only timed asserts are the 200 ms stop bounds.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from adapters.robot.adapter import RobotAdapter
from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.bus import open_session
from daemon.config import IntentdConfig, RobotConfig
from daemon.core.model import save_model
from daemon.service.daemon import IntentService
from daemon.wire import encode_chunk
from tests.conftest import free_port
from tests.hardening_fixtures import ROOT, publish_realtime, start_router, stop_router
from tests.robot_fixtures import decision_json, directive_json, stop_time
from tests.service_fixtures import Collector, client_bus, running_system, service_config
from tests.tiny_model import CHANNELS, synthetic, tiny_model

DATA = synthetic(seed=5).data.astype(np.float32)


async def wait_until(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


def moving(adapter: RobotAdapter, eps: float = 0.05) -> bool:
    qd = adapter.sim.telemetry.qd_ref
    return bool(qd) and float(np.max(np.abs(qd[-1]))) > eps


def test_router_restart_daemon_and_robot_reconnect(tmp_path):
    """Kill -9 the router while the arm reaches; it holds within 200 ms; after the restart
    both reconnect on their own, the first decisions are warm-up (no stale data), the arm resumes."""
    save_model(tiny_model(), tmp_path / "s1.npz")
    port = free_port()
    router = start_router(port)
    bus = client_bus(port)
    sessions = [open_session(bus) for _ in range(3)]
    daemon_z, robot_z, source_z = sessions
    svc = IntentService(service_config(port, tmp_path), session=daemon_z)
    adapter = RobotAdapter(IntentdConfig(bus=bus, robot=RobotConfig()), robot_z, telemetry=True)
    out: dict = {}

    async def main():
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        tasks = [asyncio.create_task(svc.run(stop)), asyncio.create_task(adapter.run(stop))]
        await asyncio.wait_for(svc.ready.wait(), 10)
        decisions = Collector(source_z, "intentd/s1/decision", loop)
        pub = StreamPublisher(source_z, "intentd", make_stream_info("s1", list(CHANNELS), 160.0))
        stop_pub = asyncio.Event()
        publisher = asyncio.create_task(publish_realtime(pub, DATA, 16, 160.0, stop_pub))
        sim = adapter.sim
        try:
            await wait_until(lambda: bool(sim.fetches) and moving(adapter), 40, "the arm to start a fetch")
            n_before = len(decisions.items)
            i_kill, t_kill_wall = len(sim.telemetry.t), time.monotonic()
            router.kill()
            router.wait()
            await wait_until(lambda: sim.halt is not None, 5, "the robot to halt")
            out["halt_reason"] = sim.halt
            await asyncio.sleep(1.0)  # outage: the source keeps producing, its puts are lost
            assert len(decisions.items) == n_before, "a decision arrived while the router was down"
            restarted = start_router(port)
            out["router_restart_s"] = round(time.monotonic() - t_kill_wall, 3)
            t_up = time.monotonic()
            await wait_until(lambda: len(decisions.items) > n_before, 15, "decisions after the restart")
            out["first_decision_after_restart_s"] = round(time.monotonic() - t_up, 3)
            await wait_until(lambda: sim.halt is None and moving(adapter), 15, "the arm to resume")
            out["robot_resumed_after_restart_s"] = round(time.monotonic() - t_up, 3)
            await wait_until(lambda: any(d["reason"] != "warmup" for d in decisions.items[n_before:]), 15,
                             "a decision from post-outage data (after the warm-up)")
            out["after"] = decisions.items[n_before:]
            out["i_kill"] = i_kill
            sess = svc.streams["s1"].session
            out["gaps"], out["resets"], out["dropped"] = sess.gaps, sess.resets, dict(sess.dropped)
            return restarted
        finally:
            stop_pub.set()
            await publisher
            pub.close()
            decisions.close()
            stop.set()
            await asyncio.gather(*tasks)

    try:
        restarted = asyncio.run(main())
        stop_router(restarted)
    finally:
        stop_router(router)
        for s in sessions:
            s.close()
    tl = adapter.sim.telemetry.arrays()
    i_kill = out["i_kill"]
    i_halt = i_kill + next(i for i, h in enumerate(tl["halt"][i_kill:]) if h is not None)
    assert np.max(np.abs(tl["qd_ref"][i_kill])) > 0.05  # it was moving when the router died
    i_resume = i_halt + next(i for i, h in enumerate(tl["halt"][i_halt:]) if h is None)
    held = slice(0, i_resume)  # the hold, up to the resume
    stop_ref = stop_time(tl["t"][held], tl["qd_ref"][held], i_halt, 1e-6)
    stop_arm = stop_time(tl["t"][held], tl["qd"][held], i_halt, 1e-2)
    figures = {
        "kill_to_halt_sim_s": round(float(tl["t"][i_halt] - tl["t"][i_kill]), 3),
        "halt_reason": out["halt_reason"],
        "halt_to_reference_at_rest_s": round(stop_ref, 3),
        "halt_to_arm_at_rest_s": round(stop_arm, 3),
        "held_sim_s": round(float(tl["t"][i_resume] - tl["t"][i_halt]), 3),
        **{k: out[k] for k in ("router_restart_s", "first_decision_after_restart_s",
                               "robot_resumed_after_restart_s", "gaps", "resets")},
    }
    print("ROUTER_RESTART", json.dumps(figures))
    assert out["halt_reason"] == "liveliness_lost"
    assert stop_ref <= 0.2 and stop_arm <= 0.2
    after = out["after"]
    # No decision from stale data: the window refills from post-outage samples first.
    assert after[0]["reason"] == "warmup" and after[0]["p_left"] is None
    assert out["gaps"] >= 1 and out["dropped"]["gap"] > 0
    real = next(i for i, d in enumerate(after) if d["reason"] != "warmup")
    assert after[real]["p_left"] is not None  # scored, once the window holds only new samples
    assert all(d["reason"] == "warmup" for d in after[:real])


def test_flooding_publisher_is_bounded_and_every_sample_accounted(tmp_path):
    save_model(tiny_model(), tmp_path / "fl.npz")
    n_chunks, n = 4000, 32  # 800 s of 160 Hz data, put as fast as the client can

    async def main():
        async with running_system(tmp_path, queue_chunks=64, status_hz=10.0) as (svc, client, _):
            status = Collector(client, "intentd/fl/status", asyncio.get_running_loop())
            info = make_stream_info("fl", list(CHANNELS), 160.0)
            client.put("intentd/fl/info", info.encode())
            await asyncio.sleep(0.2)
            block = np.tile(DATA[:n], (1, 1))
            t_start = time.monotonic()
            for k in range(n_chunks):
                client.put("intentd/fl/eeg", encode_chunk(block, k * n, k * n / 160.0, info.desc_id))
                if k % 500 == 499:
                    await asyncio.sleep(0)  # let the loop run at all
            put_s = time.monotonic() - t_start
            # A last chunk after the flood, so every hole is seen as a gap.
            await asyncio.sleep(1.0)
            client.put("intentd/fl/eeg", encode_chunk(block, n_chunks * n, 0.0, info.desc_id))
            slot = svc.streams["fl"]
            await wait_until(lambda: not slot.pending and slot.session.expected_seq == (n_chunks + 1) * n, 30,
                             "the queue to drain")
            await asyncio.sleep(0.3)
            status.close()
            return svc, slot, put_s, status.items[-1]

    svc, slot, put_s, last = asyncio.run(main())
    sess = slot.session
    total = (n_chunks + 1) * n
    accounted = sess.samples_in + sum(v for k, v in sess.dropped.items() if k != "nonfinite")
    figures = {"published_samples": total, "rate_x_realtime": round(n_chunks * n / 160.0 / put_s, 1),
               "samples_in": sess.samples_in, "dropped": dict(sess.dropped), "rejected": dict(sess.rejected),
               "queue_high_water": slot.high_water, "backlog_high_water": svc.backlog.high_water}
    print("FLOOD", json.dumps(figures))
    assert figures["rate_x_realtime"] > 10  # really faster than real time
    assert slot.high_water <= 64 and svc.backlog.high_water <= svc.backlog.limit
    assert sess.dropped["overflow"] > 0 and sess.rejected["overflow"] > 0
    assert accounted == total  # every sample is processed or counted under a reason
    assert last["samples_dropped"]["overflow"] == sess.dropped["overflow"]


def test_clock_jumps_in_source_timestamps_keep_deciding(tmp_path):
    save_model(tiny_model(), tmp_path / "cj.npz")

    async def main():
        async with running_system(tmp_path) as (svc, client, _):
            decisions = Collector(client, "intentd/cj/decision", asyncio.get_running_loop())
            info = make_stream_info("cj", list(CHANNELS), 160.0)
            client.put("intentd/cj/info", info.encode())
            await asyncio.sleep(0.2)
            t0s = []
            for k in range(60):
                t = 1000.0 + k * 0.2
                if k >= 20:
                    t += 3600.0  # NTP step forward by an hour
                if k >= 40:
                    t -= 7200.0  # and back by two
                t0s.append(t)
                client.put("intentd/cj/eeg", encode_chunk(DATA[k * 32 : k * 32 + 32], k * 32, t, info.desc_id))
                await asyncio.sleep(0.005)
            await decisions.wait_for(60, timeout=20)
            decisions.close()
            return svc.streams["cj"].session, decisions.items, t0s

    sess, got, t0s = asyncio.run(main())
    print("CLOCK_JUMPS", json.dumps({"clock_jumps": sess.clock_jumps, "gaps": sess.gaps,
                                     "dropped": dict(sess.dropped), "decisions": len(got)}))
    assert sess.clock_jumps == 2 and sess.gaps == 0 and sess.resets == 0 and not sess.dropped
    assert [d["seq"] for d in got] == [k * 32 + 31 for k in range(60)]
    assert all(abs(d["t_source"] - (t0 + 31 / 160.0)) < 1e-9 for d, t0 in zip(got, t0s, strict=True))
    assert sum(d["reason"] == "warmup" for d in got[20:]) == 0  # the jumps do not restart the window


def test_channel_set_changes_mid_run(tmp_path):
    save_model(tiny_model(), tmp_path / "ch.npz")
    extra = list(reversed(CHANNELS)) + ["EXTRA"]
    shuffled = np.concatenate([DATA[:, ::-1], np.zeros((len(DATA), 1), np.float32)], axis=1)

    async def main():
        async with running_system(tmp_path) as (svc, client, _):
            loop = asyncio.get_running_loop()
            decisions = Collector(client, "intentd/ch/decision", loop)
            status = Collector(client, "intentd/ch/status", loop)
            info = make_stream_info("ch", list(CHANNELS), 160.0)
            client.put("intentd/ch/info", info.encode())
            await asyncio.sleep(0.2)
            seq = 0

            async def send(data, desc_id, k):
                nonlocal seq
                for _ in range(k):
                    client.put("intentd/ch/eeg", encode_chunk(data[seq : seq + 32], seq, seq / 160.0, desc_id))
                    seq += 32
                    await asyncio.sleep(0.005)
                await asyncio.sleep(0.3)

            await send(DATA, info.desc_id, 20)
            n1 = len(decisions.items)
            # 1. Reordered plus an extra channel (new desc_id): rebuilt, decides after warm-up.
            client.put("intentd/ch/info", make_stream_info("ch", extra, 160.0).encode())
            await asyncio.sleep(0.2)
            await send(shuffled, make_stream_info("ch", extra, 160.0).desc_id, 20)
            part1 = decisions.items[n1:]
            # 2. A model channel vanishes: status error, no decision at all.
            fewer = make_stream_info("ch", list(CHANNELS[:6]), 160.0)
            client.put("intentd/ch/info", fewer.encode())
            await asyncio.sleep(0.2)
            n2 = len(decisions.items)
            await send(np.ascontiguousarray(DATA[:, :6]), fewer.desc_id, 5)
            await asyncio.sleep(0.8)
            err_status = status.items[-1]
            part2 = decisions.items[n2:]
            # 3. Same desc_id, different column order (a publisher bug): rebuilt, not misread.
            bad = make_stream_info("ch", list(CHANNELS), 160.0).model_copy(
                update={"channels": list(reversed(CHANNELS)), "desc_id": 77})
            good = make_stream_info("ch", list(CHANNELS), 160.0).model_copy(update={"desc_id": 77})
            client.put("intentd/ch/info", good.encode())
            await asyncio.sleep(0.2)
            await send(DATA, 77, 2)
            client.put("intentd/ch/info", bad.encode())
            await asyncio.sleep(0.2)
            n3 = len(decisions.items)
            await send(np.ascontiguousarray(DATA[:, ::-1]), 77, 20)
            sess = svc.streams["ch"].session
            part3 = decisions.items[n3:]
            decisions.close()
            status.close()
            return sess, part1, err_status, part2, part3

    sess, part1, err_status, part2, part3 = asyncio.run(main())
    assert len(part1) == 20 and part1[0]["reason"] == "warmup" and part1[-1]["reason"] != "warmup"
    assert err_status["state"] == "error" and "CP4" in err_status["error"] and part2 == []
    assert sess.rejected["channel_mismatch"] == 5
    assert list(sess.info.channels) == list(reversed(CHANNELS)) and part3[0]["reason"] == "warmup"
    assert part3[-1]["reason"] != "warmup"


# -- disk full while recording ---------------------------------------------------------------

LIMIT = 256 * 1024  # bytes; the run below writes ~400 kB of samples


def _tmpfs(path, size: int) -> bool:
    path.mkdir()
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                           capture_output=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def _file_size_limit() -> None:  # in the child, before exec: writes past LIMIT fail with EFBIG
    import resource

    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


@pytest.mark.parametrize("full", ["file_size_limit", "tmpfs"])
def test_disk_full_while_recording(tmp_path, full):
    """``intentd record`` (a real process) whose writes start failing mid-run, two ways: a
    256 kB per-file size limit (RLIMIT_FSIZE, any user: "File too large") and a 256 kB tmpfs
    that fills (root only: "No space left on device"). A clear error (non-zero exit, the
    reason, no traceback), and what was written stays readable."""
    from daemon.offline.recorder import load_recording

    if full == "tmpfs":
        if os.geteuid() != 0 or not _tmpfs(tmp_path / "small", LIMIT):
            pytest.skip("mounting a small tmpfs needs root (the file-size-limit case runs anyway)")
        out, limit, reason = tmp_path / "small" / "rec", None, "No space left on device"
    else:
        out, limit, reason = tmp_path / "rec", _file_size_limit, "File too large"
    port = free_port()
    router = open_session(client_bus(port).model_copy(update={"mode": "router", "connect": [],
                                                          "listen": [f"tcp/127.0.0.1:{port}"]}))
    client = open_session(client_bus(port))
    proc = None
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "daemon", "record", "--stream", "df", "--out", str(out), "--mode", "client",
             "--connect", f"tcp/127.0.0.1:{port}", "--duration", "4", "--flush", "0.05"],
            cwd=ROOT, stderr=subprocess.PIPE, text=True, preexec_fn=limit,
            env={**os.environ, "INTENTD__BUS__MULTICAST_SCOUTING": "false", "PYTHONDONTWRITEBYTECODE": "1"})
        assert "recording" in proc.stderr.readline()
        time.sleep(0.5)
        info = make_stream_info("df", list(CHANNELS), 160.0)
        client.put("intentd/df/info", info.encode())
        time.sleep(0.3)
        for k in range(400):  # 400 x 32 x 8 x 4 B = 400 kB > 256 kB
            client.put("intentd/df/eeg", encode_chunk(DATA[:32], k * 32, k * 0.2, info.desc_id))
            time.sleep(0.002)
        err = proc.communicate(timeout=30)[1]
        recording = load_recording(out)
        print("DISK_FULL", full, json.dumps({"returncode": proc.returncode, "rows_readable": len(recording.data),
                                             "stderr_tail": err.strip().splitlines()[-1:]}))
        assert 0 < len(recording.data) < 400 * 32
        assert np.array_equal(recording.data[:32], DATA[:32].astype(np.float64))
        assert proc.returncode != 0 and reason in err
        assert "Traceback" not in err and "error:" in err  # a clear one-line reason
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.communicate()
        client.close()
        router.close()
        if full == "tmpfs":
            subprocess.run(["umount", "-l", str(tmp_path / "small")], capture_output=True)


# -- robot safety under faults ---------------------------------------------------------------

def test_robot_control_fault_stops_smoothly_and_is_reported(monkeypatch):
    """An exception raised inside the control step (fault injection) while the arm reaches:
    the arm stops smoothly within 200 ms and the fault goes out on the robot state."""
    port = free_port()
    router = open_session(client_bus(port).model_copy(update={"mode": "router", "connect": [],
                                                          "listen": [f"tcp/127.0.0.1:{port}"]}))
    bus = client_bus(port)
    robot_z, daemon_z = open_session(bus), open_session(bus)
    states: list[dict] = []
    sub = daemon_z.declare_subscriber("intentd/robot/state", lambda s: states.append(json.loads(s.payload.to_bytes())))
    adapter = RobotAdapter(IntentdConfig(bus=bus, robot=RobotConfig()), robot_z, telemetry=True)
    injected: dict = {}

    async def main():
        stop = asyncio.Event()
        runner = asyncio.create_task(adapter.run(stop))
        token = daemon_z.liveliness().declare_token("intentd/daemon/d1")
        pub = daemon_z.declare_publisher("intentd/subject01/decision")
        directives = daemon_z.declare_publisher("intentd/subject01/directive")
        await asyncio.sleep(0.3)
        sim, seq = adapter.sim, 0

        async def decide(label, seconds, until=None):
            nonlocal seq
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end and not (until and until()):
                seq += 16
                pub.put(decision_json(label, time.time(), seq))
                # After the first decision (a real daemon decides for >= 2 s before it commits):
                # sent together on separate keys, the directive could reach a robot with no
                # decision yet, halted, and be ignored.
                if seq == 32 and label != "none":
                    directives.put(directive_json(label, time.time(), "1" * 32))
                await asyncio.sleep(0.1)

        await decide("right", 3.0, until=lambda: moving(adapter, 0.1))
        step = sim.controller.step

        def failing(*a, **k):
            injected.setdefault("i", len(sim.telemetry.t))
            raise FloatingPointError("injected: singular Jacobian")

        monkeypatch.setattr(sim.controller, "step", failing)
        await decide("none", 1.0)
        # Old decisions and directives (published 5 s ago) are refused and do not restart anything.
        monkeypatch.setattr(sim.controller, "step", step)
        old = sim.safety.refused["too_old"] + sim.safety.refused["directive_too_old"]
        for k in range(5):
            seq += 16
            pub.put(decision_json("left", time.time() - 5.0, seq))
            directives.put(directive_json("left", time.time() - 5.0, f"{k + 2:032x}"))
        await asyncio.sleep(0.3)
        injected["too_old"] = sim.safety.refused["too_old"] + sim.safety.refused["directive_too_old"] - old
        token.undeclare()
        directives.undeclare()
        pub.undeclare()
        stop.set()
        return await runner

    try:
        summary = asyncio.run(main())
    finally:
        sub.undeclare()
        robot_z.close()
        daemon_z.close()
        router.close()
    tl = adapter.sim.telemetry.arrays()
    i0 = injected["i"]
    assert np.max(np.abs(tl["qd_ref"][i0 - 1])) > 0.1
    assert tl["halt"][i0].startswith("fault: FloatingPointError")
    assert stop_time(tl["t"], tl["qd_ref"], i0, 1e-6) <= 0.2
    assert stop_time(tl["t"], tl["qd"], i0, 1e-2) <= 0.2
    faulted = [s for s in states if s["stopped"] and (s["reason"] or "").startswith("fault")]
    assert faulted and "injected" in faulted[-1]["reason"]
    assert summary["fault"].startswith("FloatingPointError") and injected["too_old"] == 10
    assert len(summary["fetches"]) == 1  # the old "left" decisions started nothing


def test_robot_adapter_survives_an_exception_escaping_the_tick(monkeypatch):
    """A fault outside the sim's own guard (injected into the adapter's control batch): the
    adapter reports it and keeps ticking, so the arm brakes smoothly within 200 ms."""
    adapter = RobotAdapter(IntentdConfig(), None, telemetry=True)
    sim = adapter.sim
    sim.handle_liveliness("intentd/daemon/d1", True)
    injected: dict = {}

    async def main():
        stop = asyncio.Event()
        runner = asyncio.create_task(adapter.run(stop))
        seq = 0
        t_end = time.monotonic() + 6.0
        while time.monotonic() < t_end:
            seq += 16
            label = "right" if "i" not in injected else "none"
            sim.handle_decision(decision_json(label, time.time(), seq))
            if seq == 16:
                sim.handle_directive(directive_json(label, time.time()))
            if "i" not in injected and moving(adapter, 0.1):
                injected["i"] = len(sim.telemetry.t)

                def tick_fails_once():
                    monkeypatch.undo()
                    raise MemoryError("injected")

                monkeypatch.setattr(sim, "tick", tick_fails_once)
                t_end = time.monotonic() + 1.0
            await asyncio.sleep(0.1)
        stop.set()
        return await runner

    summary = asyncio.run(main())
    tl = sim.telemetry.arrays()
    i0 = injected["i"]
    assert summary["loop_faults"] == 1 and sim.safety.fault == "control loop: MemoryError: injected"
    assert np.max(np.abs(tl["qd_ref"][i0 - 1])) > 0.1
    assert all(h.startswith("fault: control loop") for h in tl["halt"][i0 + 1 :])
    assert stop_time(tl["t"], tl["qd_ref"], i0, 1e-6) <= 0.2
    assert stop_time(tl["t"], tl["qd"], i0, 1e-2) <= 0.2
