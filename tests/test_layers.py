"""The package's import layers: every import of one of our modules (at top level or inside a
function) points to the same layer or a lower one, no import cycle exists, and a module imports
one of ours inside a function only where it must (`LAZY`); these read the sources and import nothing.
And importing any of them starts no JAX backend: a spawned native worker imports its parent's main
module, and a backend started there would claim most of a GPU's memory per worker."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# Lowest first (docs/architecture.md, "Layers"). Every module of cpgjax/ and analysis/ is in one. The
# package itself is core: its public API is imported by name on first use (cpgjax/__init__.py).
LAYERS = {
    "core": [
        "cpgjax",
        "cpgjax.checks",
        "cpgjax.oscillator",
        "cpgjax.mapper",
        "cpgjax.feedback",
        "cpgjax.reward",
        "cpgjax.ngnet",
        "cpgjax.learner",
        "cpgjax.kinematics",
        "cpgjax.startup",
        "cpgjax.paths",
        "cpgjax.native.kernel",
    ],
    "env": ["cpgjax.mjx_step", "cpgjax.robot", "cpgjax.proxy", "cpgjax.trial"],
    "run directory and policy file": ["cpgjax.rundir", "cpgjax.checkpoint", "cpgjax.policy"],
    "config": ["cpgjax.sweep"],
    "engines": [
        "cpgjax.native",
        "cpgjax.native.params",
        "cpgjax.native.lane",
        "cpgjax.native.team",
        "cpgjax.native.worker",
        "cpgjax.numpy_controller",
        "cpgjax.native.perturb",
        "cpgjax.batch",
        "cpgjax.export",
        "cpgjax.native.engine",
        "cpgjax.footprint",
        "cpgjax.backend",
        "cpgjax.evaluate",
    ],
    "analysis": [
        "analysis",
        "analysis.rundata",
        "analysis.figures",
        "analysis.progress",
        "analysis.table1",
        "analysis.table2",
        "analysis.online",
        "analysis.compare",
        "analysis.evaluations",
        "analysis.report",
        "analysis.heading",
        "analysis.ablation",
    ],
    "commands": [
        "cpgjax.cli",
        "cpgjax.demo",
        "cpgjax.render",
        "cpgjax.commands",
        "cpgjax.commands.sweep",
        "cpgjax.commands.export",
        "cpgjax.commands.evaluate",
    ],
}
# module -> why it imports our modules inside functions
LAZY = {"cpgjax.render": "mujoco fixes its GL backend at its first import: the choice comes first"}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in ("cpgjax", "analysis"):
        for f in (ROOT / pkg).rglob("*.py"):
            name = ".".join(f.relative_to(ROOT).with_suffix("").parts)
            mods[name.removesuffix(".__init__")] = f
    return mods


def _targets(mods: dict, here: str, node) -> set[str]:
    """Our modules an Import/ImportFrom node of module `here` imports: for `from M import x`, the
    submodule M.x where x is one, else M itself."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            parts = here.split(".")
            keep = len(parts) - node.level + (mods[here].name == "__init__.py")
            base = ".".join(parts[:keep] + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    hits = set()
    for n in names:
        while n and n not in mods:
            n = n.rpartition(".")[0]
        if n and n != here:
            hits.add(n)
    return hits


def import_graph() -> tuple[dict[str, set[str]], dict[str, list[str]]]:
    """({module: our modules it imports}, {module: our modules it imports inside functions})."""
    mods = _modules()
    edges, lazy = {}, {}
    for name, f in mods.items():
        tree = ast.parse(f.read_text())
        edges[name] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                edges[name] |= _targets(mods, name, node)
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)) and _targets(mods, name, node):
                        lazy.setdefault(name, []).append(f"{fn.name}:{node.lineno}")
    return edges, lazy


def _layer_of() -> dict[str, int]:
    return {m: i for i, mods in enumerate(LAYERS.values()) for m in mods}


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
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
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_layer():
    layer = _layer_of()
    assert sorted(set(_modules()) - set(layer)) == []
    assert sorted(set(layer) - set(_modules())) == []


def test_imports_point_down():
    edges, _ = import_graph()
    layer, names = _layer_of(), list(LAYERS)
    upward = [
        f"{a} ({names[layer[a]]}) imports {b} ({names[layer[b]]})"
        for a, bs in sorted(edges.items())
        for b in sorted(bs)
        if layer[b] > layer[a]
    ]
    assert upward == []


def test_no_import_cycle():
    edges, _ = import_graph()
    assert _cycles(edges) == []


def test_imports_inside_functions_only_where_needed():
    _, lazy = import_graph()
    assert sorted(set(lazy) - set(LAZY)) == [], {m: lazy[m] for m in set(lazy) - set(LAZY)}


@pytest.mark.full
def test_importing_the_package_starts_no_jax_backend():
    mods = [m for layer in LAYERS.values() for m in layer if m not in LAZY]
    env = {**os.environ, "JAX_PLATFORMS": "none_such"}  # a backend started at import would raise
    code = "import importlib, sys\nfor m in sys.argv[1:]: importlib.import_module(m)"
    r = subprocess.run([sys.executable, "-c", code, *mods], cwd=ROOT, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
