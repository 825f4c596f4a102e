"""Speed of the rendering-free SilhouetteCost (both terms, kinematics included).

Particle·camera evaluations per second of ``SilhouetteCost(x)`` for B = 200 and
2000 particles, C = 4 and 8 cameras (the indoor rig), 500 (and 1000) surface
samples per camera, 320×240 silhouettes of a procedural walking pose, float32
(what the annealer runs), no autograd. Peers, in one run: the compiled C++ op
(``backend="compiled"``, the default ``auto`` path) and the eager torch path
(``backend="eager"``), each on 1 and 2 torch threads, called in interleaved
rounds (so that a change of the machine's load hits all alike; medians and
best of the rounds); the per-particle Python loop (eager, 1 thread) is the
baseline of the old table. Peak extra memory of the compiled call is the growth
of the process' peak resident set during one call, in a fresh subprocess
(Linux ``/proc``).

    python scripts/bench_likelihood.py [--quick] [--threads 1 2] [--rounds 7] [--write BENCHMARKS.md]
    python scripts/bench_likelihood.py --cpu     # CPU seconds per call, 1 thread (load-robust)

``--cpu`` times the same peers by the process' CPU time on one thread instead of
wall time: on a shared machine a descheduled process accrues no CPU time, so
this measures the work of each path rather than its share of the machine.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import time
from pathlib import Path

import torch

from posenet_hybrid.evaluation.benchmarks import repeat_times, update_benchmarks_section


def _scene(C: int, n: int):
    from posenet_hybrid.body.mesh import BodyMesh
    from posenet_hybrid.body.presets import thesis31
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.render import render_silhouettes
    from posenet_hybrid.data.rigs import indoor_rig
    from posenet_hybrid.geometry.camera import CameraRig
    from posenet_hybrid.observations.likelihoods import SilhouetteCost

    body = BodyMesh(thesis31())
    rig = indoor_rig(seed=0)
    rig = CameraRig.from_cameras(rig.cameras()[:C])
    x = procedural_motion("walking", seconds=1.0).poses[10:11].float()
    masks = render_silhouettes(body.posed_vertices(x, skinning=True)[0], body.faces, rig)
    return SilhouetteCost(body, rig, masks, n_samples=n), x


def _particles(x: torch.Tensor, B: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(B)
    return x + 0.05 * torch.randn(B, x.shape[1], generator=g)


def _times(fn, min_time: float = 1.0, min_reps: int = 5) -> tuple[float, float]:
    """Median and best wall-clock seconds of ``fn()`` (after one warm-up call)."""
    times = repeat_times(fn, min_time, min_reps=min_reps)
    return statistics.median(times), min(times)


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def _peak_memory(args) -> float:
    """Peak resident-set growth (MB) during one cost call, in a fresh process (Linux).

    Freed heap is returned first (``malloc_trim``), then the high-water mark is
    reset (``/proc/self/clear_refs``), so the peak counts only the call's memory.
    """
    import ctypes

    C, n, B, threads, backend = args
    torch.set_num_threads(threads)
    cost, x = _scene(C, n)
    cost.backend = backend
    xs = _particles(x, B)
    with torch.no_grad():
        cost(xs[:8])                                                  # lazy one-off buffers
        ctypes.CDLL("libc.so.6").malloc_trim(0)
        Path("/proc/self/clear_refs").write_text("5")
        base = _status_kb("VmRSS")
        cost(xs)
        peak = _status_kb("VmHWM")
    return (peak - base) / 1024.0


def _rounds(fns: dict, rounds: int) -> dict[str, list[float]]:
    """Wall seconds of each ``(threads, fn)`` of ``fns`` per round, called in turn each round."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for r in range(rounds + 1):                                       # round 0: warm-up
        for name, (threads, fn) in fns.items():
            torch.set_num_threads(threads)
            t0 = time.perf_counter()
            fn()
            if r:
                times[name].append(time.perf_counter() - t0)
    return times


