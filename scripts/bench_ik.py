"""Time IK manifold sampling: particles ``g⁻¹(x_a, q ∘ q_w)`` with vMF sensor noise (§5.4, Eq. 5.34).

For ``B`` particles of the thesis body (``thesis31``, 31 DoF) with the outdoor
IMU rig (back/pelvis, forearms, shins: 15 passive parameters, 16 active), one
sample is: draw a von Mises-Fisher rotation (κ = 1000) for each of the 5
sensor quaternions, then reconstruct the full pose by the closed-form inverse
kinematics (root rotation, then 4 ball joints by Paden-Kahan subproblems).
Compares the batched :meth:`ManifoldMap.sample_manifold` with a per-particle
Python loop over the same code (one particle per call) and with the thesis'
figure (Fig. 5.15 b: 200 particles with 5 sensors in 0.016 s per frame).
Prints a markdown table; ``--write BENCHMARKS.md`` puts it into the section
"## IK manifold sampling" of that file (other sections are kept).

    python scripts/bench_ik.py [--batch 200 1000 10000] [--repeats 7] [--threads 1]
                               [--dtype float32] [--loop-max 1000] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import os
import sys

import torch

from posenet_hybrid import _ext
from posenet_hybrid.evaluation.benchmarks import command_line, median_times, update_benchmarks_section
from posenet_hybrid.evaluation.rejection import ik_particles, ik_setup
from posenet_hybrid.tracking.manifold import perturb_sensors

TITLE = "IK manifold sampling"
THESIS_PARTICLES, THESIS_SECONDS = 200, 0.016
HEADER = ("| particles B | batched (ours) | samples/s | CPU time | samples/CPU-s "
          "| batched, eager torch path | ours vs eager | per-particle loop "
          "| samples/s | speed-up | command |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[200, 1000, 10000], help="particles B")
    ap.add_argument("--repeats", type=int, default=7, help="timed runs (median reported)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    ap.add_argument("--kappa", type=float, default=1000.0, help="vMF concentration κ")
    ap.add_argument("--loop-max", type=int, default=1000,
                    help="the per-particle loop runs over at most this many particles (its rate "
                         "per particle does not depend on B)")
    ap.add_argument("--write", metavar="PATH", help="update the section in this markdown file")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")

    command = command_line("bench_ik.py", argv if argv is not None else sys.argv[1:])

    mm, q, x_a0 = ik_setup(dtype)
    gen = torch.Generator().manual_seed(2)
    rows = []
    for B in args.batch:
        x_a = ik_particles(mm, x_a0, B)

        n_loop = min(B, args.loop_max)

        def batched(x_a=x_a):
            return mm.sample_manifold(x_a, q, "vmf", args.kappa, generator=gen)

        def loop(x_a=x_a, n_loop=n_loop):
            for i in range(n_loop):
                qt = perturb_sensors(q, 1, "vmf", args.kappa, gen)
                mm.g_inv(x_a[i:i + 1], qt)

        def eager(x_a=x_a):
            with _ext.disabled():
                return mm.sample_manifold(x_a, q, "vmf", args.kappa, generator=gen)

        t_b, c_b = median_times(batched, args.repeats)
        t_e, _ = median_times(eager, args.repeats)
        t_l, _ = median_times(loop, max(1, min(args.repeats, 3)))
        rate_b, rate_l = B / t_b, n_loop / t_l
        loop_cell = f"{t_l * 1e3:.1f} ms" + ("" if n_loop == B else f" (first {n_loop:,})")
        rows.append(f"| {B:,} | {t_b * 1e3:.2f} ms | {rate_b:,.0f} | {c_b * 1e3:.2f} ms "
                    f"| {B / c_b:,.0f} | {t_e * 1e3:.2f} ms | {t_e / t_b:.1f}× "
                    f"| {loop_cell} | {rate_l:,.0f} | {rate_b / rate_l:.0f}× "
                    f"| `{command}` |")
    thesis_rate = THESIS_PARTICLES / THESIS_SECONDS
    table = HEADER + "\n" + "\n".join(rows)
    print(table)
    print(f"\nthesis (Fig. 5.15 b): {THESIS_PARTICLES} particles in {THESIS_SECONDS} s = "
          f"{thesis_rate:,.0f} samples/s; 1-min load average {load:.1f}")
    if args.write:
        compiled = _ext.load("manifold") is not None and _ext.load("vmf") is not None
        note = (f"One sample = vMF noise (κ = {args.kappa:g}) on the 5 sensor quaternions of "
                "the outdoor rig + closed-form g⁻¹ on `thesis31` (root rotation and 4 ball "
                "joints, both Paden-Kahan branches, selection inside the joint limits). Ours: "
                + ("the compiled C++ ops (posenet_hybrid/_ext/vmf.cpp perturb, "
                   "manifold.cpp g_inv: one pass per particle)" if compiled else
                   "the eager torch path (no compiler)") +
                "; the eager torch path (the reference they are tested equal to) beside it. "
                f"{args.dtype}, torch on {args.threads} thread(s), median of {args.repeats} runs "
                f"(loop: of {max(1, min(args.repeats, 3))}); the loop runs the same code one "
                "particle per call. The thesis reports "
                f"{THESIS_PARTICLES} particles in {THESIS_SECONDS} s per frame "
                f"(Fig. 5.15 b), i.e. {thesis_rate:,.0f} samples/s. 1-min load average "
                f"{load:.1f} at the start (a shared machine: wall times are upper bounds; the CPU "
                "time of the process is less affected by other load).")
        update_benchmarks_section(args.write, TITLE, table + "\n\n" + note)
        print(f"updated section '{TITLE}' of {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
