"""Bad input over real Zenoh: counted and reported on status, never a crash, never a decision
from corrupt data. Plus stale streams, late join and reload."""

import asyncio
import json
import struct
import time

import numpy as np

from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.core.model import save_model
from daemon.wire import encode_chunk
from tests.service_fixtures import Collector, running_system
from tests.tiny_model import CHANNELS, synthetic, tiny_model

DATA = synthetic(seed=3).data


def put_info(client, stream, desc_id=7, channels=CHANNELS, sfreq=160.0, version=1, dtype="float32"):
    desc = {"version": version, "type": "stream_info", "stream": stream, "channels": list(channels),
            "sfreq": sfreq, "dtype": dtype, "desc_id": desc_id}
    client.put(f"intentd/{stream}/info", json.dumps(desc).encode())


async def settle(svc, stream, seconds=0.3):
    await asyncio.sleep(seconds)
    return svc.streams[stream].session


def test_bad_inputs_are_counted_and_never_decide(tmp_path):
    save_model(tiny_model(), tmp_path / "bad.npz")

    async def main():
        async with running_system(tmp_path) as (svc, client, _):
            loop = asyncio.get_running_loop()
            decisions = Collector(client, "intentd/bad/decision", loop)
            status = Collector(client, "intentd/bad/status", loop)
            key = "intentd/bad/eeg"
            put_info(client, "bad")
            await asyncio.sleep(0.2)
            good = lambda seq, n=32: encode_chunk(DATA[seq : seq + n], seq, seq / 160.0, 7)  # noqa: E731
            seq = 0
            for _ in range(20):  # 640 samples: the window is full, decisions flow
                client.put(key, good(seq))
                seq += 32
            sess = await settle(svc, "bad")
            assert sess.samples_in == 640 and len(decisions.items) == 20
            n_dec = len(decisions.items)
            # Malformed, truncated, wrong magic, unknown version, wrong dtype, wrong channel count.
            client.put(key, b"\x00\x01garbage")
            client.put(key, good(seq)[:-5])
            client.put(key, b"XXXX" + good(seq)[4:])
            client.put(key, good(seq)[:4] + b"\x02" + good(seq)[5:])
            client.put(key, encode_chunk(DATA[seq : seq + 32], seq, 0.0, 7, dtype="float64"))
            client.put(key, encode_chunk(DATA[seq : seq + 32, :5], seq, 0.0, 7))
            client.put(key, encode_chunk(DATA[seq : seq + 32], seq, 0.0, 999))  # unknown description
            sess = await settle(svc, "bad")
            assert sess.rejected["malformed"] == 2 and sess.rejected["size"] == 1
            assert sess.rejected["version"] == 1 and sess.rejected["dtype"] == 1
            assert sess.rejected["channels"] == 1 and sess.rejected["description"] == 1
            assert len(decisions.items) == n_dec  # none of those produced a decision
            # Duplicate and overlap, then a gap: the window refills (warm-up) before predictions.
            client.put(key, good(seq - 32))  # duplicate
            client.put(key, good(seq - 16))  # half overlap -> 16 new samples
            seq += 16
            client.put(key, good(seq + 160))  # gap of 160 samples
            seq += 160 + 32
            client.put(key, good(seq - 192 + 0))  # late chunk inside the gap -> reordered
            sess = await settle(svc, "bad")
            assert sess.dropped["duplicate"] == 32 + 16 and sess.gaps == 1 and sess.dropped["gap"] == 160
            assert sess.dropped["reordered"] == 32
            assert decisions.items[-1]["reason"] == "warmup"
            # NaN / inf samples: dropped, counted, window refills after them.
            bad = DATA[seq : seq + 32].copy()
            bad[3, 2] = np.nan
            bad[9, 0] = np.inf
            client.put(key, encode_chunk(bad, seq, seq / 160.0, 7))
            seq += 32
            sess = await settle(svc, "bad")
            assert sess.dropped["nonfinite"] == 2
            assert decisions.items[-1]["reason"] == "warmup"
            for _ in range(12):
                client.put(key, good(seq))
                seq += 32
            await settle(svc, "bad")
            assert decisions.items[-1]["reason"] != "warmup"
            assert all(d["p_left"] is None for d in decisions.items if d["reason"] in ("warmup", "invalid_window"))
            # Description changes mid-stream (other channel order, new desc_id): rebuilt, keeps going.
            put_info(client, "bad", desc_id=8, channels=tuple(reversed(CHANNELS)))
            await asyncio.sleep(0.2)
            client.put(key, encode_chunk(DATA[:32, ::-1], 0, 0.0, 8))
            sess = await settle(svc, "bad")
            assert sess.info.desc_id == 8 and decisions.items[-1]["reason"] == "warmup"
            # A description with an unknown version is refused with a status message.
            put_info(client, "bad", desc_id=9, version=2)
            sess = await settle(svc, "bad", 1.2)
            assert sess.rejected["info_version"] == 1 and sess.info.desc_id == 8
            last = status.items[-1]
            assert last["state"] == "running" and "version" in last["last_rejection"]
            assert last["chunks_rejected"]["malformed"] == 2 and last["samples_dropped"]["gap"] == 160
            decisions.close()
            status.close()

    asyncio.run(main())