def _cpu_table(rounds: int) -> str:
    """Process CPU ms per call of the compiled and eager paths on 1 thread, interleaved rounds."""
    torch.set_num_threads(1)
    rows = ["| B | C | samples / camera | eager CPU ms / call | compiled CPU ms / call | "
            "compiled particle·camera evals / CPU-s | compiled / eager |",
            "|---:|---:|---:|---:|---:|---:|---:|"]
    for C in (4, 8):
        cost, x = _scene(C, 500)
        for B in (200, 2000):
            xs = _particles(x, B)
            t: dict[str, list[float]] = {"eager": [], "compiled": []}
            with torch.no_grad():
                for r in range(rounds + 1):
                    for be in t:
                        cost.backend = be
                        c0 = time.process_time()
                        cost(xs)
                        if r:
                            t[be].append(time.process_time() - c0)
            e, c = statistics.median(t["eager"]), statistics.median(t["compiled"])
            rows.append(f"| {B} | {C} | 500 | {1e3 * e:.1f} | {1e3 * c:.1f} | {B * C / c:,.0f} | "
                        f"{e / c:.2f}× |")
            print(rows[-1], flush=True)
    md = "\n".join([f"CPU time per call (`python scripts/bench_likelihood.py --cpu"
                    f"{f' --rounds {rounds}' if rounds != 7 else ''}`, 1 thread, medians of "
                    f"{rounds} interleaved rounds; 1-minute load average {os.getloadavg()[0]:.1f}):",
                    "", *rows])
    print(md)
    return md


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="B = 200 only, 500 samples, 3 rounds")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                    help="torch thread counts to measure (default 1 2)")
    ap.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds")
    ap.add_argument("--write", type=Path, help="update this BENCHMARKS.md section")
    ap.add_argument("--cpu", action="store_true", help="CPU time per call on 1 thread instead")
    args = ap.parse_args(argv)
    if args.cpu:
        return _cpu_table(args.rounds)
    threads0 = torch.get_num_threads()
    load0 = os.getloadavg()
    sizes = [200] if args.quick else [200, 2000]
    samples = [500] if args.quick else [500, 1000]
    rounds = 3 if args.quick else args.rounds
    rows = ["| B | C | samples / camera | threads | eager ms / call (median / best) | "
            "compiled ms / call (median / best) | compiled particle·camera evals / s "
            "(median / best) | compiled / eager (median) | per-particle loop evals / s | "
            "compiled / loop | compiled peak extra memory (MB) |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    notes = []
    ctx = mp.get_context("spawn")
    for C in (4, 8):
        for n in samples:
            cost, x = _scene(C, n)
            loop_x = _particles(x, 40)
            with torch.no_grad():
                cost.backend = "eager"
                torch.set_num_threads(1)
                t_loop = statistics.median(repeat_times(
                    lambda c=cost, xs=loop_x: [c(xs[i:i + 1]) for i in range(len(xs))],
                    0.3 if args.quick else 1.0, 3)) / len(loop_x)
                for B in sizes:
                    xs = _particles(x, B)

                    def call(backend, c=cost, xs=xs):
                        c.backend = backend
                        c(xs)

                    fns = {f"{be}:{t}": (t, lambda be=be: call(be))
                           for t in args.threads for be in ("eager", "compiled")}
                    times = _rounds(fns, rounds)
                    med = {k: statistics.median(v) for k, v in times.items()}
                    best = {k: min(v) for k, v in times.items()}
                    for t in args.threads:
                        with ctx.Pool(1) as pool:
                            mem = pool.map(_peak_memory, [(C, n, B, t, "compiled")])[0]
                        e, c_ = f"eager:{t}", f"compiled:{t}"
                        rate = B * C / med[c_]
                        rows.append(
                            f"| {B} | {C} | {n} | {t} | {1e3 * med[e]:.1f} / {1e3 * best[e]:.1f} | "
                            f"{1e3 * med[c_]:.2f} / {1e3 * best[c_]:.2f} | {rate:,.0f} / "
                            f"{B * C / best[c_]:,.0f} | {med[e] / med[c_]:.1f}× | {C / t_loop:,.0f} | "
                            f"{rate / (C / t_loop):,.0f}× | {mem:.0f} |")
                        print(rows[-1], flush=True)
                    if len(args.threads) > 1:
                        t1, t2 = args.threads[0], args.threads[-1]
                        notes.append(f"B = {B}, C = {C}, {n} samples: compiled {t2} threads / {t1} "
                                     f"thread: {med[f'compiled:{t1}'] / med[f'compiled:{t2}']:.2f}× "
                                     f"(eager {med[f'eager:{t1}'] / med[f'eager:{t2}']:.2f}×)")
    torch.set_num_threads(threads0)
    cmd = "python scripts/bench_likelihood.py" + (" --quick" if args.quick else "") + (
        " --threads " + " ".join(map(str, args.threads))) + (
        f" --rounds {args.rounds}" if args.rounds != 7 else "")
    load1 = os.getloadavg()
    md = "\n".join([
        "Rendering-free `SilhouetteCost` (model → image distance-transform lookups and the "
        "image → model occupancy term, forward kinematics included) on 320×240 silhouettes "
        "of the indoor rig; float32 poses, no autograd. Peers in one run: the compiled C++ op "
        "(`backend=\"compiled\"`, what the default `auto` runs) and the eager torch path, on "
        f"1 and 2 torch threads, called in {rounds} interleaved rounds (medians and best); "
        "baseline: the eager cost called once per particle (1 thread).",
        "", f"Command: `{cmd}`. " + (
            "Measured under load (a shared 2-core machine): 1-minute load "
            f"average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end, so wall times are "
            "inflated and noisy; the ratios of peers timed in the same rounds are what carries over."
            if max(load0[0], load1[0]) > 1.5 else
            f"1-minute load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end (this "
            "benchmark's own process on the 2-core machine; no other job)."),
        "", *rows, "", ("Threads: " + "; ".join(notes) + ".") if notes else "",
    ])
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Silhouette likelihood", md)
    return md


if __name__ == "__main__":
    main()
