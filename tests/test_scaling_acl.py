"""Membership through the shipped access control (deploy/zenoh/router-acl-tls.json5): daemons
with the daemon certificate see each other's tokens, and an operator sees the assignment."""

from __future__ import annotations

import asyncio
import json
import time

from daemon.bus import open_session
from daemon.config import parse_config
from daemon.service.daemon import IntentService
from tests.test_hardening_security import SecureBus, certs  # noqa: F401 - the certificates fixture


def test_daemons_see_each_other_through_the_acl(certs, tmp_path):  # noqa: F811
    sb = SecureBus(certs, tmp_path)
    views: dict[str, dict] = {}

    def on_view(sample) -> None:  # a Zenoh thread: a dict store only
        m = json.loads(sample.payload.to_bytes())
        views[m["daemon"]] = m

    with sb.router():
        sessions = {i: open_session(sb.bus("daemon")) for i in ("a", "b")}
        operator = open_session(sb.bus("operator"))
        sub = operator.declare_subscriber("intentd/daemon/*/streams", on_view)

        async def main() -> None:
            stop = asyncio.Event()
            svcs = [IntentService(parse_config({"bus": sb.bus("daemon").model_dump(),
                                                "service": {"model_dir": str(tmp_path), "daemon_id": i,
                                                            "status_hz": 10.0}}, {}), session=z)
                    for i, z in sessions.items()]
            tasks = [asyncio.create_task(s.run(stop)) for s in svcs]
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not (
                    set(views) == {"a", "b"} and all(v["members"] == ["a", "b"] for v in views.values())):
                await asyncio.sleep(0.05)
            stop.set()
            await asyncio.gather(*tasks)

        try:
            asyncio.run(main())
        finally:
            sub.undeclare()
            for z in (*sessions.values(), operator):
                z.close()
    assert set(views) == {"a", "b"}, views
    assert views["a"]["members"] == views["b"]["members"] == ["a", "b"], views
