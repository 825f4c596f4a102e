"""Speed of the batched AppearanceCost (the λ2·E_app term of Eq. 5.36) against the per-particle loop.

One outdoor-suite frame (procedural walk, 4 cameras, 320×240, chromaticity as the
IK sampling tracker uses it), float32, no autograd, B particles around the true pose.
Peers, called in interleaved rounds (a change of the machine's load hits all alike;
medians of wall time and of process CPU time per round):

* ``batched``: ``cost(x)`` for all B particles in one call (ratio maps + one GEMM
  pipeline, :mod:`posenet_hybrid.observations.appearance`);
* ``per-particle loop``: ``cost(x[i])`` for i = 1 … B (the same module, one particle per call);
* ``reference``: :meth:`AppearanceCost.reference`, the per-sample posing path
  (``BodyMesh.pose_samples``, ``CameraRig.project_with_depth``, four-pixel ρ by hand) in
  chunks of 64 — the way the cost was evaluated before it was batched.

``set_images`` (the per-frame ratio maps) is timed on its own.

    python scripts/bench_appearance.py [--particles 200] [--samples 300] [--rounds 5] [--threads 1]
        [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from posenet_hybrid.evaluation.benchmarks import update_benchmarks_section


def scene(n_samples: int):
    from posenet_hybrid.body.mesh import BodyMesh
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.synth import make_sequence
    from posenet_hybrid.observations.appearance import AppearanceCost

    seq = make_sequence(procedural_motion("walking", seconds=1.0), "outdoor", seed=3, frames=3,
                        images=True)
    x = seq.ground_truth.poses[1].float()
    cost = AppearanceCost(BodyMesh(seq.skeleton), seq.cameras, seq.images[0],
                          seq.ground_truth.poses[0].float(), n_samples=n_samples, chromaticity=True)
    return cost, seq.images[1], x


def timed_rounds(fns: dict, rounds: int) -> dict[str, tuple[float, float]]:
    """Median (wall, CPU) seconds of each of ``fns`` over interleaved rounds, after one warm-up."""
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for r in range(rounds + 1):
        for k, fn in fns.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            if r:
                wall[k].append(time.perf_counter() - t0)
                cpu[k].append(time.process_time() - c0)
    return {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in fns}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--write", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cost, img, x = scene(args.samples)
    B = args.particles
    xs = x[None] + 0.05 * torch.randn(B, x.shape[0], generator=torch.Generator().manual_seed(0))
    cost.set_images(img)
    with torch.no_grad():
        batched, loop = cost(xs), torch.cat([cost(xs[i]) for i in range(B)])
        err = float((batched - loop).abs().max())
        err_ref = float((batched - cost.reference(xs)).abs().max())
        t = timed_rounds({"batched": lambda: cost(xs),
                          "loop": lambda: [cost(xs[i]) for i in range(B)],
                          "reference": lambda: cost.reference(xs),
                          "set_images": lambda: cost.set_images(img)}, args.rounds)
    ms = {k: (w * 1e3, c * 1e3) for k, (w, c) in t.items()}
    row = (f"| {B} | {args.samples} | 4 | {args.threads} | {ms['batched'][0]:.1f} ({ms['batched'][1]:.1f}) "
           f"| {ms['loop'][0]:.0f} ({ms['loop'][1]:.0f}) | {ms['reference'][0]:.0f} "
           f"({ms['reference'][1]:.0f}) | {ms['set_images'][0]:.0f} ({ms['set_images'][1]:.0f}) "
           f"| {ms['batched'][0] * 1e3 / B:.0f} µs | **{t['loop'][0] / t['batched'][0]:.1f}×** "
           f"({t['loop'][1] / t['batched'][1]:.1f}×) | {t['reference'][0] / t['batched'][0]:.1f}× |")
    cmd = "python scripts/bench_appearance.py " + " ".join(argv or [])
    md = (f"Command: `{cmd.strip()}` (PYTHONPATH on the worktree), float32, no autograd, "
          "one outdoor-suite frame (procedural walk, 4 cameras 320×240, chromaticity), particles "
          "σ = 0.05 around the true pose; medians over interleaved rounds, wall ms (CPU ms). "
          f"Batched vs loop max |Δ| {err:.1e}, vs reference {err_ref:.1e}.\n\n"
          "| B | samples | cameras | threads | batched call ms | per-particle loop ms | reference "
          "(per-sample path) ms | set_images (ratio maps) ms | per particle | batched / loop speed-up "
          "(CPU) | vs reference |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n" + row)
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "AppearanceCost (λ2·E_app of Eq. 5.36): batched vs "
                                  "per-particle loop", md)


if __name__ == "__main__":
    main()
