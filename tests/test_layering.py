"""The import layering of docs/architecture.md, read from the sources (every import, the lazy ones
inside functions included):

    apps, harness -> ground_station -> hil -> sim -> controller -> plant

A package imports only from itself and from the layers below it; plant, controller and sim know
no MAVLink (neither pymavlink nor hil); no two modules import each other, directly or round a
longer cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYER = {"plant": 0, "controller": 1, "sim": 2, "hil": 3, "ground_station": 4, "apps": 5,
         "harness": 5}
NO_MAVLINK = ("plant", "controller", "sim")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in LAYER:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            mods[name] = path
    return mods


MODULES = _modules()


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module or module.name) of every absolute import in the file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{path}:{node.lineno}: relative import (write it absolute)")
    return out


def _upward(modules: dict[str, Path]) -> list[str]:
    wrong = []
    for name, path in modules.items():
        pkg = name.split(".")[0]
        for line, imp in _imports(path):
            top = imp.split(".")[0]
            if top in LAYER and top != pkg and LAYER[top] >= LAYER[pkg]:
                wrong.append(f"{_rel(path)}:{line}: {pkg} imports {imp}")
            if top in ("bench", "tests"):
                wrong.append(f"{_rel(path)}:{line}: imports {imp}")
    return wrong


def test_every_package_imports_only_itself_and_the_layers_below():
    wrong = _upward(MODULES)
    assert not wrong, "imports against the layering:\n" + "\n".join(wrong)


def test_plant_controller_and_sim_know_no_mavlink():
    wrong = [f"{path.relative_to(ROOT)}:{line}: {imp}"
             for name, path in MODULES.items() if name.split(".")[0] in NO_MAVLINK
             for line, imp in _imports(path)
             if imp.split(".")[0] in ("pymavlink", "hil", "mavsdk", "serial")]
    assert not wrong, "MAVLink below hil:\n" + "\n".join(wrong)


def test_no_import_cycles():
    graph = {}
    for name, path in MODULES.items():
        deps = set()
        for _, imp in _imports(path):
            if imp in MODULES and imp != name:
                deps.add(imp)
        graph[name] = deps
    # Tarjan's strongly connected components, iteratively
    index, low, on_stack, stack, cycles, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_check_sees_a_lazy_upward_import(tmp_path):
    """The graph is really read: an upward import inside a function, planted in a module of
    plant/ (a copy under tmp_path), is reported with its line."""
    bad = ROOT / "plant" / "_planted_for_the_test.py"
    copy = tmp_path / "bad.py"
    copy.write_text("import math\n\n\ndef f():\n    from hil.wire import mavlink2\n")
    found = _upward({"plant._planted_for_the_test": copy})
    assert found and all(":5: plant imports hil.wire" in f for f in found), found
    assert not bad.exists()


@pytest.mark.parametrize("name", ["ACCEPTED", "TEMPORARILY_REJECTED", "DENIED",
                                  "LANDED_STATE_ON_GROUND", "LANDED_STATE_IN_AIR",
                                  "LANDED_STATE_TAKEOFF", "LANDED_STATE_LANDING"])
def test_the_flight_modes_numbers_are_mavlinks(name):
    from controller import modes
    from hil.wire import mavlink2

    mav = ("MAV_RESULT_" + name) if not name.startswith("LANDED") else ("MAV_" + name)
    assert getattr(modes, name) == getattr(mavlink2, mav)
