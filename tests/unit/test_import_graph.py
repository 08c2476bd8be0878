"""The import structure of the project (``docs/architecture.md`` "Layers").

1. Every module of ``autopilot/``, ``sitl/``, ``gcs_tools/`` and ``benchmarks/`` imports alone, in
   a fresh interpreter state (no import held together by import order).
2. The module-level import graph, built with ``ast``, has no cycle among project modules. Imports
   inside functions are edges too; imports under ``if TYPE_CHECKING:`` are not. Importing
   ``a.b.c`` also runs ``a/__init__`` and ``a/b/__init__``: those are edges as well, except into
   the importing module's own packages (they are always initialised first).
3. The common layer imports nothing else of the project; the plant imports from ``autopilot``
   only the common layer, the launcher also the configuration composition point, and importing
   the launcher loads no flight-software module beyond the configuration sections.
"""

from __future__ import annotations

import ast
import functools
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("autopilot", "sitl", "gcs_tools", "benchmarks")

#: The common layer both sides import (``docs/architecture.md`` "Layers"): the wire protocol,
#: the data that crosses it, the shared math, the configuration machinery and the sections
#: both sides read, the launcher's port rules and the home geodesy.
COMMON = (
    "autopilot",  # the package's __init__ (it imports nothing)
    "autopilot.plant_link", "autopilot.plant_link.*",
    "autopilot.samples",
    "autopilot.frames",
    "autopilot.frames_kernels",
    "autopilot.jit",
    "autopilot.config_loader",
    "autopilot.vehicle_params",
    "autopilot.geodesy",
    "autopilot.ports",
)
#: The composition point: ``Config`` and ``load_config`` (both sides' sections in one file set).
COMPOSITION = ("autopilot.configuration", "autopilot.configuration.*")
#: Modules that declare configuration sections, or hold the pure checks a section's validation
#: uses, outside the common layer (they import only the common layer); the composition imports
#: them, so importing it loads them and nothing else of the flight software. (Package
#: ``__init__`` modules on the way are listed too; they import nothing.)
SECTIONS = ("autopilot.failsafe_config", "autopilot.navigation", "autopilot.navigation.config",
            "autopilot.mavlink", "autopilot.mavlink.signing_keys", "autopilot.mavlink.config",
            "autopilot.control", "autopilot.control.config", "sitl.plant_config")
#: The plant: it imports from autopilot only the common layer (the configuration it is given
#: is the composed one, a type only).
PLANT = (
    "sitl.plant", "sitl.plant_config", "sitl.dynamics", "sitl.kernels", "sitl.atmosphere",
    "sitl.sensors", "sitl.server", "sitl.pacing", "sitl.command_filter", "sitl.truth_log",
)
#: The launcher and the plant's entry points: they load the configuration, so they may import the
#: composition point too. (The in-process closed loops of sitl, evaluate / campaign* /
#: starved_loop, run the flight software on purpose and are in neither list.)
LAUNCHER = ("sitl", "sitl.__main__", "sitl.sim_vehicle", "sitl.fleet", "sitl.router", "sitl.certs",
            "sitl.process_group")
PLANT_AND_LAUNCHER = PLANT + LAUNCHER


def _within(name: str, patterns: tuple[str, ...]) -> bool:
    """``name`` is one of ``patterns`` (``pkg.*``: any module below ``pkg``)."""
    return name in patterns or any(p.endswith(".*") and name.startswith(p[:-1]) for p in patterns)


@functools.cache
def project_modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """Every Import / ImportFrom node, skipping the bodies of ``if TYPE_CHECKING:``."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                yield from _imports(child)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        yield from _imports(node)


def direct_imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Project module -> the project modules its import statements name (resolved to modules)."""
    return {m: set(ts) for m, ts in _direct_imports(tuple(sorted(modules.items()))).items()}


@functools.cache
def _direct_imports(items: tuple[tuple[str, Path], ...]) -> dict[str, frozenset[str]]:
    modules = dict(items)

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, frozenset[str]] = {}
    for mod, path in modules.items():
        is_pkg = path.name == "__init__.py"
        targets: set[str] = set()
        for node in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    src = ".".join(base + ([node.module] if node.module else []))
                else:
                    src = node.module or ""
                names = [f"{src}.{a.name}" if f"{src}.{a.name}" in modules else src for a in node.names]
            for name in names:
                if name.split(".")[0] in PACKAGES and (target := resolve(name)) and target != mod:
                    targets.add(target)
        graph[mod] = frozenset(targets)
    return graph


