"""Speed of the IK sampling tracker (P) and the global video-only tracker (G): frames/s, where time goes.

    python scripts/bench_sampling_tracker.py [--frames 20] [--threads 1] [--image-size 640 480]
                                             [--write BENCHMARKS.md]

Outdoor suite of ../shared/BENCHMARK.md (4 cameras, 320×240 or ``--image-size``) on a built-in
procedural walk,
``configs/ikst.yaml`` (200 particles × 15 layers: 3,000 cost evaluations per frame). The time
per frame is split into IK manifold sampling (``ManifoldMap.sample_manifold``: vMF noise +
Paden-Kahan g⁻¹), the silhouette cost (``SilhouetteCost.forward``), the per-frame maps of the
cost (``set_masks``: distance transform, occupancy cells) and the rest (annealing weights,
resampling, diffusion, prediction). The issue's goal is ≥ 10 frames/s.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import torch

from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.evaluation.benchmarks import command_line, update_benchmarks_section
from posenet_hybrid.evaluation.runner import run_experiment
from posenet_hybrid.observations.likelihoods import SilhouetteCost
from posenet_hybrid.settings import resolve
from posenet_hybrid.tracking.manifold import ManifoldMap
from posenet_hybrid.tracking.sampling import IKSTConfig

TITLE = "IK sampling tracker speed"
TIMED = {"IK sampling": (ManifoldMap, "sample_manifold"), "silhouette cost": (SilhouetteCost, "forward"),
         "cost maps": (SilhouetteCost, "set_masks")}


def timed(spent: dict):
    """Wrap the methods of :data:`TIMED` so that their wall time adds up in ``spent``."""
    for name, (cls, attr) in TIMED.items():
        orig = getattr(cls, attr)

        @functools.wraps(orig)
        def wrapper(*a, _orig=orig, _name=name, **k):
            t0 = time.perf_counter()
            try:
                return _orig(*a, **k)
            finally:
                spent[_name] += time.perf_counter() - t0

        setattr(cls, attr, wrapper)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="8 frames")
    ap.add_argument("--image-size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"),
                    help="camera image size (the benchmark's is 320 240)")
    ap.add_argument("--write", metavar="PATH")
    args = ap.parse_args(argv)
    W, H = args.image_size
    if args.quick:
        args.frames = 8
    torch.set_num_threads(args.threads)
    command = command_line("bench_sampling_tracker.py", argv if argv is not None else sys.argv[1:])
    root = Path(__file__).resolve().parent.parent
    seq = make_sequence(procedural_motion("walking", args.frames / 40 + 0.3), "outdoor", seed=0,
                        image_size=(W, H))
    spent = dict.fromkeys(TIMED, 0.0)
    timed(spent)
    rows = []
    config = root / "configs/ikst.yaml"
    cfg = resolve(IKSTConfig, config)
    for name in ("ikst", "video-global"):
        run_experiment([seq], [name], configs={name: config}, frames=3, progress=False)  # warm-up
        for k in spent:
            spent[k] = 0.0
        res = run_experiment([seq], [name], configs={name: config}, frames=args.frames + 1,
                             progress=False).runs[0].result
        per = float(res.seconds[1:].sum()) / args.frames          # seconds per frame
        parts = {k: v / args.frames for k, v in spent.items()}
        rest = per - sum(parts.values())
        rows.append(f"| {name} | {cfg.n_particles} × {cfg.n_layers} | {1 / per:.2f} | {per * 1e3:.0f} | "
                    + " | ".join(f"{parts[k] * 1e3:.0f}" for k in TIMED)
                    + f" | {rest * 1e3:.0f} | `{command}` |")
    md = ("| tracker | particles × layers | frames/s | ms/frame | " + " | ".join(f"{k} ms" for k in TIMED)
          + " | rest ms | command |\n|" + " --- |" * (6 + len(TIMED)) + "\n" + "\n".join(rows)
          + f"\n\nOutdoor suite, 4 cameras {W}×{H}, {args.frames} frames of a procedural walk, "
          f"`configs/ikst.yaml`, torch on {args.threads} thread(s); the first frames are a warm-up. "
          "Goal of the issue: ≥ 10 frames/s for P (200 × 15).")
    print(md)
    if args.write:
        update_benchmarks_section(args.write, TITLE, md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
