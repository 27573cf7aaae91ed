"""The import graph of the project's own modules, read from their source (every import
statement, inside functions too): no circles, and the vehicle side (plant/, mavlink/) never
imports the controller (controller/): the contract they share comes from the vehicle's
description (mapless/vehicle.py)."""
import ast
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _packages() -> dict[str, str]:
    """{source folder: package name} as pyproject.toml's wheel.packages maps them."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return {src: pkg.replace("/", ".") for pkg, src in cfg["tool"]["scikit-build"]["wheel"]["packages"].items()}


def _modules() -> dict[str, Path]:
    """{module name: file} of every .py file of the wheel's packages."""
    packages = _packages()
    mods = {}
    for src, pkg in packages.items():
        for f in sorted((ROOT / src).rglob("*.py")):
            parts = [p for p in f.relative_to(ROOT / src).with_suffix("").parts if p != "__init__"]
            if "__pycache__" in parts or (parts and parts[0] in packages and src == "mapless"):
                continue
            mods[".".join([pkg, *parts])] = f
    return mods


def import_graph() -> dict[str, set[str]]:
    """{module: the project's modules it imports}."""
    mods = _modules()
    graph = {}
    for name, path in mods.items():
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        out = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    out.add(t)
        graph[name] = out
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_the_graph_sees_the_project():
    graph = import_graph()
    assert {"mapless.cli", "mapless.controller.runtime", "mapless.training.env", "mapless.mavlink.plant_server",
            "mapless.plant.batch"} <= set(graph)
    # imports inside functions count: the controller loads the route planner only when it flies one
    assert "mapless.controller.autonomy" in graph["mapless.controller.runtime"]
    assert "mapless.controller.routing" in graph["mapless.controller.autonomy"]


def test_cycles_are_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles():
    assert cycles(import_graph()) == []


@pytest.mark.parametrize("side", ["mapless.plant", "mapless.mavlink"])
def test_the_vehicle_side_does_not_import_the_controller(side):
    arrows = [f"{m} -> {t}" for m, ts in import_graph().items() if m.startswith(side + ".")
              for t in sorted(ts) if re.match(r"mapless\.controller(\.|$)", t)]
    assert arrows == []
