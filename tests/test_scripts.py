"""scripts/ are thin wrappers over the package: no ``sys.path`` manipulation, no script imports
another script (shared code lives in ``posenet_hybrid``), and each runs as ``python scripts/x.py``
from the repository root."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "scripts").glob("*.py"))


def test_no_sys_path_in_scripts():
    bad = [f"{p.name}:{i}" for p in SCRIPTS for i, line in enumerate(p.read_text().splitlines(), 1)
           if "sys.path" in line]
    assert not bad, "scripts/ import the package, never each other through sys.path: " + ", ".join(bad)


def test_no_script_imports_another():
    local = {p.stem for p in SCRIPTS}
    bad = []
    for p in SCRIPTS:
        for node in ast.walk(ast.parse(p.read_text(), filename=str(p))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            bad += [f"{p.name}:{node.lineno} {n}" for n in names if n.split(".")[0] in local]
    assert not bad, "shared code belongs in posenet_hybrid/ (e.g. evaluation.benchmarks): " + ", ".join(bad)


def test_every_script_starts_from_the_repo_root():
    """``--help`` of every script in one interpreter, each run as ``python scripts/x.py`` runs it
    (``sys.argv[0]`` the script, its folder first on ``sys.path``)."""
    code = (
        "import runpy, sys\n"
        "for path in sys.argv[1:]:\n"
        "    sys.argv = [path, '--help']\n"
        "    sys.path.insert(0, path.rsplit('/', 1)[0])\n"
        "    try:\n"
        "        runpy.run_path(path, run_name='__main__')\n"
        "    except SystemExit as e:\n"
        "        assert e.code in (0, None), (path, e.code)\n"
        "    else:\n"
        "        raise AssertionError(path + ': --help did not exit')\n"
        "    sys.path.pop(0)\n"
        "    print('ok', path)\n")
    rel = [str(p.relative_to(ROOT)) for p in SCRIPTS]
    out = subprocess.run([sys.executable, "-c", code, *rel], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.count("ok ") == len(rel)
