"""Rejection sampling (RS) vs IK manifold sampling: time per frame vs constrained DoF (thesis Fig. 5.15b).

Per frame both draw 200 particles that satisfy the sensors (image likelihood excluded,
as in the thesis). RS proposes full 31-DoF poses from a Gaussian around a pose
(``--sigma`` rad on every joint angle and the root rotation, ``--sigma-t`` m on the root
translation: a dynamic prior) and accepts a pose when each of the first ``k`` sensors of
the outdoor rig (pelvis/back, forearms, shins; 3 DoF each) is within 10° of its
measurement: the sensor orientation at the centre pose with the outdoor sensor noise
(vMF, ``--kappa`` 1000, BENCHMARK.md), as the tracker meets it. Its acceptance probability ``p_k`` is
measured with up to ``--max-draws`` batched proposals (``tracking.baselines.rejection_sample``
finds 200 accepted ones when that takes less than ``--budget`` s); time per frame =
200 / p_k × seconds per proposal — measured where RS finished, extrapolated from ``p_k``
otherwise, and a lower bound (p_k < 3 / draws, 95 %) when not one proposal was accepted.
IK sampling draws the 200 particles directly with ``ManifoldMap.sample_manifold``
(vMF κ = 1000) for the same sensors (all 5: 15 constrained DoF).

    python scripts/bench_rejection.py [--sensors 1 2 3 4 5] [--write BENCHMARKS.md] [--plot PNG]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import bench_ik
import torch
from _benchlib import update_benchmarks_section

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.geometry import quaternion
from posenet_hybrid.sensors.imu import IMURig, sensor_orientations
from posenet_hybrid.tracking.baselines import accept_within, rejection_sample, sensor_angle_errors
from posenet_hybrid.tracking.manifold import perturb_sensors

TITLE = "Rejection sampling vs IK sampling (Fig. 5.15b)"
N_PARTICLES = 200


def centre_pose(seed: int = 0) -> torch.Tensor:
    """A pose inside the joint limits ``(1, 31)`` (root at the origin, small root rotation)."""
    sk = thesis31()
    g = torch.Generator().manual_seed(seed)
    lo, hi = (v.clone() for v in sk.limits(torch.float64))
    lo[:6], hi[:6] = -0.3, 0.3
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    return mid + 0.5 * half * (2 * torch.rand(1, sk.pose_dim, generator=g, dtype=torch.float64) - 1)


def measure(k: int, sigma: float, sigma_t: float, max_draws: int, budget: float, tol: float,
            kappa: float = 1000.0, seed: int = 0) -> dict:
    """RS for the first ``k`` outdoor sensors: acceptance, seconds per proposal, seconds per frame."""
    sk, rig = thesis31(), IMURig.thesis_outdoor()
    chain = KinematicChain(sk, torch.float64)
    bones = rig.bone_index(sk)[:k]
    R_BS = torch.eye(3, dtype=torch.float64).expand(k, 3, 3)
    x0 = centre_pose(seed)
    gen = torch.Generator().manual_seed(seed + 1)
    meas = quaternion.from_matrix(sensor_orientations(chain, x0, bones, R_BS))[0]
    if kappa > 0:
        meas = perturb_sensors(meas, 1, "vmf", kappa, gen)[0]
    scale = torch.full((sk.pose_dim,), sigma, dtype=torch.float64)
    scale[:3] = sigma_t

    def propose(src):
        return src + scale * torch.randn(src.shape, generator=gen, dtype=src.dtype)

    def accept(x):
        return accept_within(sensor_angle_errors(chain, sk.clamp_to_limits(x), bones, R_BS, meas), tol)

    # acceptance probability and cost per proposal from big batches
    batch, draws, hits, t_batch = 50_000, 0, 0, 0.0
    while draws < max_draws and t_batch < budget:
        t0 = time.perf_counter()
        hits += int(accept(propose(x0.expand(batch, -1))).sum())
        t_batch += time.perf_counter() - t0
        draws += batch
    per_draw = t_batch / draws
    p = hits / draws
    out = {"sensors": k, "constrained_dof": 3 * k, "sigma": sigma, "draws": draws, "accepted_draws": hits,
           "acceptance": p, "seconds_per_proposal": per_draw}
    if p > 0 and N_PARTICLES / p * per_draw < budget:  # RS itself, as the tracker runs it
        t0 = time.perf_counter()
        _, ok, st = rejection_sample(propose, accept, x0.expand(N_PARTICLES, -1).clone(), budget,
                                     generator=gen)
        out.update(seconds_per_frame=time.perf_counter() - t0, kind="measured",
                   all_accepted=bool(ok.all()))
    elif p > 0:
        out.update(seconds_per_frame=N_PARTICLES / p * per_draw, kind="extrapolated")
    else:
        out.update(seconds_per_frame=N_PARTICLES / (3.0 / draws) * per_draw, kind="lower bound")
    return out


def ik_seconds(repeats: int = 7) -> float:
    """Median seconds to draw 200 manifold particles (vMF κ = 1000) for the 5 outdoor sensors,
    float64, timed as ``scripts/bench_ik.py`` times them."""
    mm, q, x_a0 = bench_ik.setup(torch.float64)
    xa = bench_ik.particles(mm, x_a0, N_PARTICLES)
    gen = torch.Generator().manual_seed(0)
    return bench_ik.time_median(lambda: mm.sample_manifold(xa, q, "vmf", 1000.0, generator=gen), repeats)[0]


def plot(rows: list[dict], ik_s: float, path: Path) -> None:
    """Fig. 5.15b: seconds per frame vs constrained DoF, log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.3))
    for sigma in sorted({r["sigma"] for r in rows}):
        rs = [r for r in rows if r["sigma"] == sigma]
        ax.semilogy([r["constrained_dof"] for r in rs], [r["seconds_per_frame"] for r in rs], "o-",
                    label=f"RS, σ = {sigma:g} rad")
    for r in rows:
        if r["kind"] != "measured":
            ax.annotate(r["kind"], (r["constrained_dof"], r["seconds_per_frame"]), fontsize=7,
                        textcoords="offset points", xytext=(-20, 6))
    ax.semilogy([15], [ik_s], "s", color="black", label="IK sampling (ours)")
    ax.set_xlabel("constrained DoF")
    ax.set_ylabel("seconds per frame (200 particles)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fmt_s(s: float) -> str:
    if s >= 3600:
        return f"{s / 3600:,.1f} h"
    if s >= 60:
        return f"{s / 60:.1f} min"
    return f"{s:.3g} s"


def run(sensors=(1, 2, 3, 4, 5), sigmas=(0.1, 0.2), sigma_t=0.02, max_draws=2_000_000, budget=30.0,
        tol=10.0, kappa=1000.0):
    """All rows (every σ × sensor count) and the IK time: ``(rows, ik_seconds)``."""
    rows = [measure(k, s, sigma_t, max_draws, budget, tol, kappa) for s in sigmas for k in sensors]
    return rows, ik_seconds()


def markdown(rows, ik_s, command: str, sigma_t: float, kappa: float) -> str:
    """The BENCHMARKS.md section."""
    lines = ["| σ (rad) | constrained DoF | acceptance p | RS s/frame | kind | IK sampling s/frame "
             "| RS / IK | command |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['sigma']:g} | {r['constrained_dof']} | {r['acceptance']:.2e} "
                     f"({r['accepted_draws']:,} of "
                     f"{r['draws']:,}) | {_fmt_s(r['seconds_per_frame'])} | {r['kind']} | "
                     f"{ik_s * 1e3:.1f} ms | {r['seconds_per_frame'] / ik_s:,.0f}× | `{command}` |")
    return ("\n".join(lines) + f"\n\n200 particles per frame, image likelihood excluded (as in the thesis). "
            f"RS proposal: Gaussian around a pose, σ rad per angle, {sigma_t} m on the root "
            f"translation; measurements with vMF noise κ = {kappa:g}; tolerance 10° per sensor; sensors "
            "in the order pelvis/back, forearms, shins. "
            "IK sampling: 200 particles on the 15-DoF sensor manifold with vMF noise (κ = 1000), one "
            "thread. Thesis (Fig. 5.15b): RS up to 100 min per frame at 15 DoF, IK sampling 0.016 s.")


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
    argv_list = list(argv if argv is not None else sys.argv[1:])
    for flag in ("--write", "--plot"):
        if flag in argv_list:
            i = argv_list.index(flag)
            del argv_list[i:i + 2]
    command = ("python scripts/bench_rejection.py " + " ".join(argv_list)).strip()
    rows, ik_s = run(args.sensors, args.sigma, args.sigma_t, args.max_draws, args.budget, kappa=args.kappa)
    md = markdown(rows, ik_s, command, args.sigma_t, args.kappa)
    print(md)
    if args.plot:
        plot(rows, ik_s, args.plot)
    if args.write:
        update_benchmarks_section(args.write, TITLE, md)
    return 0 if all(math.isfinite(r["seconds_per_frame"]) for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
