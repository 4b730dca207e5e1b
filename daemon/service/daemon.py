"""The asyncio service: EEG streams (and cue markers) in over Zenoh; decisions, directives and status out.

Zenoh callbacks (foreign threads) only copy bytes and hand them to the loop; on the loop a
chunk is decoded and queued per stream (bounded, overflow counted); one processing task
serves the streams round-robin, one chunk at a time, yielding between chunks so that timers
(status, staleness, watchdog) keep their pace.

Hardening (docs/security.md): what Zenoh threads hand to the loop is bounded
(:class:`~daemon.bus.Backlog`), each stream's queue is bounded in chunks and bytes (excess is
dropped and counted on the status topic), and after a silence longer than
``service.stale_after_s`` the window refills before the next prediction, so no decision mixes
in data from before an outage.
A publish that fails (bus down) is counted and never stops the loop; Zenoh reconnects by itself.

Scale-out (docs/scaling.md): the daemons that see each other's liveliness tokens share the
streams by rendezvous hashing with bounded loads (:mod:`daemon.service.membership`); a change of
the members or of the streams hands streams over, and ``<prefix>/daemon/<id>/streams`` says which streams this daemon serves.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import zenoh
from threadpoolctl import threadpool_limits

from daemon.bus import (
    Backlog,
    Received,
    declare_loop_subscriber,
    open_session,
    query_to_loop,
)
from daemon.config import ConfigError, IntentdConfig, load_config
from daemon.core.decision import Mode, cue_kind
from daemon.core.engine import StreamEngine
from daemon.service.membership import Membership, watch
from daemon.service.models import ModelRegistry
from daemon.service.stream_session import StreamSession
from daemon.service.systemd import Notifier
from daemon.wire import EegChunk, Marker, StreamInfo, WireError, decode_chunk, decode_json
from daemon.wire.daemon_status import DaemonStreams
from daemon.wire.keys import (
    daemon_streams_key,
    daemon_token_key,
    decision_key,
    directive_key,
    info_key,
    status_key,
    stream_of,
)

log = logging.getLogger("intentd.service")
_M = TypeVar("_M", StreamInfo, Marker)
JSON = zenoh.Encoding.APPLICATION_JSON
# A starting daemon listens this long to the streams' chunks before it declares its token and
# serves any: longer than a source's chunk period (0.1 s at 160 Hz in chunks of 16).
DISCOVERY_S = 0.5
MAX_PENDING_BYTES = 64 << 20  # per stream, besides service.queue_chunks
BACKLOG_PER_QUEUE = 4  # samples in flight to the loop: this many times service.queue_chunks
# A stream's chunks wait (queued, bounded) this long for the description asked from its source
# (a stream handed over to us, a late join) before they are refused as no_description.
DESCRIPTION_WAIT_S = 1.0


@dataclass
class StreamSlot:
    """A stream's session plus its bus objects and pending chunks."""

    session: StreamSession
    decision_pub: zenoh.Publisher
    status_pub: zenoh.Publisher
    directive_pub: zenoh.Publisher
    pending: deque[tuple[EegChunk, float]] = field(default_factory=deque)
    pending_bytes: int = 0
    high_water: int = 0  # longest the queue has been
    last_query: float = 0.0
    stale_since: float | None = None
    handing_over: bool = False  # another daemon owns it now: no new chunks, the queued ones are decided


