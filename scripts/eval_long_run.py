"""Long run and determinism of the local hybrid tracker (issue #9).

    python scripts/eval_long_run.py --out DIR [--frames 10000] [--every 500] [--write RESULTS.md]
    python scripts/eval_long_run.py --out DIR --reference 600

Long run: a ``--frames``-frame procedural ``turning`` walk (a circle of radius
1.5 m, so the body stays inside the ring of cameras) tracked by ``lht`` in one
``track()`` call with cheap settings (``CHEAP``: the 8 indoor-rig cameras at
``--size`` images, few contour points and iterations). Silhouettes are rendered
lazily, frame by frame, when the tracker reads them, so the sequence needs no
memory for its masks; the IMU stream (``IMURig.thesis_indoor``,
``IMUNoise.indoor``) is simulated up front (``T × 5 × 4`` floats). Every
``--every`` frames the process's resident set size (psutil if installed, else
``/proc/self/statm``) and the number of live Python objects are recorded: the
growth after a warm-up and a least-squares slope (MB per 1,000 frames).

Determinism: the first ``--repeat`` frames are built and tracked twice from
scratch with the same seeds (lht, and ikst with few particles), and the poses
compared bit for bit; also against the first frames of the long run (tracking
is causal, so they must agree), and against a run with another seed (which
must differ, so the comparison can fail). Writes summary.json, rss.png.
``--reference N`` instead tracks the first N frames with the full configs/lht.yaml
at 320×240 (reference.json), to tell drift of the cheap settings from drift of the tracker.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import time
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace

import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.render import render_silhouettes
from posenet_hybrid.data.rigs import indoor_rig
from posenet_hybrid.data.types import Sequence
from posenet_hybrid.evaluation.benchmarks import update_benchmarks_section
from posenet_hybrid.evaluation.metrics import mpjpe
from posenet_hybrid.evaluation.report import pyplot, save_figure, sensor_errors
from posenet_hybrid.evaluation.runner import run_experiment
from posenet_hybrid.geometry.camera import CameraRig
from posenet_hybrid.sensors.imu import IMUData, IMUNoise, IMURig, simulate_imu

CHEAP = {"lht": {"per_camera": 12, "samples": 500, "icp_rounds": 1, "lm_iterations": 2,
                 "jacobian": "analytic"},
         "ikst": {"n_particles": 20, "n_layers": 3, "samples": 150}}
"""Tracker overrides (on top of configs/*.yaml) of the long run and the determinism runs."""
BLOCK = 1000
"""Frames per block of the error-over-time table."""
CAMERAS = tuple(range(8))
"""Cameras of the indoor rig that are kept: all 8, at small images (the whole body is inside each in
64–78 % of the frames of the circle walk, partly outside otherwise)."""


def rss_mb() -> float:
    """Current resident set size of this process in MiB (psutil, else /proc/self/statm)."""
    try:
        import psutil

        return psutil.Process().memory_info().rss / 2**20
    except ImportError:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class LazySilhouettes:
    """``(T, C, H, W)`` bool silhouettes rendered when frame ``t`` is read; calls ``hook(t)``."""

    def __init__(self, mesh: BodyMesh, poses: torch.Tensor, rig: CameraRig, hook=None):
        self.mesh, self.poses, self.rig, self.hook = mesh, poses, rig, hook
        self.shape = (poses.shape[0], len(rig), rig.heights[0], rig.widths[0])

    def dim(self) -> int:
        return len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, t: int) -> torch.Tensor:
        if self.hook is not None:
            self.hook(int(t))
        with torch.no_grad():
            v = self.mesh.posed_vertices(self.poses[t:t + 1].to(self.mesh.vertices.dtype),
                                         skinning=True)
        return render_silhouettes(v, self.mesh.faces, self.rig, cull_backfaces=True)[0]


@dataclass(kw_only=True)
class LongRunSequence(Sequence):
    """A :class:`Sequence` with lazy silhouettes and the truth beside it (``ground_truth.poses
    (T, D)`` and ``ground_truth.joints (T, J, 3)``, what the evaluation reads); the trackers get
    :meth:`Sequence.observed` of it."""

    ground_truth: SimpleNamespace


TURN_PERIOD_FRAMES = 419
"""Frames of one full circle of the procedural ``turning`` walk (yaw rate 0.6 rad/s at 40 fps)."""


def cheap_sequence(T: int, size: tuple[int, int], seed: int, hook=None, outdoor_rig=False):
    """A procedural indoor-like :class:`LongRunSequence` of ``T`` frames.

    ``silhouettes`` (lazy), ``imu`` (tracking sensors, noisy), ``ground_truth`` (``poses (T, 31)``,
    ``joints (T, J, 3)``),
    ``skeleton``, ``cameras``, ``rig``, ``fps``, ``start_pose`` (the truth of frame 0). The camera
    ring is centred on the circle the body walks (from its first full circle, so it does not
    depend on ``T``). IMUs: ``IMURig.thesis_indoor`` (or ``thesis_outdoor``, which ikst needs)
    with ``IMUNoise.indoor``.
    """
    fps = 40.0
    n = max(T + 1, TURN_PERIOD_FRAMES)
    motion = procedural_motion("turning", n / fps, fps)
    skel = motion.skeleton
    poses = motion.poses[:T + 1]
    chain = KinematicChain(skel, torch.float64)
    with torch.no_grad():
        centre = chain.joint_positions(motion.poses[:TURN_PERIOD_FRAMES])[:, 0, :2].mean(0)
    full = indoor_rig(image_size=size, seed=seed, centre=(float(centre[0]), float(centre[1]), 0.0))
    rig = CameraRig.from_cameras([full[i] for i in CAMERAS])
    imu_rig = IMURig.thesis_outdoor() if outdoor_rig else IMURig.thesis_indoor()
    sim = simulate_imu(Motion(skel, poses, fps, "turning"), imu_rig, IMUNoise.indoor(seed=seed),
                       chain=chain)
    tr = sim.select(imu_rig.names("tracking"))
    imu = IMUData(tr.quats[:T], tr.accel[:T], fps, tr.names)  # no truth, as the tracker sees it
    mesh = BodyMesh(skel)
    return LongRunSequence(cameras=rig, silhouettes=LazySilhouettes(mesh, poses[:T], rig, hook), imu=imu,
                           rig=imu_rig, skeleton=skel, fps=fps, start_pose=poses[0], name="turning",
                           ground_truth=_truth(chain, poses[:T]))


def _truth(chain: KinematicChain, poses: torch.Tensor) -> SimpleNamespace:
    with torch.no_grad():
        return SimpleNamespace(poses=poses, joints=chain.joint_positions(poses.double()))


def prefix(seq, n: int):
    """The first ``n`` frames of a :func:`cheap_sequence` (the same data, no hook)."""
    s = seq.silhouettes
    imu = seq.imu
    return replace(seq, silhouettes=LazySilhouettes(s.mesh, s.poses[:n], s.rig),
                   imu=IMUData(imu.quats[:n], imu.accel[:n], imu.fps, imu.names),
                   ground_truth=SimpleNamespace(poses=seq.ground_truth.poses[:n],
                                                joints=seq.ground_truth.joints[:n]))


def track(name: str, seq, cfg: dict):
    """The runner's :class:`~posenet_hybrid.evaluation.runner.Run` of tracker ``name`` on ``seq``."""
    return run_experiment([seq], [name], configs={name: cfg}, progress=False).runs[0]


def configs():
    from posenet_hybrid.settings import resolve
    from posenet_hybrid.tracking.local import LHTConfig
    from posenet_hybrid.tracking.sampling import IKSTConfig

    classes = {"lht": LHTConfig, "ikst": IKSTConfig}
    return {n: resolve(classes[n], f"configs/{n}.yaml", CHEAP[n]).to_dict() for n in CHEAP}


def error_blocks(seq, poses: torch.Tensor, block: int) -> list[dict]:
    """Mean d_ang (tracking sensors, degrees) and MPJPE (mm) per ``block`` frames."""
    T = poses.shape[0]
    e = sensor_errors(seq, poses).mean(1)  # (T,) degrees
    chain = KinematicChain(seq.skeleton, torch.float64)
    out = []
    for a in range(0, T, block):
        b = min(a + block, T)
        with torch.no_grad():
            j = mpjpe(chain.joint_positions(poses[a:b]), chain.joint_positions(seq.ground_truth.poses[a:b]))
        out.append({"frames": [a, b], "mean_deg": float(e[max(a, 1):b].mean()), "mpjpe_mm": float(j)})
    return out


def reference(T: int, seed: int, out: Path) -> None:
    """The first ``T`` frames with the full configs/lht.yaml at 320×240 (is the drift the settings'?)."""
    from posenet_hybrid.settings import resolve
    from posenet_hybrid.tracking.local import LHTConfig

    seq = cheap_sequence(T, (320, 240), seed)
    cfg = resolve(LHTConfig, "configs/lht.yaml").to_dict()
    c0 = time.process_time()
    res = track("lht", seq, cfg).result
    r = {"frames": T, "image_size": [320, 240], "cameras": list(CAMERAS), "config": cfg,
         "cpu_s": time.process_time() - c0, "finite": bool(torch.isfinite(res.poses_all).all()),
         "blocks": error_blocks(seq, res.poses, 100)}
    (out / "reference.json").write_text(json.dumps(r, indent=1))
    print(f"full configs/lht.yaml, {T} frames at 320×240, CPU {r['cpu_s']:.0f} s; per 100 frames "
          "(d_ang ° / MPJPE mm): " + ", ".join(f"{b['mean_deg']:.0f}/{b['mpjpe_mm']:.0f}"
                                                for b in r["blocks"]))


def long_run(T: int, every: int, size, seed: int) -> dict:
    samples = []
    t0, c0 = time.perf_counter(), time.process_time()

    def hook(t):
        if t % every == 0 or t == T - 1:
            gc.collect()
            samples.append({"frame": t, "rss_mb": rss_mb(), "objects": len(gc.get_objects()),
                            "seconds": time.perf_counter() - t0,
                            "cpu_s": time.process_time() - c0})

    seq = cheap_sequence(T, size, seed, hook)
    run = track("lht", seq, configs()["lht"])
    res, m = run.result, run.metrics
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finite = bool(torch.isfinite(res.poses_all).all())
    return {"samples": samples, "blocks": error_blocks(seq, res.poses, BLOCK), "poses": res.poses,
            "wall_s": wall, "cpu_s": cpu, "finite": finite,
            "mean_deg": m["mean_deg"], "mpjpe_mm": m["mpjpe_mm"], "fps": res.fps,
            "flagged": int(res.flagged.sum()), "peak_rss_mb": resource.getrusage(
                resource.RUSAGE_SELF).ru_maxrss / 1024}


def growth(samples: list[dict], warmup: int) -> dict:
    """RSS and object-count growth after ``warmup`` frames; slope by least squares."""
    s = [x for x in samples if x["frame"] >= warmup] or samples
    f = torch.tensor([x["frame"] for x in s], dtype=torch.float64)
    r = torch.tensor([x["rss_mb"] for x in s], dtype=torch.float64)
    slope = 0.0
    if len(s) > 1:
        A = torch.stack([f, torch.ones_like(f)], 1)
        slope = float(torch.linalg.lstsq(A, r[:, None]).solution[0, 0]) * 1000
    return {"from_frame": s[0]["frame"], "to_frame": s[-1]["frame"],
            "rss_start_mb": s[0]["rss_mb"], "rss_end_mb": s[-1]["rss_mb"],
            "rss_growth_mb": s[-1]["rss_mb"] - s[0]["rss_mb"], "rss_max_mb": float(r.max()),
            "slope_mb_per_1000_frames": slope,
            "objects_start": s[0]["objects"], "objects_end": s[-1]["objects"]}


def determinism(T: int, n: int, size, seed: int, long_poses: torch.Tensor | None) -> dict:
    """lht and ikst on the first ``n`` frames of the ``T``-frame sequence: twice with the same
    seeds (everything rebuilt), once with tracker seed + 1."""
    cfg = configs()
    out = {"frames": n}
    for name in ("lht", "ikst"):
        runs = []
        for s in (seed, seed, seed + 1):
            seq = prefix(cheap_sequence(T, size, seed, outdoor_rig=name == "ikst"), n)
            c = {**cfg[name], "seed": s}
            runs.append(track(name, seq, c).result.poses_all)
        a, b, other = runs
        out[name] = {"identical": bool(torch.equal(a, b)),
                     "max_abs_diff": float((a - b).abs().max()),
                     "other_seed_differs": not bool(torch.equal(a, other)),
                     "other_seed_max_abs_diff": float((a - other).abs().max())}
        if name == "lht" and long_poses is not None:
            out[name]["equals_long_run_prefix"] = bool(torch.equal(a[:, 0], long_poses[:n]))
    return out


def plot(samples, path: Path):
    """RSS and live Python objects vs frame."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot([x["frame"] for x in samples], [x["rss_mb"] for x in samples], "o-", ms=3)
    ax.set_xlabel("frame")
    ax.set_ylabel("RSS (MiB)")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot([x["frame"] for x in samples], [x["objects"] for x in samples], color="C1", lw=1)
    ax2.set_ylabel("live Python objects", color="C1")
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--every", type=int, default=500, help="RSS sample interval (frames)")
    ap.add_argument("--warmup", type=int, default=1000, help="frames before growth is measured")
    ap.add_argument("--repeat", type=int, default=200, help="frames of the determinism runs")
    ap.add_argument("--size", type=int, nargs=2, default=[120, 90], metavar=("W", "H"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--write", type=Path, help="update the '## Long run' section of this file")
    ap.add_argument("--reference", type=int, default=0, metavar="N",
                    help="only track the first N frames with the full configs/lht.yaml at 320×240")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.reference:
        return reference(args.reference, args.seed, args.out)
    size = tuple(args.size)
    lr = long_run(args.frames, args.every, size, args.seed)
    g = growth(lr["samples"], args.warmup)
    det = determinism(args.frames, min(args.repeat, args.frames), size, args.seed, lr["poses"])
    summary = {"frames": args.frames, "every": args.every, "warmup": args.warmup,
               "settings": {"cameras": list(CAMERAS), "image_size": list(size), **CHEAP},
               "long_run": {k: v for k, v in lr.items() if k != "poses"}, "growth": g,
               "determinism": det}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    plot(lr["samples"], args.out / "rss.png")
    cmd = (f"python scripts/eval_long_run.py --out {args.out} --frames {args.frames} "
           f"--every {args.every}")
    dl, di = det["lht"], det["ikst"]
    md = (f"Command: `{cmd}`\n\n"
          f"{args.frames} frames of the procedural `turning` walk (40 fps), tracked by lht in one "
          f"`track()` call: indoor-rig cameras {list(CAMERAS)} shrunk to {size[0]}×{size[1]} px, 5 IMUs "
          f"(`thesis_indoor`, κ = 10,000, random mounting), lht {CHEAP['lht']} on configs/lht.yaml; "
          "silhouettes "
          f"rendered lazily as the tracker reads them. CPU {lr['cpu_s']:.0f} s, wall "
          f"{lr['wall_s']:.0f} s on the shared 2-core machine ({args.frames / lr['cpu_s']:.1f} "
          f"frames per CPU second incl. rendering, 1 thread); all poses finite: "
          f"{lr['finite']}; error {lr['mean_deg']:.1f}° d_ang, MPJPE {lr['mpjpe_mm']:.0f} mm. "
          f"Per {BLOCK} frames (d_ang ° / MPJPE mm): "
          + ", ".join(f"{b['mean_deg']:.0f}/{b['mpjpe_mm']:.0f}" for b in lr["blocks"]) + ".\n\n"
          f"Memory (RSS via {'psutil' if _has_psutil() else '/proc/self/statm'}, every "
          f"{args.every} frames): {g['rss_start_mb']:.1f} MiB at frame {g['from_frame']} → "
          f"{g['rss_end_mb']:.1f} MiB at frame {g['to_frame']} (growth {g['rss_growth_mb']:+.1f} MiB, "
          f"slope {g['slope_mb_per_1000_frames']:+.2f} MiB per 1,000 frames, peak RSS "
          f"{lr['peak_rss_mb']:.0f} MiB); live Python objects {g['objects_start']} → "
          f"{g['objects_end']}. Figure: `rss.png`.\n\n"
          f"Determinism ({det['frames']} frames, sequence and tracker built twice from scratch, "
          f"same seeds): lht bit-identical **{dl['identical']}** (and equal to the long run's "
          f"first {det['frames']} frames: {dl.get('equals_long_run_prefix')}); ikst "
          f"({CHEAP['ikst']}, `thesis_outdoor` IMUs) bit-identical **{di['identical']}**. With tracker "
          "seed + 1 the poses "
          f"differ (max |Δ| lht {dl['other_seed_max_abs_diff']:.2g}, ikst "
          f"{di['other_seed_max_abs_diff']:.2g}), so the comparison can fail.\n")
    (args.out / "summary.md").write_text(md)
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Long run", md, record_machine=False)
    assert lr["finite"] and dl["identical"] and di["identical"], "long run or determinism failed"


def _has_psutil() -> bool:
    try:
        import psutil  # noqa: F401

        return True
    except ImportError:
        return False


if __name__ == "__main__":
    main()
