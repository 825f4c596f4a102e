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
import statistics
import sys
import time

import torch
from _benchlib import update_benchmarks_section

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.geometry import quaternion
from posenet_hybrid.sensors.imu import IMURig, sensor_orientations
from posenet_hybrid.tracking.manifold import ManifoldMap, perturb_sensors

TITLE = "IK manifold sampling"
THESIS_PARTICLES, THESIS_SECONDS = 200, 0.016
HEADER = ("| particles B | batched (ours) | samples/s | CPU time | samples/CPU-s | per-particle loop "
          "| samples/s | speed-up | command |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def setup(dtype: torch.dtype, seed: int = 0):
    """The manifold map, one frame of sensor quaternions (S, 4) and a pose to draw particles around."""
    sk, rig = thesis31(), IMURig.thesis_outdoor()
    g = torch.Generator().manual_seed(seed)
    lo, hi = sk.limits(torch.float64)
    lo, hi = lo.clone(), hi.clone()
    lo[:6], hi[:6] = -0.5, 0.5
    x = lo + (hi - lo) * torch.rand(1, sk.pose_dim, generator=g, dtype=torch.float64)
    R_BS = torch.eye(3, dtype=torch.float64).expand(5, 3, 3)
    q = quaternion.from_matrix(sensor_orientations(KinematicChain(sk).double(), x, rig, R_BS))[0]
    mm = ManifoldMap(sk, rig, dtype=dtype)
    return mm, q.to(dtype), mm.g(x.to(dtype))


def particles(mm: ManifoldMap, x_a0: torch.Tensor, B: int, seed: int = 1) -> torch.Tensor:
    """``B`` manifold coordinates diffused around ``x_a0`` (as an annealing step would)."""
    g = torch.Generator().manual_seed(seed)
    return x_a0 + 0.05 * torch.randn(B, mm.active_dim, generator=g, dtype=x_a0.dtype)


def time_median(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median process CPU seconds of ``fn()`` after one warm-up call."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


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

    argv_list = list(argv if argv is not None else sys.argv[1:])
    if args.write:
        i = argv_list.index("--write")
        del argv_list[i:i + 2]
    command = ("python scripts/bench_ik.py " + " ".join(argv_list)).strip()

    mm, q, x_a0 = setup(dtype)
    gen = torch.Generator().manual_seed(2)
    rows = []
    for B in args.batch:
        x_a = particles(mm, x_a0, B)

        n_loop = min(B, args.loop_max)

        def batched(x_a=x_a):
            return mm.sample_manifold(x_a, q, "vmf", args.kappa, generator=gen)

        def loop(x_a=x_a, n_loop=n_loop):
            for i in range(n_loop):
                qt = perturb_sensors(q, 1, "vmf", args.kappa, gen)
                mm.g_inv(x_a[i:i + 1], qt)

        t_b, c_b = time_median(batched, args.repeats)
        t_l, _ = time_median(loop, max(1, min(args.repeats, 3)))
        rate_b, rate_l = B / t_b, n_loop / t_l
        loop_cell = f"{t_l * 1e3:.1f} ms" + ("" if n_loop == B else f" (first {n_loop:,})")
        rows.append(f"| {B:,} | {t_b * 1e3:.2f} ms | {rate_b:,.0f} | {c_b * 1e3:.2f} ms "
                    f"| {B / c_b:,.0f} | {loop_cell} | {rate_l:,.0f} | {rate_b / rate_l:.0f}× "
                    f"| `{command}` |")
    thesis_rate = THESIS_PARTICLES / THESIS_SECONDS
    table = HEADER + "\n" + "\n".join(rows)
    print(table)
    print(f"\nthesis (Fig. 5.15 b): {THESIS_PARTICLES} particles in {THESIS_SECONDS} s = "
          f"{thesis_rate:,.0f} samples/s; 1-min load average {load:.1f}")
    if args.write:
        note = (f"One sample = vMF noise (κ = {args.kappa:g}) on the 5 sensor quaternions of "
                "the outdoor rig + closed-form g⁻¹ on `thesis31` (root rotation and 4 ball "
                "joints, both Paden-Kahan branches, selection inside the joint limits). "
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
