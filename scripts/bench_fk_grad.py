"""FK forward + backward (autograd) of KinematicChain.state vs its eager path and pytorch_kinematics.

Ours: the compiled FK with its closed-form backward (``posenet_hybrid/body/kinematics_grad.py``,
what ``state(x, axes=False)`` runs for a pose that requires grad); beside it the eager torch path
(``_ext.disabled()``, the reference it is tested equal to) and pytorch_kinematics' FK of the same
skeleton (thesis31 exported to URDF; joint angles only, the root fixed), each called with
``backward()`` of a random weighted sum of all joint rotations and positions. B = 3 is a body-fit
step of three frames. Medians of interleaved calls.

    python scripts/bench_fk_grad.py [--threads 1] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

from posenet_hybrid import _ext
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.evaluation.benchmarks import command_line, interleaved_medians, update_benchmarks_section


def main(argv=None) -> str:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=100)
    ap.add_argument("--write", type=Path, help="update this BENCHMARKS.md section")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    import pytorch_kinematics as pk

    skel = thesis31()
    chain = KinematicChain(skel, torch.float64)
    pchain = pk.build_chain_from_urdf(skel.to_urdf().encode()).to(dtype=torch.float64)
    perm = [skel.dof_index(n) for n in pchain.get_joint_parameter_names()]
    rows = ["| B | ours: compiled + closed-form backward (ms) | ours, eager torch path (ms) "
            "| pytorch_kinematics (ms) | eager / ours | pk / ours |",
            "|---:|---:|---:|---:|---:|---:|"]
    for B in (3, 200):
        g = torch.Generator().manual_seed(0)
        x = (0.5 * torch.randn(B, skel.pose_dim, generator=g, dtype=torch.float64)).requires_grad_(True)
        J = skel.n_joints
        wR = torch.randn(B, J, 3, 3, generator=g, dtype=torch.float64)
        wp = torch.randn(B, J, 3, generator=g, dtype=torch.float64)
        th = x.detach()[:, 6:][:, perm].contiguous().requires_grad_(True)

        def ours(x=x, wR=wR, wp=wp):
            st = chain.state(x, axes=False)
            ((st.R * wR).sum() + (st.positions * wp).sum()).backward()

        def eager(x=x, wR=wR, wp=wp):
            with _ext.disabled():
                ours(x, wR, wp)

        def peer(th=th):
            M = torch.stack([t.get_matrix() for t in pchain.forward_kinematics(th).values()], 1)
            M.sum().backward()

        t = interleaved_medians({"ours": ours, "eager": eager, "pk": peer}, args.repeats, warmup=3)
        rows.append(f"| {B} | {1e3 * t['ours']:.3f} | {1e3 * t['eager']:.3f} | {1e3 * t['pk']:.3f} "
                    f"| {t['eager'] / t['ours']:.1f}× | {t['pk'] / t['ours']:.1f}× |")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    md = (f"Command: `{command_line('bench_fk_grad.py', argv)}`\n\n"
          "Forward + backward of the FK of thesis31 (all joint rotations and positions), float64, "
          f"{args.threads} torch thread(s), medians of {args.repeats} interleaved calls; 1-min load "
          f"average {load:.1f} at the end. pytorch_kinematics differentiates its own FK by autograd "
          "(joint angles only, its link frames).\n\n" + "\n".join(rows) + "\n")
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Kinematics: forward + backward (autograd)", md)
    return md


if __name__ == "__main__":
    main()