class IntentService:
    """Long-running daemon. ``await run(stop)`` until ``stop`` is set (or SIGTERM/SIGINT)."""

    def __init__(
        self,
        cfg: IntentdConfig,
        config_path: str | Path | None = None,
        session: zenoh.Session | None = None,
        base_dir: Path | None = None,
        engine_factory: Callable[..., StreamEngine] = StreamEngine,
    ) -> None:
        self.cfg = cfg
        self.engine_factory = engine_factory
        self.config_path = Path(config_path) if config_path else None
        self.base_dir = base_dir or (self.config_path.parent if self.config_path else Path.cwd())
        self._external_session = session
        self.zsession: zenoh.Session | None = session
        self.daemon_id = cfg.service.daemon_id or f"{socket.gethostname()}-{os.getpid()}"
        self.models = ModelRegistry(cfg.service, self.base_dir)
        self.membership = Membership(self.daemon_id, cfg.bus.prefix)
        self.handed_over = 0  # streams closed because another daemon now owns them
        self._streams_pub: zenoh.Publisher | None = None
        self.streams: dict[str, StreamSlot] = {}
        self.unroutable = 0  # payloads on keys that name no valid stream, or over max_streams
        self.reloads = {"ok": 0, "refused": 0}
        self.model_swaps = {"ok": 0, "refused": 0}  # model files that changed under a served stream
        self._model_stamps: dict[str, tuple[str, int, int] | None] = {}  # stream -> its model file's stamp
        self.publish_errors = 0  # puts that raised (e.g. the session is closing)
        self.backlog = Backlog(BACKLOG_PER_QUEUE * cfg.service.queue_chunks)
        self.info_backlog = Backlog(256)
        self.marker_backlog = Backlog(256)
        self.notifier = Notifier()
        self._wake = asyncio.Event()
        self._stop: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.ready = asyncio.Event()
        self._discovering = True  # listening to the streams before serving any (_serve)

    # -- lifecycle ---------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event | None = None, install_signals: bool = False) -> int:
        self._loop = asyncio.get_running_loop()
        self._stop = stop or asyncio.Event()
        if install_signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._loop.add_signal_handler(sig, self._stop.set)
            self._loop.add_signal_handler(signal.SIGHUP, self.reload)
        with threadpool_limits(self.cfg.service.blas_threads):
            return await self._serve()

    async def _serve(self) -> int:
        assert self._loop is not None and self._stop is not None
        prefix = self.cfg.bus.prefix
        if self.zsession is None:
            self.zsession = open_session(self.cfg.bus)
        z = self.zsession
        # Membership first: the daemons already running are known before any stream is taken,
        # so a joiner takes only its share. The token comes last (make before break): the
        # joiner is already subscribed when the others see it and hand its streams over
        # (docs/scaling.md).
        subs = [await watch(z, self.membership, self._loop, self._rebalance)]
        self._streams_pub = z.declare_publisher(daemon_streams_key(prefix, self.daemon_id), encoding=JSON)
        subs += [
            declare_loop_subscriber(z, f"{prefix}/*/eeg", self._loop, self._on_eeg, self.backlog),
            declare_loop_subscriber(z, f"{prefix}/*/info", self._loop, self._on_info, self.info_backlog),
            declare_loop_subscriber(z, f"{prefix}/*/markers", self._loop, self._on_marker, self.marker_backlog),
        ]
        # Learn the streams before taking any (their chunks reach every daemon): a joiner that
        # knew only some would place them differently from the others (bounded loads).
        await asyncio.sleep(DISCOVERY_S)
        self._discovering = False
        token = z.liveliness().declare_token(daemon_token_key(prefix, self.daemon_id))
        # Ask every source that is already running for its description (late join).
        query_to_loop(z, f"{prefix}/*/info", self._loop, self._on_info)
        tasks = [
            asyncio.create_task(self._process_loop(), name="process"),
            asyncio.create_task(self._status_loop(), name="status"),
        ]
        if self.cfg.service.model_poll_s > 0:
            tasks.append(asyncio.create_task(self._model_watch_loop(), name="model-watch"))
        if self.notifier.watchdog_interval and self.cfg.service.watchdog:
            tasks.append(asyncio.create_task(self._watchdog_loop(), name="watchdog"))
        self.notifier.notify("READY=1", f"STATUS=serving {prefix}/*/eeg as {self.daemon_id}")
        log.info("intentd %s ready: %s mode, prefix %s", self.daemon_id, self.cfg.bus.mode, prefix)
        self.ready.set()
        try:
            await self._stop.wait()
        finally:
            self.notifier.notify("STOPPING=1")
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await t
            for s in subs:
                s.undeclare()
            if self._streams_pub is not None:
                self._streams_pub.undeclare()
            token.undeclare()
            for name in list(self.streams):
                self._close_stream(name)
            if self._external_session is None:
                z.close()
            self.notifier.close()
            log.info("intentd %s stopped", self.daemon_id)
        return 0

    def stop(self) -> None:
        if self._stop is not None:
            self._stop.set()

    # -- inputs (on the loop) -----------------------------------------------------------------
    def serves(self, stream: str) -> bool:
        """Whether ``stream`` is ours: bounded-load rendezvous hashing of the streams and the
        live daemons we see (none while we are still learning the streams)."""
        return not self._discovering and self.membership.serves(stream)

    def _rebalance(self) -> None:
        """The membership changed: stop taking chunks, at once, of every stream another daemon
        now owns; decide the chunks already queued (the new owner subscribed after some of them
        were sent, docs/scaling.md), then close the stream.

        Streams we gain open on their next chunk (:meth:`_slot`): a fresh window, the
        description asked from the source, ``warmup`` decisions until the window is full.
        """
        for name, slot in list(self.streams.items()):
            if self.serves(name):
                slot.handing_over = False  # it came back before the queue ran dry: keep the window
                continue
            if not slot.handing_over:
                self.handed_over += 1
                log.info("stream %s handed over to %s", name, self.membership.owner(name))
            slot.handing_over = True
            if not slot.pending:
                self._close_stream(name)

    def _slot(self, stream: str) -> StreamSlot | None:
        slot = self.streams.get(stream)
        if slot is not None:
            return None if slot.handing_over else slot
        if not self.serves(stream):
            return None
        if len(self.streams) >= self.cfg.service.max_streams:
            self.unroutable += 1
            return None
        assert self.zsession is not None
        prefix = self.cfg.bus.prefix
        model, reason = self.models.resolve(stream)
        sess = StreamSession(
            stream, model, self.cfg.engine.decision, self.daemon_id,
            fast=self.cfg.service.fast_mode, publish_every=self.cfg.engine.decision.publish_every,
            engine_factory=self.engine_factory,
        )
        if reason:
            sess.error = reason
        self._model_stamps[stream] = self._model_stamp(stream, "")
        slot = StreamSlot(
            sess,
            self.zsession.declare_publisher(decision_key(prefix, stream), encoding=JSON),
            self.zsession.declare_publisher(status_key(prefix, stream), encoding=JSON),
            self.zsession.declare_publisher(directive_key(prefix, stream), encoding=JSON),
        )
        self.streams[stream] = slot
        log.info("stream %s appeared (%s)", stream, model.model_id[:19] if model else reason)
        return slot

    def _routed(self, item: Received, kind: type[_M], counter: str, what: str) -> tuple[StreamSlot, _M] | None:
        """A put on a served stream's key, decoded as ``kind``; None when it is not ours. A
        message that does not decode is counted on its stream (``<counter>_<error kind>``) and
        kept as the stream's ``last_rejection``: ``what`` names it for the operator."""
        stream = stream_of(item.key, self.cfg.bus.prefix)
        if stream is None or item.kind != "put":
            self.unroutable += stream is None
            return None
        slot = self._slot(stream)
        if slot is None:
            return None
        try:
            return slot, decode_json(item.payload, kind)
        except WireError as exc:
            sess = slot.session
            sess.reject(f"{counter}_{exc.kind}")
            sess.last_rejection = f"{what} refused: {exc}"
            log.warning("%s: %s", stream, sess.last_rejection)
            return None

    def _on_info(self, item: Received) -> None:
        routed = self._routed(item, StreamInfo, "info", "stream description")
        if routed is None:
            return
        slot, info = routed
        sess = slot.session
        if info.stream != sess.stream:
            sess.reject("info_value")
            sess.last_rejection = f"description names stream {info.stream!r} but came on {item.key}"
            return
        if info.subject and sess.model is None:
            model, reason = self.models.resolve(sess.stream, info.subject)
            if model is not None:
                sess.set_model(model)
        sess.on_info(info)
        self._wake.set()  # chunks held for this description

    def _on_marker(self, item: Received) -> None:
        """Cued mode: a go/left/right marker of a served stream becomes ``engine.cue(label, t)``."""
        if self.cfg.engine.decision.mode != Mode.CUED:
            return
        routed = self._routed(item, Marker, "marker", "marker")
        if routed is None:
            return
        slot, marker = routed
        kind = cue_kind(marker.label)
        if kind is not None and kind.value in self.cfg.service.cue_markers:
            slot.session.on_marker(marker)

    def _on_eeg(self, item: Received) -> None:
        stream = stream_of(item.key, self.cfg.bus.prefix)
        if stream is None:
            self.unroutable += 1
            return
        if self.membership.see(stream, time.monotonic()):
            self._rebalance()  # a new stream can move others (bounded loads)
        slot = self._slot(stream)
        if slot is None:
            return
        sess = slot.session
        try:
            chunk = decode_chunk(item.payload)
        except WireError as exc:
            sess.reject(exc.kind)
            sess.last_rejection = f"EEG chunk refused: {exc}"
            return
        info = sess.info
        if info is None or chunk.desc_id != info.desc_id or chunk.n_channels != len(info.channels):
            # Joined late, or the description changed: ask the source (at most once a second).
            now = time.monotonic()
            if now - slot.last_query > 1.0:
                slot.last_query = now
                assert self._loop is not None and self.zsession is not None
                query_to_loop(self.zsession, info_key(self.cfg.bus.prefix, stream), self._loop, self._on_info)
        size = chunk.data.nbytes
        if len(slot.pending) >= self.cfg.service.queue_chunks or slot.pending_bytes + size > MAX_PENDING_BYTES:
            sess.skip(chunk, "overflow")
            return
        slot.pending.append((chunk, item.received))
        slot.pending_bytes += size
        slot.high_water = max(slot.high_water, len(slot.pending))
        self._wake.set()

    # -- processing --------------------------------------------------------------------------
    async def _process_loop(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            busy = True
            while busy:
                busy = False
                for name, slot in list(self.streams.items()):
                    if self.streams.get(name) is not slot:
                        continue  # closed while we yielded: its publishers are gone
                    if not slot.pending or self._awaiting_description(slot):
                        continue
                    busy = True
                    chunk, received = slot.pending.popleft()
                    slot.pending_bytes -= chunk.data.nbytes
                    self._process(name, slot, chunk, received)
                    if slot.handing_over and not slot.pending:
                        self._close_stream(name)
                    await asyncio.sleep(0)

    @staticmethod
    def _awaiting_description(slot: StreamSlot) -> bool:
        return slot.session.info is None and time.monotonic() - slot.last_query < DESCRIPTION_WAIT_S

    def _process(self, name: str, slot: StreamSlot, chunk: EegChunk, received: float) -> None:
        sess = slot.session
        if sess.last_chunk_time is not None and received - sess.last_chunk_time > self.cfg.service.stale_after_s:
            # Resuming after silence (router restart, source pause): the window holds data older
            # than the staleness bound, so it refills before the next prediction.
            sess.restart()
        try:
            out = sess.on_chunk(chunk, received)
        except Exception as exc:  # never let one stream's fault stop the service
            log.exception("%s: chunk processing failed", name)
            sess.reject("internal")
            sess.last_rejection = f"internal error: {exc!r}"
            if sess.engine is not None:
                sess.engine.reset()
            return
        if out is None:
            return
        now = time.time()
        # Working off a backlog after a stall: the person's intention of seconds ago must not
        # move the robot now (its own age check sees only t_published).
        late = now - received > self.cfg.service.max_data_age_s
        if out.decision is not None:
            decision = sess.withhold_late(out.decision) if late else out.decision
            decision = decision.model_copy(update={"t_published": now})
            if self._put(slot.decision_pub, decision.encode()):
                sess.latency.add(decision.t_published - received)
        # Directives after the decision of the same chunk (the robot's keep-alive comes first).
        for directive in out.directives:
            if late:
                sess.directives_late += 1
                log.warning("%s: directive %s withheld: its data is %.2f s old", name, directive.side, now - received)
                continue
            self._put(slot.directive_pub, directive.model_copy(update={"t_published": time.time()}).encode())

    def _put(self, publisher: zenoh.Publisher, payload: bytes) -> bool:
        try:
            publisher.put(payload)
        except Exception:  # noqa: BLE001 - the bus failing must not stop the service
            self.publish_errors += 1
            log.warning("publish failed (%d so far)", self.publish_errors, exc_info=True)
            return False
        return True

    # -- timers ------------------------------------------------------------------------------
    async def _status_loop(self) -> None:
        period = 1.0 / self.cfg.service.status_hz
        while True:
            await asyncio.sleep(period)
            self.publish_status()
            self._wake.set()  # chunks that waited DESCRIPTION_WAIT_S in vain are refused now

    def daemon_status(self, t: float) -> DaemonStreams:
        """This daemon's view: the members it sees and the streams it serves."""
        return DaemonStreams(daemon=self.daemon_id, members=sorted(self.membership.members),
                             streams=sorted(n for n, s in self.streams.items() if not s.handing_over), t=t)

    def publish_status(self) -> None:
        now = time.time()
        svc = self.cfg.service
        prefix = self.cfg.bus.prefix
        if self.membership.forget(time.monotonic(), svc.close_after_s):
            self._rebalance()  # streams silent as long as it takes to close one leave the assignment
        for key, n in self.backlog.take_dropped().items():
            stream = stream_of(key, prefix)
            slot = self.streams.get(stream) if stream else None
            if slot is not None:
                slot.session.rejected["backlog"] += n  # chunks dropped before decoding
            else:
                self.unroutable += n
        for name, slot in list(self.streams.items()):
            sess = slot.session
            last = sess.last_chunk_time
            if last is not None and now - last > svc.stale_after_s:
                if not sess.stale:
                    log.info("stream %s is stale (no chunk for %.1f s)", name, now - last)
                sess.stale = True
                # A stream with queued chunks is not silent, only behind (a daemon working off
                # a backlog): closing it would throw them away with its publishers.
                if now - last > svc.close_after_s and not slot.pending:
                    self._put(slot.status_pub, sess.status(now).encode())
                    self._close_stream(name)
                    continue
            self._put(slot.status_pub, sess.status(now).encode())
        if self._streams_pub is not None:
            self._put(self._streams_pub, self.daemon_status(now).encode())

    async def _watchdog_loop(self) -> None:
        assert self.notifier.watchdog_interval is not None
        while True:
            self.notifier.notify("WATCHDOG=1")
            await asyncio.sleep(self.notifier.watchdog_interval)

    def _close_stream(self, name: str) -> None:
        slot = self.streams.pop(name, None)
        self._model_stamps.pop(name, None)
        if slot is None:
            return
        slot.decision_pub.undeclare()
        slot.status_pub.undeclare()
        slot.directive_pub.undeclare()
        log.info("stream %s closed", name)

    # -- reload ------------------------------------------------------------------------------
    def reload(self) -> bool:
        """SIGHUP: re-read the config and models; anything invalid is refused, the old kept."""
        self.notifier.notify("RELOADING=1", f"MONOTONIC_USEC={time.monotonic_ns() // 1000}")
        try:
            ok = self._reload()
        finally:
            self.notifier.notify("READY=1")
        self.reloads["ok" if ok else "refused"] += 1
        return ok

    def _reload(self) -> bool:
        cfg = self.cfg
        if self.config_path is not None:
            try:
                cfg = load_config(self.config_path)
            except ConfigError as exc:
                log.error("reload refused, keeping the running configuration: %s", exc)
                return False
            except ValueError as exc:  # e.g. a file that is not UTF-8 (load_config lets it through)
                log.error("reload refused, keeping the running configuration: %s: %s", self.config_path, exc)
                return False
            if cfg.bus != self.cfg.bus:
                log.warning("bus settings changed: they take effect on restart only")
                cfg = cfg.model_copy(update={"bus": self.cfg.bus})
        registry = ModelRegistry(cfg.service, self.base_dir)
        registry._cache = self.models._cache  # unchanged files are not re-read
        all_ok = True
        for name, slot in self.streams.items():
            slot.session.set_decision(cfg.engine.decision, cfg.engine.decision.publish_every)
            all_ok &= self._swap_model(name, slot, registry, "reload")
        self.cfg, self.models = cfg, registry
        return all_ok

    def _swap_model(self, name: str, slot: StreamSlot, registry: ModelRegistry, why: str) -> bool:
        """Serve ``name`` with the model its files give now; a file that does not load is refused
        (logged, and the stream's status says why) and the model in service stays."""
        sess = slot.session
        self._model_stamps[name] = self._model_stamp(name, sess.subject, registry)
        model, reason = registry.resolve(name, sess.subject)
        if model is None:
            if sess.model is None:  # nothing in service: the stream stays in error, saying why
                sess.error = reason
                return self._model_stamps[name] is None  # no file at all is no refusal
            log.error("%s: new model refused (%s); keeping %s", name, reason, sess.model.model_id[:19])
            sess.last_rejection = f"model refused on {why}: {reason}"
            return False
        if sess.model is None or model.model_id != sess.model.model_id:
            sess.set_model(model)
            log.info("%s: now served by %s", name, model.model_id[:19])
        return True

    # -- model files ---------------------------------------------------------------------------
    def _model_stamp(self, stream: str, subject: str, registry: ModelRegistry | None = None) -> tuple[str, int, int] | None:
        """(path, size, mtime) of the file that would serve ``stream`` now, or None (none exists)."""
        for path in (registry or self.models).candidates(stream, subject):
            try:
                st = path.stat()
            except OSError:
                continue
            return str(path), st.st_size, st.st_mtime_ns
        return None

    def check_models(self) -> None:
        """Serve each stream whose model file changed (written anew, or another candidate now
        exists) with the new file, without a restart; a bad file is refused, the old model kept."""
        for name, slot in list(self.streams.items()):
            if slot.handing_over:
                continue
            if self._model_stamp(name, slot.session.subject) == self._model_stamps.get(name):
                continue
            ok = self._swap_model(name, slot, self.models, "file change")
            self.model_swaps["ok" if ok else "refused"] += 1

    async def _model_watch_loop(self) -> None:
        while True:
            await asyncio.sleep(self.cfg.service.model_poll_s)
            self.check_models()
