"""Speed of the rendering-free SilhouetteCost (both terms, kinematics included).

Particle·camera evaluations per second of ``SilhouetteCost(x)`` for B = 200
and 2000 particles, C = 4 and 8 cameras (the indoor rig), 500 and 1000 surface
samples per camera, 320×240 silhouettes of a procedural walking pose; the
baseline is the same cost called once per particle in a Python loop. Peak
extra memory is the growth of the process' peak resident set during one call,
measured in a fresh subprocess per configuration (Linux ``/proc``). Times are
medians.

    python scripts/bench_likelihood.py [--quick] [--threads 1 2] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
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

    C, n, B, threads = args
    torch.set_num_threads(threads)
    cost, x = _scene(C, n)
    xs = _particles(x, B)
    with torch.no_grad():
        cost(xs[:8])                                                  # lazy one-off buffers
        ctypes.CDLL("libc.so.6").malloc_trim(0)
        Path("/proc/self/clear_refs").write_text("5")
        base = _status_kb("VmRSS")
        cost(xs)
        peak = _status_kb("VmHWM")
    return (peak - base) / 1024.0


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="B = 200 only, shorter timing")
    ap.add_argument("--threads", type=int, nargs="+", default=None,
                    help="torch thread counts to measure (default: torch's)")
    ap.add_argument("--write", type=Path, help="update this BENCHMARKS.md section")
    args = ap.parse_args(argv)
    thread_counts = args.threads or [torch.get_num_threads()]
    load0 = os.getloadavg()[0]
    sizes = [200] if args.quick else [200, 2000]
    min_time = 0.3 if args.quick else 1.0
    rows = ["| threads | B | C | samples / camera | ms per call (median / best) | "
            "particle·camera evals / s (median / best) | per-particle loop evals / s | speed-up | "
            "peak extra memory (MB) |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    ctx = mp.get_context("spawn")
    for threads in thread_counts:
        torch.set_num_threads(threads)
        for C in (4, 8):
            for n in (500, 1000):
                cost, x = _scene(C, n)
                loop_x = _particles(x, 40)
                with torch.no_grad():
                    t_loop = _times(lambda c=cost, xs=loop_x: [c(xs[i:i + 1]) for i in
                                                                range(len(xs))], min_time, 3)[0]
                    t_loop /= len(loop_x)
                    for B in sizes:
                        xs = _particles(x, B)
                        t, best = _times(lambda c=cost, xs=xs: c(xs), min_time)
                        with ctx.Pool(1) as pool:
                            mem = pool.map(_peak_memory, [(C, n, B, threads)])[0]
                        rate, base = B * C / t, C / t_loop
                        rows.append(f"| {threads} | {B} | {C} | {n} | {1e3 * t:.1f} / {1e3 * best:.1f} "
                                    f"| {rate:,.0f} / {B * C / best:,.0f} | {base:,.0f} | "
                                    f"{rate / base:.0f}× | {mem:.0f} |")
                        print(rows[-1], flush=True)
    cmd = "python scripts/bench_likelihood.py" + (" --quick" if args.quick else "") + (
        " --threads " + " ".join(map(str, args.threads)) if args.threads else "")
    md = "\n".join([
        "Rendering-free `SilhouetteCost` (model → image distance-transform lookups and the "
        "image → model occupancy term, forward kinematics included) on 320×240 silhouettes "
        "of the indoor rig; no autograd. Baseline: the same cost called once per particle.",
        "", f"Command: `{cmd}`. 1-minute load average of the machine: {load0:.1f} at the "
        f"start, {os.getloadavg()[0]:.1f} at the end. On a machine whose cores are busy with "
        "other jobs, more than one torch thread is slower than one: every op's OpenMP region "
        "waits for a descheduled thread.",
        "", *rows])
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Silhouette likelihood", md)
    return md


if __name__ == "__main__":
    main()
