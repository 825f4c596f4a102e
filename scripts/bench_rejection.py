"""Rejection sampling (RS) vs IK manifold sampling: time per frame vs constrained DoF (thesis Fig. 5.15b).

What is measured and how: ``posenet_hybrid.evaluation.rejection`` (also Fig. 5.15b of
``scripts/eval_ik_tracker.py``). Per frame both draw 200 particles that satisfy the sensors
(image likelihood excluded). RS proposes full poses from a Gaussian around a pose (``--sigma``
rad per angle, ``--sigma-t`` m on the root translation) and accepts a pose when each of the
first ``k`` outdoor sensors is within 10° of its measurement (vMF noise ``--kappa``); its
acceptance is measured with up to ``--max-draws`` proposals within ``--budget`` s per row.

    python scripts/bench_rejection.py [--sensors 1 2 3 4 5] [--write BENCHMARKS.md] [--plot PNG]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

from posenet_hybrid.evaluation.benchmarks import command_line, update_benchmarks_section
from posenet_hybrid.evaluation.rejection import plot_rejection_vs_ik, rejection_markdown, rejection_vs_ik

TITLE = "Rejection sampling vs IK sampling (Fig. 5.15b)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensors", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--sigma", type=float, nargs="+", default=[0.1, 0.2], help="proposal std per angle (rad)")
    ap.add_argument("--kappa", type=float, default=1000.0, help="vMF noise of the measurements (0: none)")
    ap.add_argument("--sigma-t", type=float, default=0.02, help="proposal std of the root translation (m)")
    ap.add_argument("--max-draws", type=int, default=2_000_000)
    ap.add_argument("--budget", type=float, default=30.0, help="seconds per row")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="fewer draws (for `posenet-hybrid bench --quick`)")
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--write", metavar="PATH")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.quick:
        args.max_draws, args.budget = 200_000, 5.0
    command = command_line("bench_rejection.py", argv if argv is not None else sys.argv[1:],
                           drop=("--write", "--plot"))
    rows, ik_s = rejection_vs_ik(args.sensors, args.sigma, args.sigma_t, args.max_draws, args.budget,
                                 kappa=args.kappa)
    md = rejection_markdown(rows, ik_s, command, args.sigma_t, args.kappa)
    print(md)
    if args.plot:
        plot_rejection_vs_ik(rows, ik_s, args.plot)
    if args.write:
        update_benchmarks_section(args.write, TITLE, md)
    return 0 if all(math.isfinite(r["seconds_per_frame"]) for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
