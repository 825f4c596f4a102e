"""The import graph of posenet_hybrid: no cycle between modules, no import from a lower layer.

Every module of the package is parsed (``ast``, nothing is imported) and every import it
makes of the package is an edge: relative and absolute, at module level and inside
functions. ``from pkg import name`` is an edge to ``pkg.name`` when that is a module, else
to ``pkg`` (its ``__init__``).

Layers, top to bottom (DESIGN.md "a module imports only from layers above it"; a module may
import from its own layer and from any layer above it, never from one below):

0. base utilities, importable by every module: the package root ``posenet_hybrid``
   (``__version__``), ``errors``, ``settings``, ``_npz``, ``_paths`` and ``_ext``
   (the loader of the compiled CPU kernels); they import only each other;
1. ``geometry``;  2. ``body``;  3. ``sensors``;  4. ``observations``;  5. ``tracking``;
6. ``data`` (sequences, synthetic scenes and their rendering, datasets);
7. ``posebits`` (below ``data``: its training images are rendered with ``data.render`` and
   ``data.rigs``, the renderer of the synthetic benchmark; ``tracking`` and ``posebits`` never
   import each other);
8. ``evaluation``;  9. ``demo``;  10. ``annotate``;  11. ``cli`` (the commands, the bottom).

``docs/conventions.md`` ("Package layers") says the same in words. Imports inside an
``if TYPE_CHECKING:`` block are never executed: they count for the layers, not for cycles.
A new top-level module or subpackage must be given a layer here.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = "posenet_hybrid"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE
BASE = ("errors", "settings", "_npz", "_paths", "_ext")
LAYERS = ("geometry", "body", "sensors", "observations", "tracking", "data", "posebits",
          "evaluation", "demo", "annotate", "cli")


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        parts = list(p.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _type_checking_imports(tree: ast.AST) -> set[int]:
    """ids of the import nodes inside ``if TYPE_CHECKING:`` blocks."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            t = node.test
            name = t.id if isinstance(t, ast.Name) else t.attr if isinstance(t, ast.Attribute) else None
            if name == "TYPE_CHECKING":
                out |= {id(n) for b in node.body for n in ast.walk(b)
                        if isinstance(n, (ast.Import, ast.ImportFrom))}
    return out


def _graph() -> dict[str, list[tuple[str, int, bool]]]:
    """module → [(imported module, line, only under TYPE_CHECKING)]."""
    mods = _modules()

    def known(name: str) -> str:
        while name not in mods:
            name = name.rsplit(".", 1)[0]
        return name

    graph: dict[str, list[tuple[str, int, bool]]] = {}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        typing_only = _type_checking_imports(tree)
        package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        edges = []
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    src = ".".join(base + ([node.module] if node.module else []))
                else:
                    src = node.module or ""
                targets = [f"{src}.{a.name}" if f"{src}.{a.name}" in mods else src for a in node.names]
            for t in targets:
                if t == PACKAGE or t.startswith(PACKAGE + "."):
                    t = known(t)
                    if t != mod:
                        edges.append((t, node.lineno, id(node) in typing_only))
        graph[mod] = edges
    return graph


def _layer(mod: str) -> tuple[int, str]:
    parts = mod.split(".")
    top = parts[1] if len(parts) > 1 else ""
    if top == "" or top in BASE:
        return 0, "base"
    assert top in LAYERS, (f"{PACKAGE}.{top} has no layer: add it to LAYERS in tests/test_imports.py "
                           "and to docs/conventions.md")
    return 1 + LAYERS.index(top), top


def _cycles(graph: dict[str, list[tuple[str, int, bool]]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), run-time edges only."""
    succ = {m: sorted({t for t, _, typing in e if not typing}) for m, e in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in succ[v]:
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

    for v in sorted(succ):
        if v not in index:
            visit(v)
    return out


def test_the_graph_sees_every_kind_of_import():
    g = _graph()
    assert len(g) > 50
    edges = {m: {t for t, _, _ in e} for m, e in g.items()}
    assert "posenet_hybrid.geometry.so3" in edges["posenet_hybrid.geometry.se3"]  # from . import so3
    assert "posenet_hybrid.errors" in edges["posenet_hybrid.geometry.so3"]        # from ..errors import
    assert "posenet_hybrid.geometry.quaternion" in edges["posenet_hybrid.geometry.so3"]  # in a function
    urdf = [(t, typing) for t, _, typing in g["posenet_hybrid.body.urdf"]]
    assert ("posenet_hybrid.body.skeleton", True) in urdf                        # TYPE_CHECKING only


def test_no_import_cycle():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles between modules:\n" + "\n".join(" ↔ ".join(c) for c in cycles)


def test_no_import_from_a_lower_layer():
    bad = []
    for mod, edges in _graph().items():
        rank, name = _layer(mod)
        for target, line, _ in edges:
            t_rank, t_name = _layer(target)
            if t_rank > rank or (rank == 0 and t_rank > 0):
                bad.append(f"{mod} (layer {name}) imports {target} (layer {t_name}) at line {line}")
    assert not bad, "imports from a lower layer:\n" + "\n".join(bad)
