"""Command-line code lives in posenet_hybrid/cli/ only: no library module imports argparse or the
CLI package (the library modules keep plain functions that the commands call)."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / "posenet_hybrid"


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every import in ``path`` (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    package = parts[:-1]  # the package of a module, or of an __init__.py the package itself
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out += [(node.lineno, mod)] + [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def library_modules():
    return [p for p in sorted(PKG.rglob("*.py")) if "cli" not in p.relative_to(PKG).parts]


def test_no_argparse_outside_cli():
    bad = [f"{p.relative_to(PKG.parent)}:{line}" for p in library_modules()
           for line, mod in imported_modules(p) if mod == "argparse" or mod.startswith("argparse.")]
    assert not bad, "argparse belongs in posenet_hybrid/cli/: " + ", ".join(bad)


def test_no_library_module_imports_the_cli():
    bad = [f"{p.relative_to(PKG.parent)}:{line} {mod}" for p in library_modules()
           for line, mod in imported_modules(p)
           if mod == "posenet_hybrid.cli" or mod.startswith("posenet_hybrid.cli.")]
    assert not bad, "the CLI imports the library, never the other way round: " + ", ".join(bad)


def test_the_walk_sees_imports():
    names = {m for _, m in imported_modules(PKG / "cli" / "common.py")}
    assert "argparse" in names and "posenet_hybrid.errors.ConfigError" in names
    assert "posenet_hybrid.settings.YAMLSettings" in names
