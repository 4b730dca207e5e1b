"""The page: an aiohttp server with one HTML page, its script, a JSON snapshot and a WebSocket.

Every ``1 / push_hz`` s the state is brought up to date (:meth:`MonitorState.tick`) and one
message is built and sent to every open page: the current view plus the trace points and
events since the last message. A page that connects gets the whole view first. A page that
does not keep up (a send that takes longer than a second) is closed; it reconnects by itself.

Who can connect: the server binds ``monitor.host`` (loopback by default). With
``monitor.token`` set, every request needs it, as ``?token=`` (the page then keeps it in a
cookie) or as ``Authorization: Bearer``. A WebSocket whose ``Origin`` is another site is
refused, so a page on the web cannot read the monitor through the operator's browser.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import time
from pathlib import Path
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from daemon.config.monitor import MonitorConfig
from daemon.monitor.state import MonitorState

log = logging.getLogger("intentd.monitor")

COOKIE = "intentd_monitor"
SEND_TIMEOUT_S = 1.0
STATIC = {"/": ("index.html", "text/html"), "/monitor.js": ("monitor.js", "text/javascript"),
          "/monitor.css": ("monitor.css", "text/css")}


STATIC_DIR = Path(__file__).resolve().parent / "static"  # installed with the package (package-data)


def _static(name: str) -> bytes:
    return (STATIC_DIR / name).read_bytes()


class MonitorServer:
    """Serves ``state`` on ``cfg.host:cfg.port``; ``collect`` (optional) runs before each update."""

    def __init__(self, cfg: MonitorConfig, state: MonitorState, collect=None) -> None:
        self.cfg = cfg
        self.state = state
        self.collect = collect
        self.clients: set[web.WebSocketResponse] = set()
        self.refused_clients = 0
        self.pushes = 0
        self._sent = 0  # state cursor of the last message
        self._files = {path: (_static(name), ctype) for path, (name, ctype) in STATIC.items()}
        self._runner: web.AppRunner | None = None
        self._task: asyncio.Task | None = None
        self.url = ""

    # -- lifecycle ----------------------------------------------------------------------------
    async def start(self) -> str:
        """Listen and start pushing; returns the page's URL (with the actual port)."""
        app = web.Application(middlewares=[self._auth])
        for path in STATIC:
            app.router.add_get(path, self._file)
        app.router.add_get("/snapshot.json", self._snapshot)
        app.router.add_get("/ws", self._ws)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.cfg.host, self.cfg.port)
        await site.start()
        host, port = self._runner.addresses[0][:2]
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{port}/"
        self._sent = self.state.cursor  # a page that connects gets the whole view first
        self._task = asyncio.create_task(self._push_loop(), name="monitor-push")
        return self.url

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for ws in list(self.clients):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    # -- access -------------------------------------------------------------------------------
    @web.middleware
    async def _auth(self, request: web.Request, handler):
        token = self.cfg.token
        if token is None:
            return await handler(request)
        given = request.query.get("token") or request.cookies.get(COOKIE) or ""
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given = auth[7:]
        if not hmac.compare_digest(given.encode(), token.encode()):
            return web.Response(status=401, text="intentd monitor: a token is required (monitor.token; open the "
                                "page as /?token=...)\n")
        response = await handler(request)
        if "token" in request.query and isinstance(response, web.Response):
            response.set_cookie(COOKIE, token, httponly=True, samesite="Strict")
        return response

    # -- handlers -----------------------------------------------------------------------------
    async def _file(self, request: web.Request) -> web.Response:
        body, ctype = self._files[request.path]
        return web.Response(body=body, content_type=ctype, headers={"Cache-Control": "no-cache"})

    async def _snapshot(self, request: web.Request) -> web.Response:
        return web.Response(text=self._encode(self.state.snapshot(time.time())), content_type="application/json")

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin and urlsplit(origin).netloc != request.host:
            return web.Response(status=403, text="intentd monitor: WebSocket from another origin refused\n")
        if len(self.clients) >= self.cfg.max_clients:
            self.refused_clients += 1
            return web.Response(status=503, text=f"intentd monitor: {self.cfg.max_clients} pages are open already\n")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=4096)
        await ws.prepare(request)
        await ws.send_str(self._encode({**self.state.snapshot(time.time()), "full": True}))
        self.clients.add(ws)
        try:
            async for msg in ws:  # the page sends nothing; read to notice the close
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            self.clients.discard(ws)
        return ws

    # -- pushing ------------------------------------------------------------------------------
    @staticmethod
    def _encode(view: dict) -> str:
        return json.dumps(view, separators=(",", ":"), allow_nan=False)

    def update(self) -> str | None:
        """Bring the state up to date and encode the message for the open pages (None: no page)."""
        now = time.time()
        if self.collect is not None:
            self.collect()
        self.state.tick(now)
        since, self._sent = self._sent, self.state.cursor
        if not self.clients:
            return None  # a page that connects gets the whole view
        return self._encode({**self.state.snapshot(now, since=since), "full": False})

    async def _push_loop(self) -> None:
        period = 1.0 / self.cfg.push_hz
        next_t = time.monotonic()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if time.monotonic() - next_t > 1.0:
                next_t = time.monotonic()  # fell behind (a stalled machine): no burst
            try:
                message = self.update()
            except Exception:  # noqa: BLE001 - the page must outlive a fault in one update
                log.exception("monitor: update failed")
                continue
            self.pushes += 1
            if message is not None:
                await asyncio.gather(*(self._send(ws, message) for ws in list(self.clients)))

    async def _send(self, ws: web.WebSocketResponse, message: str) -> None:
        try:
            await asyncio.wait_for(ws.send_str(message), SEND_TIMEOUT_S)
        except (asyncio.TimeoutError, ConnectionError, RuntimeError):
            self.clients.discard(ws)
            with contextlib.suppress(Exception):
                await ws.close()
