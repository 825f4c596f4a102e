"""``posenet-hybrid demo``: the built-in demo on procedural motion (:func:`posenet_hybrid.demo.run_demo`).

``--config FILE`` and ``--set key=value`` change :class:`~posenet_hybrid.demo.DemoSettings`
(``seconds``, ``motions``); ``--device`` moves the kinematics checks.
"""

from __future__ import annotations

from pathlib import Path

from .common import add_common, add_set

NAME = "demo"
CPU_ONLY = False  # the kinematics run on --device
OWN_CONFIG = True  # --config is the DemoSettings YAML


def register(subparsers):
    p = subparsers.add_parser(NAME, help="run the demo on built-in procedural motion")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output directory")
    p.add_argument("--quick", action="store_true", help="a shorter version (about a minute)")
    add_set(p, "the demo settings (seconds, motions)")
    add_common(p, config_help="YAML file with demo settings (seconds, motions; optionally under "
                              "demo:), overriding the defaults")
    return p


def run(args) -> int:
    from ..demo import DemoSettings, demo_command, run_demo
    from ..settings import resolve

    settings = resolve(DemoSettings, args.config, args.set)
    command = demo_command(args.out, args.quick, args.device, args.config, args.set)
    report = run_demo(out=args.out, quick=args.quick, device=args.device, config=settings,
                      command=command)
    print(f"report: {report}")
    return 0