def test_missing_channel_is_a_status_error(tmp_path):
    save_model(tiny_model(), tmp_path / "few.npz")

    async def main():
        async with running_system(tmp_path) as (svc, client, _):
            status = Collector(client, "intentd/few/status", asyncio.get_running_loop())
            put_info(client, "few", channels=CHANNELS[:6])
            await asyncio.sleep(0.2)
            client.put("intentd/few/eeg", encode_chunk(DATA[:32, :6], 0, 0.0, 7))
            items = await status.wait_for(1, timeout=5)
            status.close()
            return items[-1]

    last = asyncio.run(main())
    assert last["state"] == "error" and "CP4" in last["error"] and "PZ" in last["error"]


def test_late_joining_daemon_queries_the_description_and_stale_within_1s(tmp_path):
    save_model(tiny_model(), tmp_path / "late.npz")

    async def main():
        async with running_system(tmp_path, stale_after_s=0.5, status_hz=5.0) as (svc, client, _):
            status = Collector(client, "intentd/late/status", asyncio.get_running_loop())
            # The publisher put its description before the daemon's subscriber saw it? Emulate a
            # late join: declare the queryable only (no put reaches the daemon now).
            info = make_stream_info("late", list(CHANNELS), 160.0)
            pub = StreamPublisher(client, "intentd", info)
            for i in range(0, 640, 32):
                pub.publish(DATA[i : i + 32], i / 160.0)
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.5)
            sess = svc.streams["late"].session
            assert sess.info is not None and sess.info.desc_id == info.desc_id
            assert sess.samples_in > 0
            t_stop = asyncio.get_running_loop().time()
            pub.close()  # publisher vanishes
            while not (status.items and status.items[-1]["state"] == "stale"):
                await asyncio.sleep(0.02)
                assert asyncio.get_running_loop().time() - t_stop < 1.0, "stale not reported within 1 s"
            status.close()

    asyncio.run(main())


