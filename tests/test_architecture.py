"""The folders are the layers: each imports only the layers below it, and nothing imports in a cycle.

The rule (docs/architecture.md): ``scenario`` and ``engine`` import nothing of enrs outside
themselves (the engine is generic: it knows no thesis model); ``models`` import ``scenario``;
``study`` imports ``scenario``, ``models`` and ``engine``; ``report`` imports ``study`` and below;
``cli`` anything; every layer may read the root ``enrs`` (its version, no imports). Every import
counts, at module level or inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "enrs"

#: layer -> the layers it may import (itself included).
ALLOWED = {
    "": set(),  # enrs/__init__.py
    "scenario": {"scenario"},
    "engine": {"engine"},
    "models": {"models", "scenario"},
    "study": {"study", "models", "scenario", "engine"},
    "report": {"report", "study", "models", "scenario", "engine"},
    "cli": {"cli", "report", "study", "models", "scenario", "engine"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """Every enrs module that ``path`` imports (``from pkg import sub`` counts as ``pkg.sub``)."""
    out: set[str] = set()
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "enrs"}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import (use absolute enrs.* imports)"
            if node.module is None or node.module.split(".")[0] != "enrs":
                continue
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if sub in modules else node.module)
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(p, modules) for m, p in modules.items()}


def test_every_module_is_in_a_layer():
    layers = {_layer(m) for m in _modules()}
    assert layers <= set(ALLOWED), f"modules outside the layers: {sorted(layers - set(ALLOWED))}"
    assert not [p for p in PKG.glob("*.py") if p.stem not in ("__init__", "cli")], \
        "only __init__ and cli live at the top of enrs/"


def test_no_import_from_a_higher_layer():
    bad = []
    for mod, deps in _graph().items():
        for dep in deps:
            if dep != "enrs" and _layer(dep) not in ALLOWED[_layer(mod)]:  # the root holds only __version__
                bad.append(f"{mod} imports {dep}")
    assert not bad, "layer rule broken:\n" + "\n".join(sorted(bad))


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    state: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                found.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    return found


def test_no_import_cycles():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_checks_can_fail():
    """The cycle finder and the layer rule catch what they claim to catch."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert "models" not in ALLOWED["engine"] and "study" not in ALLOWED["models"]
    modules = _modules()
    src = PKG.parent / "tests" / "_arch_probe.py"
    try:
        src.write_text("from enrs.study import config\nfrom enrs.engine import run_monte_carlo\n"
                       "def f():\n    import enrs.scenario.earth\n")
        assert _imports(src, modules) == {"enrs.study.config", "enrs.engine", "enrs.scenario.earth"}
    finally:
        src.unlink()


@pytest.mark.parametrize("layer", ["scenario", "engine"])
def test_bottom_layers_stand_alone(layer):
    """A bottom layer imports without loading any other layer (checked in a fresh interpreter)."""
    import subprocess
    import sys

    code = (f"import sys, importlib, pkgutil, enrs.{layer} as L\n"
            "for m in pkgutil.iter_modules(L.__path__):\n"
            f"    importlib.import_module('enrs.{layer}.' + m.name)\n"
            "loaded = {k.split('.')[1] for k in sys.modules if k.startswith('enrs.')}\n"
            f"other = sorted(loaded - {{'{layer}'}})\n"
            "print(','.join(other))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"enrs.{layer} loaded {out.stdout.strip()}"
