"""Rejection sampling (RS) vs IK manifold sampling: time per frame vs constrained DoF (thesis Fig. 5.15b).

Per frame both draw 200 particles that satisfy the sensors (image likelihood excluded,
as in the thesis). RS proposes full 31-DoF poses from a Gaussian around a pose
(``sigma`` rad on every joint angle and the root rotation, ``sigma_t`` m on the root
translation: a dynamic prior) and accepts a pose when each of the first ``k`` sensors of
the outdoor rig (pelvis/back, forearms, shins; 3 DoF each) is within ``tol`` degrees of its
measurement: the sensor orientation at the centre pose with the outdoor sensor noise
(vMF, κ = 1000, BENCHMARK.md), as the tracker meets it. Its acceptance probability ``p_k``
is measured with up to ``max_draws`` batched proposals
(:func:`~posenet_hybrid.tracking.baselines.rejection_sample` finds 200 accepted ones when
that takes less than ``budget`` s); time per frame = 200 / p_k × seconds per proposal —
measured where RS finished, extrapolated from ``p_k`` otherwise, and a lower bound
(p_k < 3 / draws, 95 %) when not one proposal was accepted. IK sampling draws the 200
particles directly with :meth:`ManifoldMap.sample_manifold` (vMF κ = 1000) for the same
sensors (all 5: 15 constrained DoF).

Used by ``scripts/bench_rejection.py`` (BENCHMARKS.md) and ``scripts/eval_ik_tracker.py``
(Fig. 5.15b); :func:`ik_setup` and :func:`ik_particles` are also the setup of
``scripts/bench_ik.py``.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from ..body.kinematics import KinematicChain
from ..body.presets import thesis31
from ..geometry import quaternion
from ..sensors.imu import IMURig, sensor_orientations
from ..tracking.baselines import accept_within, rejection_sample, sensor_angle_errors
from ..tracking.manifold import ManifoldMap, perturb_sensors
from .benchmarks import fmt_seconds, median_times
from .report import pyplot, save_figure

__all__ = ["N_PARTICLES", "centre_pose", "ik_particles", "ik_seconds", "ik_setup", "measure_rejection",
           "plot_rejection_vs_ik", "rejection_markdown", "rejection_vs_ik"]

N_PARTICLES = 200
"""Particles per frame (the thesis' outdoor tracker)."""


def ik_setup(dtype: torch.dtype, seed: int = 0) -> tuple[ManifoldMap, torch.Tensor, torch.Tensor]:
    """The manifold map of ``thesis31`` with the outdoor rig, one frame of sensor quaternions
    ``(S, 4)`` (w, x, y, z) and the manifold coordinates ``(1, 16)`` of a random pose inside the
    joint limits to draw particles around."""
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


def ik_particles(mm: ManifoldMap, x_a0: torch.Tensor, B: int, seed: int = 1) -> torch.Tensor:
    """``B`` manifold coordinates ``(B, 16)`` diffused around ``x_a0`` (as an annealing step would)."""
    g = torch.Generator().manual_seed(seed)
    return x_a0 + 0.05 * torch.randn(B, mm.active_dim, generator=g, dtype=x_a0.dtype)


def centre_pose(seed: int = 0) -> torch.Tensor:
    """A pose inside the joint limits ``(1, 31)`` (root at the origin, small root rotation)."""
    sk = thesis31()
    g = torch.Generator().manual_seed(seed)
    lo, hi = (v.clone() for v in sk.limits(torch.float64))
    lo[:6], hi[:6] = -0.3, 0.3
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    return mid + 0.5 * half * (2 * torch.rand(1, sk.pose_dim, generator=g, dtype=torch.float64) - 1)


def measure_rejection(k: int, sigma: float, sigma_t: float, max_draws: int, budget: float, tol: float,
                      kappa: float = 1000.0, seed: int = 0, batch: int = 50_000) -> dict:
    """RS for the first ``k`` outdoor sensors: acceptance, seconds per proposal, seconds per frame.

    Returns a row: ``sensors``, ``constrained_dof`` (3k), ``sigma``, ``draws``,
    ``accepted_draws``, ``acceptance``, ``seconds_per_proposal``, ``seconds_per_frame`` and
    ``kind`` ("measured", "extrapolated" or "lower bound"; "measured" adds ``all_accepted``).
    """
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
    draws, hits, t_batch = 0, 0, 0.0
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
    mm, q, x_a0 = ik_setup(torch.float64)
    xa = ik_particles(mm, x_a0, N_PARTICLES)
    gen = torch.Generator().manual_seed(0)
    return median_times(lambda: mm.sample_manifold(xa, q, "vmf", 1000.0, generator=gen), repeats)[0]


def rejection_vs_ik(sensors=(1, 2, 3, 4, 5), sigmas=(0.1, 0.2), sigma_t=0.02, max_draws=2_000_000,
                    budget=30.0, tol=10.0, kappa=1000.0) -> tuple[list[dict], float]:
    """All rows (every σ × sensor count, :func:`measure_rejection`) and the IK time:
    ``(rows, ik_seconds)``."""
    rows = [measure_rejection(k, s, sigma_t, max_draws, budget, tol, kappa) for s in sigmas for k in sensors]
    return rows, ik_seconds()


def plot_rejection_vs_ik(rows: list[dict], ik_s: float, path: Path) -> Path:
    """Fig. 5.15b: seconds per frame vs constrained DoF, log scale."""
    plt = pyplot()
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
    return save_figure(fig, path)


def rejection_markdown(rows: list[dict], ik_s: float, command: str, sigma_t: float, kappa: float) -> str:
    """The BENCHMARKS.md section of :func:`rejection_vs_ik`'s rows."""
    lines = ["| σ (rad) | constrained DoF | acceptance p | RS s/frame | kind | IK sampling s/frame "
             "| RS / IK | command |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['sigma']:g} | {r['constrained_dof']} | {r['acceptance']:.2e} "
                     f"({r['accepted_draws']:,} of "
                     f"{r['draws']:,}) | {fmt_seconds(r['seconds_per_frame'])} | {r['kind']} | "
                     f"{ik_s * 1e3:.1f} ms | {r['seconds_per_frame'] / ik_s:,.0f}× | `{command}` |")
    return ("\n".join(lines) + f"\n\n200 particles per frame, image likelihood excluded (as in the thesis). "
            f"RS proposal: Gaussian around a pose, σ rad per angle, {sigma_t} m on the root "
            f"translation; measurements with vMF noise κ = {kappa:g}; tolerance 10° per sensor; sensors "
            "in the order pelvis/back, forearms, shins. "
            "IK sampling: 200 particles on the 15-DoF sensor manifold with vMF noise (κ = 1000), one "
            "thread. Thesis (Fig. 5.15b): RS up to 100 min per frame at 15 DoF, IK sampling 0.016 s.")
