"""drivers/ has no import cycle: every module imports alone in a fresh interpreter, and the
static import graph (module-level and function-level imports alike) is acyclic.

Also: no drivers module imports a private (``_``-prefixed) name of another, and drivers never
import rigd (the layering rule of docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DRIVERS = ROOT / "drivers"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(DRIVERS.rglob("*.py"))}


def _imports(path: Path) -> list[tuple[str, list[str], int]]:
    """(module, imported names, line) for every import statement anywhere in the file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.module, [a.name for a in node.names], node.lineno))
    return out


def import_graph() -> dict[str, set[str]]:
    """Edges between drivers modules. ``from pkg import sub`` points at the submodule. The implicit
    import of a parent package (``drivers.x`` before ``drivers.x.y``) is not an edge: it is how
    Python loads packages, not a dependency of the module."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, path in MODULES.items():
        for target, names, _ in _imports(path):
            if target not in MODULES:
                continue
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in MODULES]
            graph[mod].update(subs or [target])
            if subs and len(subs) < len(names):  # names taken from the package itself, too
                graph[mod].add(target)
        graph[mod].discard(mod)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    colour = dict.fromkeys(graph, 0)  # 0 new, 1 on the stack, 2 done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        colour[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if colour[m] == 1:
                return stack[stack.index(m):] + [m]
            if colour[m] == 0 and (c := visit(m)):
                return c
        stack.pop()
        colour[n] = 2
        return None

    for n in sorted(graph):
        if colour[n] == 0 and (c := visit(n)):
            return c
    return None


def test_cycle_finder_finds_a_cycle():
    # The checker itself can fail: a made-up graph with a loop is reported, path and all.
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_graph_sees_function_level_imports():
    g = import_graph()
    # record.py imports the fake inside record_fake(): a lazy import is still an edge.
    assert "drivers.o3d201.fake" in g["drivers.o3d201.record"]
    assert "drivers.o3d201.fixture" in g["drivers.o3d201.fake"]


def test_drivers_import_graph_has_no_cycle():
    assert find_cycle(import_graph()) is None


def test_no_private_names_across_modules_and_no_rigd():
    bad = []
    for mod, path in MODULES.items():
        for target, names, line in _imports(path):
            if target == "rigd" or target.startswith("rigd."):
                bad.append(f"{mod}:{line} imports {target}")
            if target.startswith("drivers"):
                bad += [f"{mod}:{line} imports private {target}.{n}" for n in names if n.startswith("_")]
    assert bad == []


def test_every_drivers_module_imports_alone():
    # One fresh interpreter per module, a few at a time (each pays its own numpy/cv2 import).
    procs, failed = [], []
    names = sorted(m for m in MODULES if m != "drivers")
    assert len(names) > 30
    for i in range(0, len(names), 4):
        batch = [(m, subprocess.Popen([sys.executable, "-c", f"import {m}"], cwd=ROOT, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True)) for m in names[i:i + 4]]
        for m, p in batch:
            _, err = p.communicate(timeout=60)
            procs.append(m)
            if p.returncode != 0:
                failed.append(f"{m}: {err.strip().splitlines()[-1] if err.strip() else p.returncode}")
    assert failed == []
    assert len(procs) == len(names)


def test_recorders_and_replays_touch_no_private_attribute_of_another_object():
    # `fake._ok(...)`, `fake._scheduled = ...`: what the trigger replay did before it had ReplayHost.
    bad = []
    for mod, path in MODULES.items():
        if mod.rsplit(".", 1)[-1] not in ("record", "replay", "fixture"):
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                owner = node.value.id if isinstance(node.value, ast.Name) else None
                if owner not in ("self", "cls"):
                    bad.append(f"{mod}:{node.lineno} .{node.attr}")
    assert bad == []
