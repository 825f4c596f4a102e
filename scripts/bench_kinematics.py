"""Forward kinematics and pose-Jacobian speed of KinematicChain vs pytorch_kinematics.

Same skeleton (thesis31, exported to URDF for pytorch_kinematics), same batch
of random poses. FK: all bone transforms. Jacobian: the analytic pose
Jacobian (Eq. 2.58) of the 30 joint positions vs the autograd routes
(torch.func jacfwd / jacrev under vmap) of the same retraction.

    python scripts/bench_kinematics.py [--quick] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import torch

from posenet_hybrid import _ext
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.evaluation.benchmarks import interleaved_medians, repeat_times, update_benchmarks_section


def timeit(fn, min_time: float = 0.3, max_reps: int = 200) -> float:
    """Median seconds of one call (after a warm-up call); ours and the peer alternate per size."""
    times = sorted(repeat_times(fn, min_time, min_reps=3, max_reps=max_reps))
    return times[len(times) // 2]


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer batch sizes")
    ap.add_argument("--write", type=Path, help="update this BENCHMARKS.md section")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (1: small batched ops on a shared 2-core box)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    import pytorch_kinematics as pk

    skel = thesis31()
    sizes = [1, 200] if args.quick else [1, 200, 1000, 10000]
    compiled = _ext.load("kinematics") is not None
    rows = ["| B | dtype | ours FK (ms) | ours, eager torch path (ms) | pytorch_kinematics FK (ms) "
            "| ours / pk | speed-up vs pk |",
            "|---:|---|---:|---:|---:|---:|---:|"]
    for dtype in (torch.float32, torch.float64):
        chain = KinematicChain(skel, dtype=dtype)
        pchain = pk.build_chain_from_urdf(skel.to_urdf().encode()).to(dtype=dtype)
        perm = [skel.dof_index(n) for n in pchain.get_joint_parameter_names()]
        for B in sizes:
            gen = torch.Generator().manual_seed(0)
            x = torch.randn(B, skel.pose_dim, generator=gen, dtype=dtype) * 0.5
            x[:, :6] = 0
            th = x[:, 6:][:, perm].contiguous()

            def eager(c=chain, x=x):
                with _ext.disabled():
                    return c(x)

            reps = 20 if B >= 10000 else 60
            with torch.no_grad():   # the three alternate call by call: load hits all alike
                t = interleaved_medians({"ours": lambda c=chain, x=x: c(x), "eager": eager,
                                         "pk": lambda c=pchain, th=th: c.forward_kinematics(th)},
                                        reps, warmup=2)
            rows.append(f"| {B} | {str(dtype).split('.')[-1]} | {1e3 * t['ours']:.3f} | "
                        f"{1e3 * t['eager']:.3f} | {1e3 * t['pk']:.3f} | {t['ours'] / t['pk']:.3f} "
                        f"| {t['pk'] / t['ours']:.1f}× |")
    fk_table = "\n".join(rows)

    rows = ["| B | dtype | analytic (ms) | jacfwd (ms) | jacrev (ms) | best autograd / analytic |",
            "|---:|---|---:|---:|---:|---:|"]
    for dtype in (torch.float32, torch.float64):
        chain = KinematicChain(skel, dtype=dtype)
        pts = skel.rest_positions.to(dtype)
        bone = torch.tensor(skel.joint_bone)
        for B in [1, 200] if args.quick else [1, 200, 1000]:
            x = torch.randn(B, skel.pose_dim, generator=torch.Generator().manual_seed(1),
                            dtype=dtype) * 0.5
            with torch.no_grad():
                t_a = timeit(lambda c=chain, x=x, p=pts, b=bone: c.pose_jacobian(x, p, b))
            t_f = timeit(lambda c=chain, x=x, p=pts, b=bone: c.pose_jacobian_autograd(x, p, b, "jacfwd"))
            t_r = timeit(lambda c=chain, x=x, p=pts, b=bone: c.pose_jacobian_autograd(x, p, b, "jacrev"))
            rows.append(f"| {B} | {str(dtype).split('.')[-1]} | {1e3 * t_a:.3f} | {1e3 * t_f:.3f} "
                        f"| {1e3 * t_r:.3f} | {min(t_f, t_r) / t_a:.1f} |")
    jac_table = "\n".join(rows)

    cmd = "python scripts/bench_kinematics.py" + (" --quick" if args.quick else "") + (
        f" --threads {args.threads}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    path = ("the compiled C++ op (posenet_hybrid/_ext/kinematics.cpp)" if compiled else
            "the eager torch path (no compiler: the compiled op is unavailable)")
    md = (f"Command: `{cmd}`\n\n"
          "Forward kinematics (all 25 bone transforms of thesis31), ratio < 1 means faster than "
          f"pytorch_kinematics (goal at B ≥ 200: ≤ 0.33). Ours is {path}; the eager torch path "
          "(the reference it is tested equal to) beside it. Medians of interleaved calls "
          f"(ours, eager, pk in turn); 1-min load average {load:.1f} at the end" +
          (" (other jobs shared the 2-core machine: absolute times are inflated, the ratios "
           "are from the same run)" if not load <= 1.5 else " (this benchmark alone)") +
          ":\n\n" + fk_table +
          "\n\nPose Jacobian of the 30 joint positions, 31 DoF (goal at B = 200: analytic ≥ 10× "
          "faster than the best autograd route):\n\n" + jac_table + "\n")
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Kinematics", md)
    return md


if __name__ == "__main__":
    main()
