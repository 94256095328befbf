"""The package's import structure, checked from the source: floors only import downwards, there is no import
cycle between modules, and no module imports another module's private names.

The floors (docs/design.md, "Floors"): a module may import its own package and the packages on lower floors,
at module level or inside a function alike.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "hyperpolicy"

FLOORS = {
    # 0: the ground floor, shared vocabulary and helpers
    "utils": 0, "keys": 0, "runtime": 0, "__init__": 0, "__main__": 9,
    # 1: robots and network blocks
    "morphology": 1, "nn": 1,
    # 2: simulation
    "envs": 2,
    # 3: datasets and policies
    "data": 3, "policies": 3,
    # 4: what every trained artefact shares
    "runs": 4,
    # 5-6: trainers (distillation reads PPO teachers; the VLA policies sit beside it)
    "rl": 5, "distill": 6, "vla": 6,
    # 7-9: reports and the command line
    "analysis": 7, "bench": 8, "cli": 9,
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(path: Path) -> list[tuple[str, list[str], int]]:
    """(imported module, imported names, line) for every hyperpolicy import in ``path``."""
    tree = ast.parse(path.read_text())
    me = _module_name(path)
    pkg = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out = []
    skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and _is_type_checking(node.test)
            for child in node.body for n in ast.walk(child)}  # typing-only imports run nothing
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names if a.name.startswith("hyperpolicy")]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([mod] if mod else []))
            if mod.startswith("hyperpolicy"):
                out.append((mod, [a.name for a in node.names], node.lineno))
    return out


MODULES = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _floor(module: str) -> int:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    if top not in FLOORS:
        raise AssertionError(f"{module}: package '{top}' has no floor; add it to FLOORS and docs/design.md")
    return FLOORS[top]


def _resolve(mod: str, names: list[str]) -> list[str]:
    """The hyperpolicy modules an import statement loads (``from pkg import submodule`` included)."""
    found = [mod] if mod in MODULES else []
    found += [f"{mod}.{n}" for n in names if f"{mod}.{n}" in MODULES]
    return found


def test_every_package_has_a_floor():
    for m in MODULES:
        _floor(m)


def test_imports_point_down():
    bad = []
    for me, path in MODULES.items():
        for mod, names, line in _imports(path):
            for target in _resolve(mod, names):
                if _floor(target) > _floor(me):
                    bad.append(f"{path.relative_to(SRC.parent)}:{line} ({me}, floor {_floor(me)}) imports "
                               f"{target} (floor {_floor(target)})")
    assert not bad, "imports that run up a floor:\n" + "\n".join(bad)


def test_no_private_cross_module_imports():
    bad = []
    for me, path in MODULES.items():
        for mod, names, line in _imports(path):
            if mod == me:
                continue
            for n in names:
                if n.startswith("_") and f"{mod}.{n}" not in MODULES:
                    bad.append(f"{path.relative_to(SRC.parent)}:{line} imports private {mod}.{n}")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for me, path in MODULES.items():
        for mod, names, _ in _imports(path):
            for target in _resolve(mod, names):
                if target != me and not me.startswith(target + "."):  # a package's own __init__ is no cycle
                    graph[me].add(target)
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for t in sorted(graph[n]):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    # a package __init__ that re-exports its own submodules is not a cycle
    real = [c for c in cycles if not all(x == c[0] or x.startswith(c[0] + ".") or c[0].startswith(x + ".")
                                         for x in c)]
    assert not real, "import cycles:\n" + "\n".join(" -> ".join(c) for c in real)


@pytest.mark.parametrize("module", ["hyperpolicy.runtime"])
def test_runtime_imports_only_the_ground_floor(module):
    for mod, names, line in _imports(MODULES[module]):
        for target in _resolve(mod, names):
            assert _floor(target) == 0, f"{module}:{line} imports {target}"
