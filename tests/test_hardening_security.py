"""Security: nothing on a load path can run code from data, and the shipped Zenoh access control
(deploy/zenoh/router-acl-tls.json5) with mutual TLS lets only the daemon's decisions reach (and
move) the robot. Certificates are generated at test time with ``openssl``; a real router process."""

from __future__ import annotations

import ast
import asyncio
import io
import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh

from adapters.robot.adapter import RobotAdapter
from adapters.sources.publisher import StreamPublisher, make_stream_info
from daemon.bus import open_session
from daemon.config import (
    BusConfig,
    ConfigError,
    IntentdConfig,
    RobotConfig,
    load_config,
    parse_config,
)
from daemon.core.model import ArtifactError, load_model, save_model
from daemon.service.daemon import IntentService
from tests.conftest import free_port
from tests.hardening_fixtures import ROOT, router_process, start_router, stop_router
from tests.robot_fixtures import decision_json, directive_json
from tests.tiny_model import CHANNELS, synthetic, tiny_model
from tests.tls_certs import have_openssl, make_certs

# -- 1. no code from data ----------------------------------------------------------------------

BANNED_MODULES = {"pickle", "_pickle", "cPickle", "joblib", "dill", "cloudpickle", "marshal", "shelve",
                  "importlib", "runpy", "pydoc"}
BANNED_CALLS = {"eval", "exec", "__import__", "compile", "globals", "breakpoint"}
BANNED_ATTR_CALLS = {("yaml", "load"), ("yaml", "unsafe_load"), ("yaml", "full_load"), ("yaml", "load_all"),
                     ("pd", "read_pickle"), ("pandas", "read_pickle"), ("torch", "load"),
                     ("importlib", "import_module")}
# The one sanctioned dynamic import: the CLI's fixed table of sub-command modules (checked below).
ALLOWED = {("daemon/apps/cli.py", "importlib")}


def unsafe_constructs(source: str, name: str) -> list[str]:
    """Every construct that can turn data into code, as ``file:line: what``."""
    found = []
    tree = ast.parse(source, name)
    for node in ast.walk(tree):
        where = f"{name}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import | ast.ImportFrom):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [f"{node.module}.{a.name}" for a in node.names]
            for m in mods:
                top = m.split(".")[0]
                if top in BANNED_MODULES and m != "importlib.metadata" and (name, top) not in ALLOWED:
                    found.append(f"{where}: import {m}")
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in BANNED_CALLS:
                found.append(f"{where}: {f.id}()")
            elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
                pair = (f.value.id, f.attr)
                if pair in BANNED_ATTR_CALLS and (name, pair[0]) not in ALLOWED:
                    found.append(f"{where}: {pair[0]}.{pair[1]}()")
                if pair in (("np", "load"), ("numpy", "load")):
                    kw = {k.arg: k.value for k in node.keywords}
                    v = kw.get("allow_pickle")
                    if not (isinstance(v, ast.Constant) and v.value is False):
                        found.append(f"{where}: np.load without allow_pickle=False")
    return found


def test_scanner_catches_each_construct():
    bad = ("import pickle\nfrom joblib import load\nimport importlib\nx = eval('1')\nexec('y=1')\n"
           "import yaml\nyaml.load(s)\nimport numpy as np\nnp.load(p)\nnp.load(p, allow_pickle=True)\n"
           "__import__('os')\n")
    found = unsafe_constructs(bad, "probe.py")
    assert len(found) == 9, found
    assert unsafe_constructs("import numpy as np\nnp.load(p, allow_pickle=False)\nimport yaml\nyaml.safe_load(s)\n",
                             "ok.py") == []


def test_no_pickle_eval_or_dynamic_import_on_any_load_path():
    files = sorted(p for d in ("daemon", "adapters") for p in (ROOT / d).rglob("*.py"))
    assert len(files) > 40
    found = []
    for p in files:
        found += unsafe_constructs(p.read_text(encoding="utf-8"), str(p.relative_to(ROOT)))
    assert found == [], "\n".join(found)
    # The CLI's import_module takes modules from a literal table of our own packages only.
    cli = ast.parse((ROOT / "daemon/apps/cli.py").read_text())
    table = next(n.value for n in ast.walk(cli) if isinstance(n, ast.AnnAssign | ast.Assign)
                 and "COMMANDS" in ast.unparse(n.targets[0] if isinstance(n, ast.Assign) else n.target))
    modules = [module for module, _ in ast.literal_eval(table).values()]
    assert len(modules) > 10 and all(m.startswith(("daemon.", "adapters.")) for m in modules)
    calls = [n for n in ast.walk(cli) if isinstance(n, ast.Call) and ast.unparse(n.func) == "importlib.import_module"]
    assert sorted(ast.unparse(c.args[0]) for c in calls) == ["COMMANDS[args.command][0]", "module"]


