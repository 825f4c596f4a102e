"""Time posenet_hybrid's von Mises-Fisher sampler against scipy.stats.vonmises_fisher.

Draws ``--n`` samples on S^(p−1) (default: 100,000 on S³, κ = 1000, the thesis'
IMU noise setting of §5.4.3) with both, interleaved, and reports the median
of ``--repeats`` runs each and the speed ratio as a markdown table row.
``--write BENCHMARKS.md`` puts the table into the section
"## von Mises-Fisher sampling" of that file (other sections are kept).

    python scripts/bench_vmf.py [--n 100000] [--kappa 1000] [--p 4] [--threads 1]
                                [--dtype float64 float32] [--repeats 15]
                                [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np
import torch
from scipy.stats import vonmises_fisher

from posenet_hybrid import _ext
from posenet_hybrid.evaluation.benchmarks import command_line, update_benchmarks_section
from posenet_hybrid.sensors.vmf import VonMisesFisher

TITLE = "von Mises-Fisher sampling"
HEADER = ("| samples | ours: dtype | ours | ours, eager torch path | scipy.stats.vonmises_fisher "
          "(float64) | speed-up vs scipy | CPU time: ours / scipy | CPU-time speed-up | command |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def bench(p: int, kappa: float, n: int, repeats: int, dtype: torch.dtype = torch.float64,
          seed: int = 0) -> tuple[dict[str, float], dict[str, float]]:
    """Median wall-clock and median process-CPU seconds of ours, of our eager torch path and
    of scipy for ``n`` samples (keys ``ours``, ``eager``, ``theirs``), runs interleaved."""
    mu = np.zeros(p)
    mu[0] = 1.0
    mu_t = torch.from_numpy(mu).to(dtype)
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)

    def ours():
        return VonMisesFisher(mu_t, kappa).sample((n,), generator=gen)

    def eager():
        with _ext.disabled():
            return VonMisesFisher(mu_t, kappa).sample((n,), generator=gen)

    def theirs():
        return vonmises_fisher(mu, kappa).rvs(n, random_state=rng)

    fns = {"ours": ours, "eager": eager, "theirs": theirs}
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for r in range(1 + repeats):          # one warm-up round, then each in turn
        for name, fn in fns.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            if r:
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
    return ({k: statistics.median(v) for k, v in wall.items()},
            {k: statistics.median(v) for k, v in cpu.items()})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100_000, help="samples per run")
    ap.add_argument("--kappa", type=float, default=1000.0, help="concentration κ")
    ap.add_argument("--p", type=int, nargs="+", default=[4], help="ambient dimension(s) p")
    ap.add_argument("--dtype", nargs="+", default=["float64", "float32"],
                    choices=["float64", "float32"], help="dtype(s) of our samples")
    ap.add_argument("--repeats", type=int, default=15, help="timed runs of each sampler")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: scipy samples on one core)")
    ap.add_argument("--write", metavar="PATH", help="update the section in this markdown file")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    command = command_line("bench_vmf.py", argv if argv is not None else sys.argv[1:])
    rows = []
    for p in args.p:
        for name in args.dtype:
            w, c = bench(p, args.kappa, args.n, args.repeats, getattr(torch, name))
            rows.append(f"| {args.n:,} on S^{p - 1} (p = {p}), κ = {args.kappa:g} | {name} "
                        f"| {w['ours'] * 1e3:.2f} ms | {w['eager'] * 1e3:.2f} ms "
                        f"| {w['theirs'] * 1e3:.2f} ms | {w['theirs'] / w['ours']:.1f}× "
                        f"| {c['ours'] * 1e3:.2f} / {c['theirs'] * 1e3:.2f} ms "
                        f"| {c['theirs'] / c['ours']:.1f}× | `{command}` |")
    table = HEADER + "\n" + "\n".join(rows)
    print(table)
    if args.write:
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        compiled = _ext.load("vmf") is not None
        note = (f"Median of {args.repeats} interleaved runs (ours, eager, scipy in turn; wall "
                "clock, and the process CPU time of the same calls, which preemption by the "
                "other jobs on the machine inflates less), torch "
                f"on {args.threads} thread(s), " + (
                    f"measured under load (1-min load average {load:.1f} at the end on the shared "
                    "2-core machine: absolute times are inflated, the ratios are from the same run)"
                    if load > 1.5 else f"1-min load average {load:.1f} at the end (no other job)")
                + ". Both of ours are Wood's (1994) "
                "rejection sampler, timed including the construction of the distribution, as "
                "scipy's. Ours: " + ("the compiled C++ op (posenet_hybrid/_ext/vmf.cpp: "
                "blocks of 256 samples, branch-free loops vectorised with glibc's libmvec, "
                "arithmetic in float64, a counter-based splitmix64 stream seeded from the "
                "torch.Generator)" if compiled else "the eager torch path (no compiler)") +
                "; eager: the vectorised torch reference (per-sample arithmetic in the "
                "samples' dtype, constants in float64).")
        update_benchmarks_section(args.write, TITLE, table + "\n\n" + note)
        print(f"updated section '{TITLE}' of {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