def load_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """:func:`direct_imports` plus the ``__init__`` of every package a target lies in (except the
    importing module's own packages, initialised before it anyway)."""
    graph = direct_imports(modules)
    for mod, targets in graph.items():
        own = {".".join(mod.split(".")[:i]) for i in range(1, mod.count(".") + 1)}
        if modules[mod].name == "__init__.py":
            own.add(mod)
        for target in list(targets):
            parts = target.split(".")
            for i in range(1, len(parts)):
                parent = ".".join(parts[:i])
                if parent in modules and parent not in own:
                    targets.add(parent)
        targets.discard(mod)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_no_import_cycle():
    cycle = find_cycle(load_graph(project_modules()))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_common_layer_imports_only_itself():
    graph = direct_imports(project_modules())
    bad = {m: sorted(t for t in ts if not _within(t, COMMON))
           for m, ts in graph.items() if _within(m, COMMON)}
    bad = {m: ts for m, ts in bad.items() if ts}
    assert not bad, f"the common layer imports other project modules: {bad}"


def test_sections_import_only_the_common_layer():
    graph = direct_imports(project_modules())
    bad = {m: sorted(t for t in ts if not _within(t, COMMON + SECTIONS))
           for m, ts in graph.items() if m in SECTIONS}
    bad = {m: ts for m, ts in bad.items() if ts}
    assert not bad, f"configuration sections import beyond the common layer: {bad}"


def test_plant_and_launcher_import_only_the_common_layer():
    modules = project_modules()
    graph = direct_imports(modules)
    assert set(PLANT_AND_LAUNCHER) <= set(modules)
    bad = {m: sorted(t for t in graph[m]
                     if t.startswith("autopilot") and not _within(t, COMMON + (() if m in PLANT else COMPOSITION)))
           for m in PLANT_AND_LAUNCHER}
    bad = {m: ts for m, ts in bad.items() if ts}
    assert not bad, f"plant / launcher modules import flight-software internals: {bad}"


_IMPORT_EACH = r"""
import importlib, json, sys, traceback
prefixes = tuple(sys.argv[1].split(","))
names = json.loads(sys.stdin.read())
baseline = set(sys.modules)
failures, loaded = {}, {}
for name in names:
    for mod in [m for m in sys.modules if m not in baseline and m.split(".")[0] in prefixes]:
        del sys.modules[mod]
    try:
        importlib.import_module(name)
    except BaseException:
        failures[name] = traceback.format_exc(limit=4)
    loaded[name] = sorted(m for m in sys.modules if m.split(".")[0] in prefixes)
print(json.dumps({"failures": failures, "loaded": loaded}))
"""


def _runs_on_import(path: Path) -> bool:
    """A ``__main__`` module without an ``if __name__ == "__main__":`` guard (a command line)."""
    if path.stem != "__main__":
        return False
    return not any(isinstance(n, ast.If) and isinstance(n.test, ast.Compare)
                   and isinstance(n.test.left, ast.Name) and n.test.left.id == "__name__"
                   for n in ast.parse(path.read_text()).body)


def test_every_module_imports_alone():
    names = sorted(m for m, path in project_modules().items() if not _runs_on_import(path))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        [sys.executable, "-c", _IMPORT_EACH, ",".join(PACKAGES)], input=json.dumps(names),
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not result["failures"], "modules that fail to import alone:\n" + "\n".join(
        f"{name}:\n{tb}" for name, tb in result["failures"].items())
    # the plant loads nothing of autopilot but the common layer; the launcher nothing of the
    # flight software beyond the configuration sections
    leaks = {name: [m for m in result["loaded"][name] if m.startswith("autopilot") and not _within(
                 m, COMMON if name in PLANT else COMMON + COMPOSITION + SECTIONS)]
             for name in PLANT_AND_LAUNCHER}
    leaks = {name: mods for name, mods in leaks.items() if mods}
    assert not leaks, f"importing the plant / launcher loads flight-software modules: {leaks}"