class _Boom:
    def __reduce__(self):
        return (Path.touch, (Path(_Boom.marker),))


def test_model_and_config_files_are_data(tmp_path):
    """A pickled object inside a model file, a python tag inside YAML: refused, never run."""
    _Boom.marker = str(tmp_path / "ran")
    good = tmp_path / "good.npz"
    save_model(tiny_model(), good)
    with np.load(good, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["reference"] = np.array([_Boom()], dtype=object)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    (tmp_path / "evil.npz").write_bytes(buf.getvalue())
    with pytest.raises(ArtifactError):
        load_model(tmp_path / "evil.npz")
    cfg = tmp_path / "evil.yaml"
    cfg.write_text(f"service: !!python/object/apply:pathlib.Path.touch [!!python/object/apply:pathlib.Path "
                   f"['{_Boom.marker}']]\n")
    with pytest.raises(ConfigError):
        load_config(cfg)
    assert not Path(_Boom.marker).exists()
    # Class names in a config are looked up in fixed tables, never imported.
    with pytest.raises(ConfigError):
        parse_config({"engine": {"classifier": {"kind": "os.system"}}}, {})


# -- 2. Zenoh access control and TLS on loopback -------------------------------------------------

DEPLOY = ROOT / "deploy" / "zenoh"


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    if not have_openssl():
        pytest.skip("needs the openssl CLI to make test certificates")
    return make_certs(tmp_path_factory.mktemp("tls"))


class SecureBus:
    """The shipped JSON5 files with the test's certificate directory and port filled in."""

    def __init__(self, certs: Path, d: Path, acl: bool = True) -> None:
        self.certs, self.d, self.port = certs, d, free_port()
        text = self._text("router-acl-tls.json5")
        if not acl:
            text = text.replace("access_control: {\n    enabled: true", "access_control: {\n    enabled: false")
            assert "enabled: false" in text
        router_file = d / "router.json5"
        router_file.write_text(text)
        (d / "router.yaml").write_text(yaml.safe_dump({"bus": {"zenoh_config_file": str(router_file)}}))
        self.endpoint = f"tls/localhost:{self.port}"

    def _text(self, name: str) -> str:
        return (DEPLOY / name).read_text().replace("/etc/intentd/tls", str(self.certs)).replace(
            "localhost:7447", f"localhost:{self.port}")

    def bus(self, role: str, cert: str | None = None) -> BusConfig:
        text = self._text(f"client-{role}-tls.json5")
        if cert is not None:
            text = text.replace(f"intentd-{role}", cert)
        f = self.d / f"client-{role}-{cert or role}.json5"
        f.write_text(text)
        return BusConfig(mode="client", connect=[self.endpoint], multicast_scouting=False, zenoh_config_file=str(f))

    def router(self):
        return router_process(self.port, self.d / "router.yaml", listen=self.endpoint)


def _attack_run(certs: Path, d: Path, acl: bool) -> dict:
    """Daemon, source, robot adapter and an attacker with a valid *source* certificate that
    publishes confident fresh decisions in the daemon's name (and tries to read decisions)."""
    d.mkdir()
    save_model(tiny_model(), d / "s1.npz")
    sb = SecureBus(certs, d, acl)
    out: dict = {}
    with sb.router():
        z = {role: open_session(sb.bus(role)) for role in ("daemon", "robot", "source")}
        attacker = open_session(sb.bus("source"))
        observer = open_session(sb.bus("robot"))  # sees what a robot-role subscriber receives
        seen: list[dict] = []
        stolen: list[dict] = []
        subs = [observer.declare_subscriber("intentd/*/decision", lambda s: seen.append(json.loads(s.payload.to_bytes()))),
                attacker.declare_subscriber("intentd/*/decision", lambda s: stolen.append(json.loads(s.payload.to_bytes())))]
        cfg = parse_config({"bus": sb.bus("daemon").model_dump(), "service": {"model_dir": str(d)},
                            "engine": {"decision": {"threshold": 0.55, "queue": 8}}}, {})
        svc = IntentService(cfg, session=z["daemon"])
        adapter = RobotAdapter(IntentdConfig(bus=sb.bus("robot"), robot=RobotConfig()), z["robot"])

        async def main():
            stop = asyncio.Event()
            tasks = [asyncio.create_task(svc.run(stop)), asyncio.create_task(adapter.run(stop))]
            await asyncio.wait_for(svc.ready.wait(), 10)
            await asyncio.sleep(0.5)
            # Phase 1: no EEG, the daemon is alive; only the attacker "decides".
            evil = attacker.declare_publisher("intentd/s1/decision")
            evil_directive = attacker.declare_publisher("intentd/s1/directive")
            for k in range(20):
                evil.put(decision_json("left", time.time(), 10_000_000 + k, daemon=svc.daemon_id))
                if k == 1:  # the forged commit that would move the arm, after a forged decision
                    evil_directive.put(directive_json("left", time.time(), f"{k:032x}", daemon=svc.daemon_id,
                                                      stream="s1"))
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.3)
            out["attack_accepted"] = adapter.sim.safety.accepted
            out["attack_directives_accepted"] = adapter.sim.safety.directives_accepted
            out["attack_fetches"] = len(adapter.sim.fetches)
            # Phase 2: real EEG through the daemon: its decisions do reach the robot.
            pub = StreamPublisher(z["source"], "intentd", make_stream_info("s1", list(CHANNELS), 160.0))
            data = synthetic(seed=2).data
            for i in range(0, 640, 32):
                pub.publish(data[i : i + 32], i / 160.0)
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.5)
            out["legit_accepted"] = adapter.sim.safety.accepted - out["attack_accepted"]
            pub.close()
            evil.undeclare()
            evil_directive.undeclare()
            stop.set()
            await asyncio.gather(*tasks)

        try:
            asyncio.run(main())
        finally:
            for s in subs:
                s.undeclare()
            for s in (*z.values(), attacker, observer):
                s.close()
        out["seen_attacker"] = sum(m["seq"] >= 10_000_000 for m in seen)
        out["seen_daemon"] = sum(m["seq"] < 10_000_000 for m in seen)
        # (its own puts reach its own subscriber inside the session; the daemon's must not)
        out["stolen"] = sum(m["seq"] < 10_000_000 for m in stolen)
    return out


