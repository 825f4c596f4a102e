"""Speed of the start without the truth: locate, start-pose search, pose fit, body fit, offsets (8 cameras).

    python scripts/bench_bodyfit.py [--cameras 8] [--repeats 3] [--threads 2] [--write BENCHMARKS.md]

A benchmark-version-2 indoor sequence of the built-in procedural walk (no external data):
8 cameras at 320×240, the template body, an approximate start. Times ``prepare`` (the whole
initialisation, ``posenet_hybrid.tracking.init``) with the default settings, stage by stage,
median over repeats. The peer is one frame of the local hybrid tracker on the same sequence
(the initialisation costs that many tracked frames); the goal of the issue is 10 s in all. A
first, untimed call loads (or builds) the compiled ops.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.evaluation.benchmarks import command_line, update_benchmarks_section
from posenet_hybrid.tracking.bodyfit import FitSettings
from posenet_hybrid.tracking.init import prepare
from posenet_hybrid.tracking.registry import make_tracker
from posenet_hybrid.tracking.search import SearchSettings


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--write", default=None, help="update this markdown file's section")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    seq = make_sequence(procedural_motion("walking", 0.6), "indoor", seed=3, frames=12, version=2)
    t0 = time.perf_counter()
    prepare(seq)      # untimed: the first call builds or loads the compiled ops
    first = time.perf_counter() - t0
    runs = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        p = prepare(seq)
        rep = p.report
        wall = time.perf_counter() - t0
        fit = rep.get("fit_seconds", 0.0)
        offsets = rep.get("sensor_offsets", {}).get("seconds", 0.0)
        runs.append((wall, wall - fit - offsets, fit, offsets))
    total, search, fit, offsets = (statistics.median(r[i] for r in runs) for i in range(4))
    # masks that hold clutter (not these exact ones) take the robust path: the trimmed fit on
    # FitSettings.robust_frames frames and the offsets fitted with their frames (tracking.offsets
    # step 6); its cost on the same 8 cameras, forced on
    noisy = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        prepare(seq, fit=FitSettings(robust="on"), search=SearchSettings(offset_refinement="on"))
        noisy.append(time.perf_counter() - t0)
    noisy_total = statistics.median(noisy)
    trk = make_tracker("lht", p.sequence)
    res = trk.track(p.sequence, frames=6, progress=False)
    frame_s = float(res.seconds[1:].median())
    md = (f"Command: `{command_line('bench_bodyfit.py', argv)}`\n\n"
          f"Benchmark v2 indoor, procedural walk, {seq.n_cameras} cameras 320×240, default settings, "
          f"{args.threads} torch thread(s), median of {args.repeats}.\n\n"
          "| stage | seconds |\n|---|---:|\n"
          f"| locate + start-pose search + pose fit | {search:.2f} |\n"
          f"| body + pose fit of the first frames | {fit:.2f} |\n"
          f"| sensor offsets: {len(rep.get('sensor_offsets', {}).get('frames', []))} frames fitted, "
          f"candidates checked (`tracking.offsets`) | {offsets:.2f} |\n"
          f"| **prepare in all** | **{total:.2f}** |\n"
          f"| masks that hold clutter (forced here): robust fit on {FitSettings().robust_frames} "
          f"frames, offsets fitted with their frames; prepare in all | {noisy_total:.2f} |\n"
          f"| peer: one lht frame (default settings) | {frame_s:.3f} |\n\n"
          f"The initialisation costs {total / frame_s:.0f} tracked lht frames; goal 10 s "
          f"({'met' if total <= 10 else 'not met'}). Each stage is the median over the repeats; "
          f"an untimed first call before them took {first:.1f} s (it builds or loads the compiled "
          "ops).\n")
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Body fit and start-pose search", md)


if __name__ == "__main__":
    main()
