"""``posenet-hybrid bench``: run every ``scripts/bench_*.py`` of the source checkout and rewrite
``BENCHMARKS.md``."""

from __future__ import annotations

import sys
from pathlib import Path

from .common import add_common

NAME = "bench"
CPU_ONLY = True
OWN_CONFIG = False
#: the source checkout (``scripts/``, ``BENCHMARKS.md``)
ROOT = Path(__file__).resolve().parents[2]


def register(subparsers):
    p = subparsers.add_parser(NAME, help="run scripts/bench_*.py and rewrite BENCHMARKS.md")
    p.add_argument("--quick", action="store_true",
                   help="fewer sizes, for the scripts that have a --quick mode (the others run as they are)")
    add_common(p)
    return p


def has_quick_mode(script: Path) -> bool:
    """Whether a benchmark script defines a ``--quick`` option."""
    return '"--quick"' in script.read_text(encoding="utf-8")


def bench_commands(root: Path, quick: bool) -> list[list[str]]:
    """One command line per ``root/scripts/bench_*.py`` (sorted), each writing ``BENCHMARKS.md``;
    ``quick`` adds ``--quick`` to the scripts that have it."""
    out = root / "BENCHMARKS.md"
    return [[sys.executable, str(s), "--write", str(out)]
            + (["--quick"] if quick and has_quick_mode(s) else [])
            for s in sorted((root / "scripts").glob("bench_*.py"))]


def run(args) -> int:
    import subprocess

    cmds = bench_commands(ROOT, args.quick)
    if not cmds:
        print("no scripts/bench_*.py found (bench needs a source checkout)", file=sys.stderr)
        return 2
    rc = 0
    for cmd in cmds:
        print("$", " ".join(cmd), flush=True)
        rc = max(rc, subprocess.call(cmd, cwd=ROOT))
    return rc