def test_acl_only_the_daemon_decides_and_only_the_robot_listens(certs, tmp_path):
    on = _attack_run(certs, tmp_path / "on", acl=True)
    print("ACL_ON", json.dumps(on))
    assert on["attack_accepted"] == 0 and on["attack_directives_accepted"] == 0
    assert on["attack_fetches"] == 0 and on["seen_attacker"] == 0
    assert on["seen_daemon"] == 20 and on["legit_accepted"] == 20
    assert on["stolen"] == 0  # a source may not subscribe to decisions


def test_without_the_acl_the_same_attack_gets_through(certs, tmp_path):
    """The control experiment: the very same run with access control disabled."""
    off = _attack_run(certs, tmp_path / "off", acl=False)
    print("ACL_OFF", json.dumps(off))
    assert off["seen_attacker"] == 20 and off["attack_accepted"] == 20 and off["stolen"] > 0
    assert off["attack_directives_accepted"] == 1  # the forged "left" directive ...
    assert off["attack_fetches"] >= 1  # ... moved the arm


def test_tls_refuses_foreign_certificates_and_plain_tcp(certs, tmp_path, monkeypatch):
    """Each refusal is the router's TLS refusing that link, not any failure to open a session:
    the client fails to connect (not to parse its config), and the router's TLS layer logs why
    (an unknown issuer; a plain-TCP hello that is no TLS record)."""
    sb = SecureBus(certs, tmp_path)
    monkeypatch.setenv("RUST_LOG", "zenoh_link_tls=warn")  # the router process logs its TLS refusals
    results = {}
    router = start_router(sb.port, sb.d / "router.yaml", listen=sb.endpoint, stdout=subprocess.PIPE)
    try:
        ok = open_session(sb.bus("operator"))
        results["valid_certificate"] = "connected"
        ok.close()
        for name, bus in (
            ("certificate_from_another_ca", sb.bus("robot", cert="rogue")),
            ("no_tls", BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{sb.port}"], multicast_scouting=False)),
        ):
            try:
                s = open_session(bus)
            except zenoh.ZError as exc:
                results[name] = f"refused: {str(exc).split(' at ')[0]}"
            else:
                s.close()
                results[name] = "connected"
    finally:
        router.terminate()
        log = router.communicate(timeout=10)[0]
        stop_router(router)
    print("TLS", json.dumps(results))
    assert results["certificate_from_another_ca"].startswith("refused: Unable to connect to any of")
    assert results["no_tls"].startswith("refused: Unable to connect to any of")
    assert log.count("invalid peer certificate: UnknownIssuer") == 1, log  # the rogue CA's certificate
    assert log.count("received corrupt message of type InvalidContentType") == 1, log  # plain TCP