def test_reload_with_good_and_corrupt_model_keeps_buffer(tmp_path):
    save_model(tiny_model("svm"), tmp_path / "hup.npz")

    async def main():
        async with running_system(tmp_path) as (svc, client, _):
            decisions = Collector(client, "intentd/hup/decision", asyncio.get_running_loop())
            put_info(client, "hup")
            await asyncio.sleep(0.2)
            for i in range(0, 640, 32):
                client.put("intentd/hup/eeg", encode_chunk(DATA[i : i + 32], i, i / 160.0, 7))
            sess = await settle(svc, "hup")
            old_id = sess.model.model_id
            # Corrupt model on disk: refused, old model kept, still deciding.
            raw = (tmp_path / "hup.npz").read_bytes()
            (tmp_path / "hup.npz").write_bytes(raw[: len(raw) // 3])
            assert svc.reload() is False
            assert sess.model.model_id == old_id and "refused" in sess.last_rejection
            # Good new model (logistic regression, same DSP/features): swapped, buffer kept.
            save_model(tiny_model("logreg"), tmp_path / "hup.npz")
            filled = sess.engine.cov.filled
            assert svc.reload() is True
            assert sess.model.model_id != old_id and sess.engine.cov.filled == filled
            n = len(decisions.items)
            client.put("intentd/hup/eeg", encode_chunk(DATA[640:672], 640, 4.0, 7))
            await settle(svc, "hup")
            assert len(decisions.items) == n + 1 and decisions.items[-1]["reason"] != "warmup"
            assert decisions.items[-1]["model_id"] == sess.model.model_id
            decisions.close()

    asyncio.run(main())


def test_a_changed_model_file_is_served_without_a_restart_and_a_corrupt_one_refused(tmp_path):
    """service.model_poll_s: the daemon notices a model file written anew (no SIGHUP); a corrupt
    file is refused with its reason on the status and the model in service stays; a stream that
    had no model at all gets the first good file."""

    async def main():
        async with running_system(tmp_path, model_poll_s=0.1) as (svc, client, _):
            status = Collector(client, "intentd/watch/status", asyncio.get_running_loop())
            put_info(client, "watch")
            await asyncio.sleep(0.2)
            client.put("intentd/watch/eeg", encode_chunk(DATA[:32], 0, 0.0, 7))
            sess = await settle(svc, "watch")
            assert sess.model is None and sess.error.startswith("no model")
            save_model(tiny_model("svm"), tmp_path / "watch.npz")
            await asyncio.sleep(0.4)
            first = sess.model.model_id
            assert sess.error is None and svc.model_swaps == {"ok": 1, "refused": 0}
            save_model(tiny_model("logreg"), tmp_path / "watch.npz")
            await asyncio.sleep(0.4)
            assert sess.model.model_id not in ("", first) and svc.model_swaps["ok"] == 2
            second = sess.model.model_id
            (tmp_path / "watch.npz").write_bytes(b"PK\x03\x04 not a model")
            await asyncio.sleep(0.4)
            assert sess.model.model_id == second and svc.model_swaps["refused"] == 1
            assert sess.last_rejection.startswith("model refused on file change: ")
            await asyncio.sleep(1.2)  # refused once, not again every poll; the status says why
            assert svc.model_swaps["refused"] == 1
            assert status.items[-1]["last_rejection"] == sess.last_rejection
            assert status.items[-1]["model_id"] == second
            for i in range(32, 640, 32):  # still deciding with it
                client.put("intentd/watch/eeg", encode_chunk(DATA[i : i + 32], i, i / 160.0, 7))
            await settle(svc, "watch")
            assert sess.decisions > 0 and sess.model.model_id == second
            status.close()

    asyncio.run(main())


def test_backlog_after_a_stall_is_never_acted_on(tmp_path):
    """The daemon's loop stalls while chunks keep arriving: once it works off the backlog, every
    decision from data older than service.max_data_age_s is published as none/late and counted,
    and decisions from fresh data are normal again."""
    save_model(tiny_model(), tmp_path / "slow.npz")

    async def main():
        # stale_after_s above the stall: the source never went silent, so no window restart.
        async with running_system(tmp_path, max_data_age_s=0.5, stale_after_s=5.0) as (svc, client, _):
            loop = asyncio.get_running_loop()
            decisions = Collector(client, "intentd/slow/decision", loop)
            put_info(client, "slow")
            await asyncio.sleep(0.2)
            chunk = lambda seq: encode_chunk(DATA[seq : seq + 32], seq, seq / 160.0, 7)  # noqa: E731
            for seq in range(0, 640, 32):  # window full, decisions flow
                client.put("intentd/slow/eeg", chunk(seq))
            await decisions.wait_for(20)
            assert not any(d["reason"] == "late" for d in decisions.items)
            for seq in range(640, 960, 32):  # 10 chunks arrive while the loop is stuck
                client.put("intentd/slow/eeg", chunk(seq))
            time.sleep(1.0)  # blocks the event loop (the daemon's too): a stall
            backlog = await decisions.wait_for(30)
            assert [d["reason"] for d in backlog[20:30]] == ["late"] * 10
            assert all(d["label"] == "none" and d["p_left"] is None for d in backlog[20:30])
            for seq in range(960, 1280, 32):  # fresh data: decided normally again
                client.put("intentd/slow/eeg", chunk(seq))
            fresh = (await decisions.wait_for(40))[30:40]
            assert not any(d["reason"] == "late" for d in fresh)
            assert any(d["reason"] == "ok" for d in fresh)
            sess = svc.streams["slow"].session
            assert sess.late == 10 and sess.status(0.0).abstained["late"] == 10
            assert sess.samples_in == 1280 and not sess.dropped  # late data still fed the window
            decisions.close()

    asyncio.run(main())


def test_struct_layout_is_the_documented_one():
    b = encode_chunk(np.arange(6, dtype=np.float32).reshape(2, 3), 5, 1.5, 9)
    assert struct.unpack_from("<4sBBHIIQd", b) == (b"IEEG", 1, 1, 3, 2, 9, 5, 1.5)
    assert len(b) == 32 + 2 * 3 * 4


def test_a_stream_behind_is_not_closed_as_silent(tmp_path):
    """A daemon far behind (its last decided chunk older than service.close_after_s, chunks
    still queued) keeps the stream: closing it dropped the queue and the next decision went to
    an undeclared publisher (seen in a loaded soak: 'publish failed: Undeclared publisher')."""
    save_model(tiny_model(), tmp_path / "behind.npz")

    async def main():
        async with running_system(tmp_path, close_after_s=2.0) as (svc, client, _):
            decisions = Collector(client, "intentd/behind/decision", asyncio.get_running_loop())
            put_info(client, "behind")
            await asyncio.sleep(0.2)
            for i in range(0, 64, 32):
                client.put("intentd/behind/eeg", encode_chunk(DATA[i : i + 32], i, i / 160.0, 7))
            sess = await settle(svc, "behind")
            slot = svc.streams["behind"]
            n = len(decisions.items)
            # The loop is busy elsewhere: a chunk waits in the queue while the last decided one ages.
            from daemon.wire import decode_chunk

            slot.pending.append((decode_chunk(encode_chunk(DATA[64:96], 64, 0.4, 7)), time.time()))
            sess.last_chunk_time = time.time() - 10.0
            svc.publish_status()
            assert svc.streams.get("behind") is slot and sess.stale
            svc._wake.set()
            await asyncio.sleep(0.3)
            assert len(decisions.items) == n + 1 and svc.publish_errors == 0
            decisions.close()

    asyncio.run(main())
