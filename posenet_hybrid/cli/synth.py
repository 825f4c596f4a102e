"""``posenet-hybrid synth``: the BENCHMARK.md indoor/outdoor suites from mocap files
(:func:`posenet_hybrid.data.synth.synthesize`)."""

from __future__ import annotations

from pathlib import Path

from .common import add_common

NAME = "synth"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    """``synth --suite indoor|outdoor --mocap FILE... --out DIR [--fps 40] [--frames N] [--seed S]
    [--images]``."""
    from ..data.synth import SUITES

    p = subparsers.add_parser(
        NAME, help="generate synthetic multi-view + IMU benchmark sequences from mocap",
        description="Render the BENCHMARK.md indoor or outdoor suite from mocap files: one "
                    "sequence directory per file.")
    p.add_argument("--suite", choices=SUITES, required=True, help="benchmark suite")
    p.add_argument("--mocap", nargs="+", type=Path, required=True, metavar="FILE",
                   help=".bvh, .amc, CMU expmap .txt or DeepMimic humanoid3d_*.txt files")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--fps", type=float, default=40.0, help="frame rate (default 40)")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="frames per sequence (default: the whole motion)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="base seed (default 0)")
    p.add_argument("--images", action="store_true", help="also write colour PNG frames")
    p.add_argument("--version", type=int, choices=(1, 2), default=1,
                   help="benchmark version: 1 gives the tracker the subject's body and the true first "
                        "pose; 2 the template body and an approximate start pose (BENCHMARK.md)")
    add_common(p)
    return p


def run(args) -> int:
    from ..data.synth import synthesize

    dirs = synthesize(args.mocap, args.suite, args.out, fps=args.fps, frames=args.frames,
                      seed=args.seed, images=args.images, version=args.version)
    for d in dirs:
        print(d)
    return 0
