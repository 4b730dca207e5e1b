"""The import direction of the house (docs/architecture.md, "Layers"): every import of a
``daemon`` or ``adapters`` module, at module level or inside a function, read from the source
with ``ast``, must point down or sideways within its layer.

    wire, config, datasets  <-  core (pure math)  <-  service  <-  offline  <-  apps
                 ^            \\<- bus <-----------/                            |
                 +------------- adapters (wire, bus, config, datasets only) <--+
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# layer -> the layers its modules may import (besides their own). apps may import anything.
ALLOWED: dict[str, set[str]] = {
    "daemon.wire": set(),
    "daemon.config": set(),
    "daemon.progress": set(),  # the one tqdm wrapper of the commands (imports nothing of intentd)
    "daemon.datasets": {"daemon.wire"},
    "daemon.core": {"daemon.config", "daemon.wire"},
    "daemon.bus": {"daemon.config", "daemon.wire"},
    "daemon.service": {"daemon.core", "daemon.bus", "daemon.config", "daemon.wire"},
    "daemon.monitor": {"daemon.bus", "daemon.config", "daemon.wire"},  # a read-only client of the bus
    "daemon.offline": {"daemon.service", "daemon.core", "daemon.bus", "daemon.config", "daemon.wire",
                       "daemon.datasets", "daemon.progress"},
    "adapters": {"daemon.wire", "daemon.bus", "daemon.config", "daemon.datasets", "daemon.progress"},
    "daemon.apps": {"*"},
}
TOP = {"daemon", "daemon.__main__"}  # the package itself and `python -m daemon`: entry points


def layer_of(module: str) -> str:
    if module in TOP:
        return "daemon.apps"
    if module.startswith("adapters"):
        return "adapters"
    prefix = ".".join(module.split(".")[:2])
    if prefix not in ALLOWED:
        raise AssertionError(f"{module}: in no layer (a new top-level folder in daemon/ needs a place "
                             "in docs/architecture.md and in ALLOWED)")
    return prefix


def modules() -> dict[str, Path]:
    out = {}
    for top in ("daemon", "adapters"):
        for f in sorted((ROOT / top).rglob("*.py")):
            parts = f.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return [(n, m) for n, m in found if m.split(".")[0] in ("daemon", "adapters")]


def violations(mods: dict[str, Path]) -> list[str]:
    bad = []
    for mod, path in mods.items():
        own = layer_of(mod)
        allowed = ALLOWED[own] | {own}
        for line, target in imports(path):
            other = layer_of(target)
            if "*" not in allowed and other not in allowed:
                where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
                bad.append(f"{where}:{line}: {own} imports {target} ({other})")
    return bad


def test_every_import_points_down_the_layers():
    assert violations(modules()) == []


def test_daemon_below_apps_and_adapters_never_import_each_other():
    mods = modules()
    for mod, path in mods.items():
        for line, target in imports(path):
            if layer_of(mod) == "adapters":
                assert layer_of(target) in ALLOWED["adapters"] | {"adapters"}, f"{path}:{line} {target}"
            elif layer_of(mod) != "daemon.apps":
                assert not target.startswith("adapters"), f"{path}:{line}: {mod} imports {target}"


def test_the_check_fails_on_an_import_against_the_layers(tmp_path):
    """The checks above can fail: a math module importing the service, and an adapter
    importing the engine, are reported; a module outside every layer is refused."""
    probe = tmp_path / "probe.py"
    probe.write_text("import numpy\n\ndef f():\n    from daemon.service.daemon import IntentService\n"
                     "    from daemon.core.engine import StreamEngine\n")
    assert violations({"daemon.core.probe": probe}) == [
        "probe.py:4: daemon.core imports daemon.service.daemon (daemon.service)"]
    assert violations({"adapters.sources.probe": probe}) == [
        "probe.py:4: adapters imports daemon.service.daemon (daemon.service)",
        "probe.py:5: adapters imports daemon.core.engine (daemon.core)"]
    assert violations({"daemon.apps.probe": probe}) == []
    with pytest.raises(AssertionError, match="in no layer"):
        layer_of("daemon.newthing.x")
