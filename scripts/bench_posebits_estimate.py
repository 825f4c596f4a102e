"""Speed of posebits pose estimation (§6.4, §6.8): proposals + 2D-joint likelihood per frame.

Setting of the thesis' timing (§6.8: "22 frames per second using 10 posebits, 4
mixtures and 10 code-poses per cluster", Matlab): the 10 top-ranked posebits of
Fig. 6.11, N = 4 mixture components, K = 10 code poses per class, 32 yaw
angles, i.e. 1280 hypotheses per frame. Frames are simulated from database
poses: a random yaw, an orthographic view of the 2D joints with 1 px noise, in
shuffled order, and a simulated classifier ranking (the true posebyte first,
then three with flipped bits). Timed: :func:`proposals` + :func:`estimate_pose`
batched over frames (the fit by the compiled op ``_ext/posebit_fit.cpp``, and by the eager torch
path it is tested equal to), against a Python loop over the 1280 hypotheses of each frame (same
maths, one small torch evaluation per hypothesis).

    python scripts/bench_posebits_estimate.py [--quick] [--mocap DIR] [--db CACHE]
                                              [--threads N] [--write BENCHMARKS.md]

Without ``--mocap`` the database is the built-in procedural motions (the
timing does not depend on the poses); with it, the real mocap folder.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch

from posenet_hybrid import _ext
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.data.procedural import MOTIONS, procedural_motion
from posenet_hybrid.evaluation.benchmarks import repeat_times, update_benchmarks_section
from posenet_hybrid.posebits.database import MoCapDatabase
from posenet_hybrid.posebits.definitions import THESIS_POOL
from posenet_hybrid.posebits.estimate import (
    DETECTOR_JOINTS,
    estimate_pose,
    project_hypotheses,
    rotate_yaw,
    yaw_angles,
)
from posenet_hybrid.posebits.proposals import proposals

N_MIX, K_CODES, N_YAW, N_BITS = 4, 10, 32, 10


def build_db(args) -> MoCapDatabase:
    if args.db is not None and (args.db / "meta.json").is_file():
        return MoCapDatabase.load(args.db)
    if args.mocap is not None:
        db = MoCapDatabase.from_mocap_dir(args.mocap, fps=15.0, progress=True)
    else:
        db = MoCapDatabase.from_motions([procedural_motion(k, seconds=8.0, fps=30.0)
                                         for k in MOTIONS])
    if args.db is not None:
        db.save(args.db)
    return db


def simulate(db: MoCapDatabase, bits, B: int, joint_idx, seed: int = 0):
    """Frames: 2D joints (B, J2, 2), ranked labelings (B, 4, m), scores (B, 4), truth."""
    g = torch.Generator().manual_seed(seed)
    i = torch.randint(len(db), (B,), generator=g)
    yaw = torch.randint(N_YAW, (B,), generator=g).float() * (2 * math.pi / N_YAW) + 0.03
    P = db.joints[i][:, None][:, :, joint_idx]  # (B, 1, J2, 3)
    uv, _ = project_hypotheses(P, yaw[:, None], torch.full((B,), 400.0), torch.full((B, 2), 300.0))
    m = uv[:, 0, 0] + torch.randn(B, len(joint_idx), 2, generator=g)
    m = m[:, torch.randperm(len(joint_idx), generator=g)]
    truth = db.posebits(bits)[i]
    flips = torch.rand(B, N_MIX - 1, len(bits), generator=g) < 0.15
    lab = torch.cat([truth[:, None], truth[:, None] ^ flips], 1)
    scores = torch.linspace(1.0, 0.0, N_MIX).expand(B, N_MIX).contiguous()
    return m, lab, scores, i, yaw


def pipeline(db, bits, med, m, lab, scores, model_joints):
    pr = proposals(lab, scores, db, bits, N=N_MIX, K=K_CODES, medoids=med)
    return estimate_pose(m, pr.poses, pr.weights, n_yaw=N_YAW, candidate_joints=pr.joints,
                         model_joints=model_joints), pr


def loop_baseline(db, bits, med, m, lab, scores, joint_idx):
    """The same estimate with one torch evaluation per hypothesis (candidate × yaw)."""
    pr = proposals(lab, scores, db, bits, N=N_MIX, K=K_CODES, medoids=med)
    yaws = yaw_angles(N_YAW)
    out = []
    for b in range(m.shape[0]):
        lo, hi = m[b].amin(0), m[b].amax(0)
        h_img, c_img = hi[1] - lo[1], 0.5 * (lo + hi)
        best = (-math.inf, -1, -1)
        for k in range(pr.poses.shape[1]):
            P = pr.joints[b, k][joint_idx]
            s = h_img / (P[:, 2].max() - P[:, 2].min())
            for y in range(N_YAW):
                c, sn = torch.cos(yaws[y]), torch.sin(yaws[y])
                uv = torch.stack([sn * P[:, 0] + c * P[:, 1], -P[:, 2]], -1) * s
                uv = uv - 0.5 * (uv.amax(0) + uv.amin(0)) + c_img
                E = torch.cdist(m[b], uv).square().amin(1).sum()
                score = float(-E + torch.log(pr.weights[b, k]))
                if score > best[0]:
                    best = (score, k, y)
        out.append(best)
    return out


def timeit(fn, min_time=0.5, max_reps=50) -> float:
    """Median seconds of one call (after a warm-up call)."""
    return sorted(times := repeat_times(fn, min_time, min_reps=3, max_reps=max_reps))[len(times) // 2]


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer batch sizes")
    ap.add_argument("--mocap", type=Path, help="real mocap folder (default: procedural motions)")
    ap.add_argument("--db", type=Path, help="database cache folder (loaded if present, else saved)")
    ap.add_argument("--threads", type=int, help="torch.set_num_threads (default: torch's)")
    ap.add_argument("--write", type=Path, help="update this BENCHMARKS.md section")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    db = build_db(args)
    bits = list(THESIS_POOL[:N_BITS])
    t0 = time.perf_counter()
    med = db.class_medoids(bits, K=K_CODES)
    t_med = time.perf_counter() - t0
    skel = db.skeleton
    chain = KinematicChain(skel)
    sizes = [1, 64] if args.quick else [1, 64, 256]
    rows = ["| joints (detections = model) | frames per call | batched (frames/s) | batched, eager "
            "fit (frames/s) | compiled / eager | loop over hypotheses (frames/s) | speed-up vs loop | "
            "MPJPE (mm) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for label, names in (("15 (HumanEva-like)", DETECTOR_JOINTS), ("30 (all thesis31)", None)):
        idx = list(range(skel.n_joints)) if names is None else [skel.joint_index(n) for n in names]
        m1, lab1, sc1, _, _ = simulate(db, bits, 2, idx, seed=1)
        t_loop = timeit(lambda m1=m1, lab1=lab1, sc1=sc1, idx=idx: loop_baseline(
            db, bits, med, m1, lab1, sc1, idx), min_time=0.0, max_reps=1) / 2
        for B in sizes:
            m, lab, sc, i, yaw = simulate(db, bits, B, idx, seed=B)
            with torch.no_grad():
                t = timeit(lambda m=m, lab=lab, sc=sc, names=names: pipeline(
                    db, bits, med, m, lab, sc, names))
                est, _ = pipeline(db, bits, med, m, lab, sc, names)
                with _ext.disabled():
                    t_eager = timeit(lambda m=m, lab=lab, sc=sc, names=names: pipeline(
                        db, bits, med, m, lab, sc, names))
            # 3D error after the estimated yaw vs the true pose turned by the true yaw
            gt = chain.joint_positions(rotate_yaw(db.poses[i], yaw))
            got = chain.joint_positions(est.pose)
            mpjpe = 1000 * float((gt - got)[:, idx].norm(dim=-1).mean())
            rows.append(f"| {label} | {B} | {B / t:.0f} | {B / t_eager:.0f} | {t_eager / t:.1f}× | "
                        f"{1 / t_loop:.1f} | {(B / t) * t_loop:.0f}× | {mpjpe:.0f} |")
    cmd = "python scripts/bench_posebits_estimate.py" + (" --quick" if args.quick else "") + (
        f" --mocap {args.mocap}" if args.mocap else "") + (
        f" --threads {args.threads}" if args.threads else "")
    real = any("/" in src for src in db.sources)  # from_mocap_dir keeps the file paths
    source = f"real mocap ({len(db.sources)} files)" if real else "procedural motions"
    md = "\n".join([
        f"Command: `{cmd}`",
        "",
        f"{N_BITS} posebits (top 10 of Fig. 6.11), {N_MIX} mixtures, {K_CODES} code poses, "
        f"{N_YAW} yaws = {N_MIX * K_CODES * N_YAW} hypotheses per frame; database: {source}, "
        f"{len(db)} poses, {len(med.classes)} posebyte classes (k-medoids in {t_med:.1f} s). "
        "Frames simulated from database poses (random yaw, 1 px noise, unlabelled joints; "
        "true posebyte ranked first). Goal ≥ 200 frames/s; the thesis' Matlab code ran 22 "
        "frames/s. MPJPE: estimate vs the simulated pose, 15 or 30 joints (the true pose is "
        "usually not among the code poses).",
        "",
        *rows,
    ])
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Posebits pose estimation", md)
    return md


if __name__ == "__main__":
    main()
