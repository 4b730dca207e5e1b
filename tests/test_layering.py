"""The import direction of the house (docs/architecture.md, "Layers"): every import of a
``daemon`` or ``adapters`` module, read from the source with ``ast`` (module level or inside a
function, absolute or relative, and the modules a table names for ``importlib``), must point
down or sideways within its layer; inside ``daemon/offline`` down its floors. No import circle
anywhere, and each layer uses only the third-party libraries its job needs.

    wire, config, datasets  <-  core (pure math)  <-  service  <-  offline  <-  apps
                 ^            \\<- bus <-----------/                            |
                 +------------- adapters (wire, bus, config, datasets only) <--+
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable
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


# daemon/offline's floors, lowest first: a module imports only modules of the floors below its own.
OFFLINE_FLOORS: tuple[frozenset[str], ...] = tuple(frozenset(f) for f in (
    {"labelling", "outcomes", "regions", "protocol", "inject"},  # labels, outcome metrics, channel sets
    {"windows", "recorder", "evaluation"},  # windows, labels and folds; recordings; the live path offline
    {"fitting", "search", "baselines", "bids"},  # the fits; the SVM grid; the study's baselines
    {"inputs", "candidates", "analyses"},  # the commands' data; pipeline selection; the report's analyses
    {"prior"},  # the cross-subject prior
    {"decision_search"},  # the decision levels on out-of-fold probabilities
    {"rest_search"},  # how the rest stage learns
    {"training"},  # train_subject, train_selected
))

# The third-party libraries (roots) each layer may use; the standard library always. The longest
# prefix of a module that has an entry rules it.
THIRD_PARTY: dict[str, set[str]] = {
    "daemon.wire": {"numpy", "pydantic"},
    "daemon.config": {"numpy", "pydantic", "yaml"},
    "daemon.progress": {"tqdm"},
    "daemon.datasets": {"numpy", "mne", "pyxdf"},
    "daemon.core": {"numpy", "scipy", "pydantic", "sklearn", "pyriemann", "numba"},  # math: no bus, no robot
    "daemon.bus": {"zenoh"},
    "daemon.service": {"numpy", "zenoh", "threadpoolctl"},  # live: no training libraries
    "daemon.monitor": {"numpy", "zenoh", "aiohttp"},
    "daemon.offline": {"numpy", "scipy", "sklearn", "pyriemann", "mne", "mne_bids", "threadpoolctl", "zenoh"},
    "adapters.sources": {"numpy", "scipy", "zenoh", "mne", "pylsl", "brainflow"},
    "adapters.robot": {"numpy", "scipy", "zenoh", "mujoco", "ruckig", "PIL", "imageio"},
    "daemon.apps": {"*"},
    "daemon": {"*"},  # daemon/__init__.py, __main__.py
    "adapters": set(),  # adapters/__init__.py
}


def _absolute(module: str, path: Path, node: ast.ImportFrom) -> str | None:
    """The absolute module a ``from`` import names (relative ones resolved against ``module``)."""
    if node.level == 0:
        return node.module
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    base = package.split(".")
    if node.level > 1:
        base = base[: -(node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _loads_by_name(tree: ast.Module) -> bool:
    """Whether the module loads modules by name (``importlib.import_module`` or ``__import__``)."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if (isinstance(f, ast.Attribute) and f.attr == "import_module") or (
                    isinstance(f, ast.Name) and f.id in ("import_module", "__import__")):
                return True
    return False


def all_imports(path: Path, module: str = "") -> list[tuple[int, str]]:
    """Every (line, module) that ``path`` imports: ``import``, ``from`` (relative ones resolved
    against ``module``; ``from pkg import sub`` names ``pkg.sub``) and, in a module that loads
    modules by name, each string constant that names a project module (``apps/cli.py``'s table)."""
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(module, path, node)
            if target is None:
                continue
            found.append((node.lineno, target))
            found += [(node.lineno, f"{target}.{a.name}") for a in node.names
                      if target.split(".")[0] in ("daemon", "adapters") and _is_module(f"{target}.{a.name}")]
    if _loads_by_name(tree):
        found += [(node.lineno, node.value) for node in ast.walk(tree)
                  if isinstance(node, ast.Constant) and isinstance(node.value, str)
                  and node.value.split(".")[0] in ("daemon", "adapters") and _is_module(node.value)]
    return found


def _is_module(name: str) -> bool:
    rel = Path(*name.split("."))
    return (ROOT / rel.with_suffix(".py")).is_file() or (ROOT / rel / "__init__.py").is_file()


def imports(path: Path, module: str = "") -> list[tuple[int, str]]:
    """The project modules among :func:`all_imports`."""
    return [(n, m) for n, m in all_imports(path, module) if m.split(".")[0] in ("daemon", "adapters")]


def floor_of(module: str) -> int | None:
    """The floor of a ``daemon.offline`` module (None: not in offline, or the package itself)."""
    parts = module.split(".")
    if parts[:2] != ["daemon", "offline"] or len(parts) < 3:
        return None
    for k, names in enumerate(OFFLINE_FLOORS):
        if parts[2] in names:
            return k
    raise AssertionError(f"{module}: on no floor of daemon/offline (give it one in OFFLINE_FLOORS)")


