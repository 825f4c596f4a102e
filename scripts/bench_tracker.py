"""Speed of the local hybrid tracker: frames per second, and batched hypotheses vs a loop over them.

    python scripts/bench_tracker.py [--frames 20] [--hypotheses 4] [--repeats 5] [--image-size 640 480]
                                    [--write BENCHMARKS.md]

Indoor suite settings of ../shared/BENCHMARK.md (8 cameras, 320×240 or ``--image-size``, 31 DoF) on
a built-in procedural walk (no external data), configs/lht.yaml settings. The
peer for the batched path is the same tracker called once per hypothesis.
Each tracker first tracks two untimed frames (loading the compiled ops), then the
frames/s of ``--repeats`` interleaved runs give the median and the range.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.evaluation.benchmarks import command_line, update_benchmarks_section
from posenet_hybrid.evaluation.runner import run_experiment
from posenet_hybrid.tracking.registry import make_tracker


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--hypotheses", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of each tracker (median, range)")
    ap.add_argument("--config", type=Path, default=Path("configs/lht.yaml"))
    ap.add_argument("--image-size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"),
                    help="camera image size (the benchmark's is 320 240)")
    ap.add_argument("--write", type=Path)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    W, H = args.image_size
    seq = make_sequence(procedural_motion("walking", args.frames / 40 + 0.2), suite="indoor", seed=0,
                        image_size=(W, H))
    rows = []
    trackers = ("video-local", "lht")
    configs = dict.fromkeys(trackers, args.config)
    for name in trackers:     # untimed: the first call in a process loads the compiled ops
        make_tracker(name, seq, args.config).track(seq, x0=seq.ground_truth.poses[0].double(), frames=2,
                                                   progress=False)
    fps = {name: [] for name in trackers}
    for _ in range(max(1, args.repeats)):
        exp = run_experiment([seq], trackers, configs=configs, frames=args.frames, progress=False)
        for name in trackers:
            fps[name].append(exp.get(seq.name, name).result.fps)
    for name in trackers:
        med = statistics.median(fps[name])
        trk = make_tracker(name, seq, args.config)
        x0 = seq.ground_truth.poses[0].double().expand(args.hypotheses, -1).clone()
        x0[1:, 6:] += 0.02 * torch.randn(args.hypotheses - 1, x0.shape[1] - 6,
                                         generator=torch.Generator().manual_seed(0), dtype=x0.dtype)
        t0 = time.perf_counter()
        trk.track(seq, x0=x0, frames=args.frames, progress=False)
        batched = time.perf_counter() - t0
        t0 = time.perf_counter()
        for b in range(args.hypotheses):
            trk.track(seq, x0=x0[b], frames=args.frames, progress=False)
        loop = time.perf_counter() - t0
        rows.append(f"| {name} | {med:.2f} ({min(fps[name]):.2f}–{max(fps[name]):.2f}) | {1000 / med:.0f} | "
                    f"{args.hypotheses} | "
                    f"{batched:.1f} | {loop:.1f} | {loop / batched:.2f} |")
    cmd = command_line("bench_tracker.py", sys.argv[1:] if argv is None else argv)
    md = (f"Command: `{cmd}`\n\nIndoor suite: 8 cameras, {W}×{H}, 31 DoF, {args.frames} frames of a "
          f"procedural walk, {args.threads} torch thread(s); frames/s: median (range) of "
          f"{args.repeats} runs after an untimed warm-up. Goal: ≥ 25 frames/s.\n\n"
          "| tracker | frames/s (1 hypothesis) | ms/frame (median) | hypotheses | batched (s) | loop over "
          "hypotheses (s) | loop / batched |\n|---|---:|---:|---:|---:|---:|---:|\n"
          + "\n".join(rows) + "\n")
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Local hybrid tracker speed", md)


if __name__ == "__main__":
    main()
