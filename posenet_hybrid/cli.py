"""The ``posenet-hybrid`` command.

Subcommands:
    demo    run the built-in demo on procedural motion (no external data needed)
    synth   generate indoor/outdoor synthetic multi-view + IMU sequences from mocap files
    bench   run every ``scripts/bench_*.py`` and rewrite ``BENCHMARKS.md``

Run ``posenet-hybrid <command> --help`` for the options of each.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    p.add_argument("--config", type=Path, default=None, help="YAML configuration file")


def _cmd_demo(args) -> int:
    from .demo import run_demo

    report = run_demo(out=args.out, quick=args.quick, device=args.device, config=args.config)
    print(f"report: {report}")
    return 0


def _cmd_bench(args) -> int:
    import subprocess

    root = Path(__file__).resolve().parent.parent
    scripts = sorted((root / "scripts").glob("bench_*.py"))
    if not scripts:
        print("no scripts/bench_*.py found (bench needs a source checkout)", file=sys.stderr)
        return 2
    out = root / "BENCHMARKS.md"
    rc = 0
    for s in scripts:
        cmd = [sys.executable, str(s), "--write", str(out)] + (["--quick"] if args.quick else [])
        print("$", " ".join(cmd), flush=True)
        rc = max(rc, subprocess.call(cmd, cwd=root))
    return rc


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="posenet-hybrid", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="run the demo on built-in procedural motion")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output directory")
    p.add_argument("--quick", action="store_true", help="a shorter version (about a minute)")
    _add_common(p)
    p.set_defaults(func=_cmd_demo)
    from .data.synth import register_cli as register_synth

    register_synth(sub)
    p = sub.add_parser("bench", help="run scripts/bench_*.py and rewrite BENCHMARKS.md")
    p.add_argument("--quick", action="store_true", help="fewer sizes")
    _add_common(p)
    p.set_defaults(func=_cmd_bench)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .errors import PosenetError

    try:
        return args.func(args)
    except PosenetError as e:
        print(f"posenet-hybrid: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