def floor_violations(mods: dict[str, Path]) -> list[str]:
    bad = []
    for mod, path in mods.items():
        own = floor_of(mod)
        if own is None:
            continue
        for line, target in imports(path, mod):
            other = floor_of(target)
            if other is not None and target != mod and other >= own:
                bad.append(f"{path.name}:{line}: {mod} (floor {own}) imports {target} (floor {other})")
    return bad


def third_party_violations(mods: dict[str, Path]) -> list[str]:
    bad = []
    for mod, path in mods.items():
        rule = max((p for p in THIRD_PARTY if mod == p or mod.startswith(p + ".")), key=len)
        allowed = THIRD_PARTY[rule]
        for line, target in all_imports(path, mod):
            root = target.split(".")[0]
            if root in ("daemon", "adapters", "__future__") or root in sys.stdlib_module_names:
                continue
            if "*" not in allowed and root not in allowed:
                bad.append(f"{path.name}:{line}: {mod} imports {root} (allowed in {rule}: {sorted(allowed)})")
    return bad


def cycles(graph: dict[str, Iterable[str]]) -> list[list[str]]:
    """The import circles of ``graph`` (module -> modules it imports): its strongly connected
    components of more than one module, and modules that import themselves (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    edges = {v: [w for w in ws if w in graph] for v, ws in graph.items()}

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges[v]:
                out.append(sorted(comp))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(graph) + 100))
    try:
        for v in graph:
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return out


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project modules it imports (the most specific module each import names)."""
    out = {}
    for mod, path in mods.items():
        targets = {m for _, m in imports(path, mod) if m in mods}
        # ``from pkg import sub`` names both pkg and pkg.sub: the edge goes to the submodule.
        out[mod] = {m for m in targets if not any(o.startswith(m + ".") for o in targets)} - {mod}
    return out


def violations(mods: dict[str, Path]) -> list[str]:
    bad = []
    for mod, path in mods.items():
        own = layer_of(mod)
        allowed = ALLOWED[own] | {own}
        for line, target in imports(path, mod):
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
        for line, target in imports(path, mod):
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


def test_offline_imports_point_down_its_floors():
    assert floor_violations(modules()) == []


def test_no_import_circle_anywhere():
    assert cycles(import_graph(modules())) == []


def test_each_layer_uses_only_its_third_party_libraries():
    assert third_party_violations(modules()) == []


def test_the_holes_are_closed(tmp_path):
    """Each of the checks can fail: a relative import, a module named in an importlib table, an
    offline module importing one of its floor or above, a circle, and zenoh in the math."""
    (tmp_path / "__init__.py").write_text("")
    rel = tmp_path / "rel.py"
    rel.write_text("from ..service import daemon\nfrom . import engine\n")
    assert violations({"daemon.core.rel": rel}) == [
        "rel.py:1: daemon.core imports daemon.service (daemon.service)",
        "rel.py:1: daemon.core imports daemon.service.daemon (daemon.service)"]
    table = tmp_path / "table.py"
    table.write_text('import importlib\nMODS = {"x": "daemon.service.daemon"}\n'
                     'def load(k):\n    return importlib.import_module(MODS[k])\n')
    assert violations({"daemon.core.table": table}) == [
        "table.py:2: daemon.core imports daemon.service.daemon (daemon.service)"]
    up = tmp_path / "up.py"
    up.write_text("from daemon.offline.training import train_subject\nfrom daemon.offline import search\n")
    assert floor_violations({"daemon.offline.windows": up}) == [
        "up.py:1: daemon.offline.windows (floor 1) imports daemon.offline.training (floor 7)",
        "up.py:2: daemon.offline.windows (floor 1) imports daemon.offline.search (floor 2)"]
    with pytest.raises(AssertionError, match="on no floor"):
        floor_of("daemon.offline.newthing")
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"a"}}) == [["a"]] and cycles({"a": {"b"}, "b": set()}) == []
    # A circle dodged by an import inside a function is still a circle: the graph has its edge.
    engine, dsp = tmp_path / "engine.py", tmp_path / "dsp.py"
    engine.write_text("from daemon.core import dsp\n")
    dsp.write_text("def f():\n    from daemon.core.engine import StreamEngine\n")
    graph = import_graph({"daemon.core.engine": engine, "daemon.core.dsp": dsp})
    assert graph == {"daemon.core.engine": {"daemon.core.dsp"}, "daemon.core.dsp": {"daemon.core.engine"}}
    assert cycles(graph) == [["daemon.core.dsp", "daemon.core.engine"]]
    z = tmp_path / "z.py"
    z.write_text("import numpy\nimport zenoh\nfrom collections import deque\n")
    assert third_party_violations({"daemon.core.z": z}) == [
        "z.py:2: daemon.core.z imports zenoh (allowed in daemon.core: "
        "['numba', 'numpy', 'pydantic', 'pyriemann', 'scipy', 'sklearn'])"]
    assert third_party_violations({"daemon.bus.z": z}) == ["z.py:1: daemon.bus.z imports numpy (allowed in daemon.bus: ['zenoh'])"]
