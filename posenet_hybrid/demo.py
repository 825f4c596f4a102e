"""The demo behind ``posenet-hybrid demo``: runs on built-in procedural motion, no external data.

Procedural motions of the thesis31 body → batched forward kinematics → checks
(bone lengths, ground contact, analytic vs autograd Jacobian) → BVH per motion,
a posed mesh (GLB and PLY), a PNG figure; then synthetic indoor and outdoor
sequences of a procedural walk → the local hybrid tracker vs its video-only
version and the IK sampling tracker vs the global video-only tracker, tracked and
scored by the evaluation runner (the same path as the CLI and the scripts) → one
``report.md`` (and ``report.html`` with the figures inline) with the tables and error
curves, the tracked motions as BVH and overlay videos (MP4) of the tracked body on
the silhouettes; then a small posebit model (ch. 6) trained on rendered images of the
procedural motions, tested on other frames and views (``posebits.json``, the model in
``posebits_model/``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import torch

from .body.formats import write_bvh
from .body.kinematics import KinematicChain
from .body.presets import thesis31
from .data.procedural import MOTIONS, procedural_motion
from .errors import ConfigError
from .settings import YAMLSettings


def _progress(iterable, desc: str):
    try:
        from tqdm import tqdm

        return tqdm(iterable, desc=desc, unit="motion")
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return iterable


def _plot(motions, joints, skel, path: Path) -> None:
    from .evaluation.report import pyplot, save_figure

    plt = pyplot()
    n = len(motions)
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 6.4), squeeze=False)
    for k, (m, j) in enumerate(zip(motions, joints, strict=True)):
        ax = axes[0, k]
        frames = torch.linspace(0, len(m) - 1, 6).round().long()
        for a, f in enumerate(frames):
            alpha = 0.25 + 0.75 * a / max(len(frames) - 1, 1)
            for c, p in enumerate(skel.parents):
                if p < 0:
                    continue
                seg = j[f, [p, c]]
                ax.plot(seg[:, 0], seg[:, 2], color="C0", alpha=alpha, lw=1.5)
        ax.set_title(m.name)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax = axes[1, k]
        t = torch.arange(len(m)) / m.fps
        for name, color in (("left_ankle", "C1"), ("right_ankle", "C2"), ("left_wrist", "C3")):
            ax.plot(t, j[:, skel.joint_index(name), 2], color=color, label=name)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("height (m)")
        if k == 0:
            ax.legend(fontsize=7)
    fig.suptitle("Procedural motions of thesis31: stick figures (side view) and joint heights")
    save_figure(fig, path)


#: the demo's two comparisons: suite → (sequence seed, the video-only baseline, the hybrid tracker)
_SUITES = {"indoor": (0, "video-local", "lht"), "outdoor": (1, "video-global", "ikst")}


def _tracking(out: Path, quick: bool) -> tuple[list[str], dict]:
    """Both trackers against their video-only baselines on procedural indoor/outdoor sequences,
    through the evaluation runner (:func:`~.evaluation.runner.run_experiment`)."""
    from .data.synth import make_sequence
    from .evaluation.runner import run_experiment

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small batched ops: one thread is fastest on a shared CPU
    try:
        frames = 12 if quick else 40
        small = {"n_particles": 60 if quick else 100, "n_layers": 6 if quick else 10}
        lines = ["## Tracking (synthetic suites of BENCHMARK.md on a procedural walk)", ""]
        rows, runs = {}, []
        for suite, (seed, *trackers) in _SUITES.items():
            seq = make_sequence(procedural_motion("walking", frames / 40 + 0.2), suite, seed=seed)
            seq.name = f"{suite}_walking"
            # the local trackers with their defaults, the global ones with fewer particles
            exp = run_experiment([seq], trackers, frames=frames,
                                 configs={"video-global": small, "ikst": small})
            lines += [f"**{suite}**", "", exp.table(average=False), ""]
            rows.update({f"{suite}/{r.tracker}": r.metrics for r in exp.runs})
            runs += [(suite, r) for r in exp.runs]
            if suite == "indoor":
                exp.plot_curves(out, curves="error_curves.png", histogram=None,
                                title="indoor: video-only (red) vs hybrid (black)")
        lines += ["Error: d_ang of the tracking sensors indoors (Eq. 4.29), d_quat of the "
                  "validation sensors outdoors (Eq. 5.40), against the noise-free truth.", "",
                  "![error curves](error_curves.png)", ""]
        lines += _tracked_outputs(out, runs)
        return lines, rows
    finally:
        torch.set_num_threads(threads)


def _tracked_outputs(out: Path, runs: list) -> list[str]:
    """The hybrid trackers' motions as BVH and overlay videos of the tracked body on the silhouettes
    (``runs``: ``(suite, Run)`` pairs of the runner)."""
    from .body.motion import Motion
    from .evaluation.media import overlay_frames, render_tracked, write_overlay_video

    files = []
    for suite, run in runs:
        if run.tracker not in ("lht", "ikst"):
            continue
        seq, poses = run.sequence, run.result.poses
        stem = f"tracked_{suite}_{run.tracker}"
        write_bvh(Motion(seq.skeleton, poses, fps=seq.fps, name=stem), out / f"{stem}.bvh")
        model = render_tracked(seq, poses)
        write_overlay_video(out / f"{stem}.mp4", overlay_frames(seq.silhouettes[:len(poses)], model), seq.fps)
        files += [f"`{stem}.bvh`", f"`{stem}.mp4`"]
    return ["Tracked motions and overlay videos (observed silhouettes grey; the tracked body green where "
            "it covers them, red where it covers background; the first four cameras): "
            + ", ".join(files) + ".", ""]


def _posebits(out: Path, quick: bool) -> tuple[list[str], dict]:
    """Posebits (ch. 6) on procedural motion: train a small model, test it on other frames and views.

    Training images: the 7 procedural motions at ``fps``; test images: the same motions sampled at
    0.77 × that rate (other frames), rendered with another seed (other views, colours, backgrounds).
    The motions are periodic, so test poses resemble training poses: a smoke test of the pipeline,
    not the thesis' evaluation (``scripts/eval_posebits.py`` on real mocap).
    """
    import tempfile

    import cv2

    from .posebits.estimate import DETECTOR_JOINTS
    from .posebits.evaluation import camera_frame_poses, joint_errors_mm
    from .posebits.files import write_joints2d
    from .posebits.imageset import load_image_set
    from .posebits.model import train_posebit_model
    from .posebits.render import render_posebit_images

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    t_start = time.perf_counter()
    try:
        fps, per, per_test = (20.0, 30, 6) if quick else (30.0, 80, 20)
        train = [procedural_motion(k, seconds=4.0, fps=fps) for k in MOTIONS]
        test = [procedural_motion(k, seconds=4.0, fps=0.77 * fps) for k in MOTIONS]
        for m in test:
            m.name = f"{m.name}_test"
        model, rep = train_posebit_model(train, list(MOTIONS), n_select=10, per_motion=per, seed=0,
                                         progress=False)
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            ds = load_image_set(render_posebit_images(test, Path(tmp) / "test", per_motion=per_test, seed=1))
            images = ds.read_images()
        rep["timings_s"]["render_test"] = time.perf_counter() - t0
        jn = ds.meta["joint_names"]
        j2d = ds.joints2d[:, [jn.index(j) for j in DETECTOR_JOINTS]]
        labels = ds.labels[:, [ds.names.index(n) for n in model.names]]
        t0 = time.perf_counter()
        est = model.estimate(images, j2d)
        t_est = time.perf_counter() - t0
        t0 = time.perf_counter()
        pose0, _, _ = model.estimate_without_posebits(j2d)
        rep["timings_s"].update(estimate_test=t_est, whole_database=time.perf_counter() - t0)
        skel = model.database.skeleton
        motion = {m.name: m for m in test}
        truth = torch.stack([motion[s].poses[f] for s, f in zip(ds.meta["sources"], ds.meta["frames"],
                                                                strict=True)])
        gt = camera_frame_poses(truth, torch.tensor(ds.meta["yaw"], dtype=torch.float64), skel)
        chain = KinematicChain(skel, torch.float64)
        det = [skel.joint_index(j) for j in DETECTOR_JOINTS]
        err = joint_errors_mm(chain, est.pose.double(), gt, det)
        err0 = joint_errors_mm(chain, pose0.double(), gt, det)
        acc = (est.posebits == labels).double().mean(0)
        rate = torch.tensor([rep["train_label_rate"][n] for n in model.names], dtype=torch.float64)
        const = torch.where(rate >= 0.5, labels.double().mean(0), 1 - labels.double().mean(0))
        model.save(out / "posebits_model")
        cv2.imwrite(str(out / "posebits_example.png"), cv2.cvtColor(images[0].numpy(), cv2.COLOR_RGB2BGR))
        write_joints2d(out / "posebits_example_joints.json", j2d[0])
        _plot_posebits(model.names, acc, const, out / "posebits_accuracy.png")
        rep["timings_s"]["total"] = time.perf_counter() - t_start
    finally:
        torch.set_num_threads(threads)
    c = rep["counts"]
    summary = {"accuracy_mean": float(acc.mean()), "accuracy_constant_mean": float(const.mean()),
               "accuracy_per_posebit": dict(zip(model.names, acc.tolist(), strict=True)),
               "error_mm_selected": float(err.mean()), "error_mm_no_posebits": float(err0.mean()),
               "fps": len(images) / t_est, "selected": model.names, "test_images": len(images),
               "train_images": c["train_images"], "database_poses": c["database_poses"],
               "train_fps": fps, "test_fps": 0.77 * fps, "timings_s": rep["timings_s"]}
    lines = ["## Posebits (ch. 6: person image → posebits → 3D pose)", "",
             f"Model: {len(model.names)} posebits selected from the 30 of Fig. 6.11 "
             f"({c['validation_images']} of its {c['train_images']} training images rendered from the 7 "
             f"procedural motions at {fps:g} fps validate the selection), pairwise structural SVM on HOG, "
             f"{c['database_poses']} database poses, N = {model.n_mix}, K = {model.k_codes}, "
             f"τ = {model.tau:g}, {model.n_yaw} yaws. Test: {len(images)} images of the same motions "
             f"sampled at {0.77 * fps:g} fps (other frames) with other views, colours and backgrounds; the "
             "motions are periodic, so this is a smoke test (the evaluation on real mocap is "
             "`scripts/eval_posebits.py`).", "",
             "| measure | value |", "|---|---:|",
             f"| mean test accuracy of the {len(model.names)} posebits | {100 * acc.mean():.1f} % "
             f"(constant answer: {100 * const.mean():.1f} %) |",
             f"| 3D error, 15 joints, selected posebits | {err.mean():.0f} mm |",
             f"| 3D error, 0 posebits (whole database) | {err0.mean():.0f} mm |",
             f"| frames/s (HOG + SSVM + proposals + 2D fit) | {len(images) / t_est:.0f} |", "",
             "![posebit accuracy](posebits_accuracy.png)", "",
             "The model is in `posebits_model/`; one test image and its 2D joints: "
             f"`posenet-hybrid estimate --model {out / 'posebits_model'} --image "
             f"{out / 'posebits_example.png'} --joints {out / 'posebits_example_joints.json'}`.", ""]
    return lines, summary


def _plot_posebits(names, acc, const, path: Path) -> None:
    from .evaluation.report import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 0.25 * len(names) + 1.6))
    y = list(range(len(names)))[::-1]
    ax.barh(y, 100 * acc.numpy(), color="tab:red", label="SSVM, test images")
    ax.scatter(100 * const.numpy(), y, marker="|", c="k", s=120, label="constant (training majority)")
    ax.set_yticks(y, [f"{i + 1} {n}" for i, n in enumerate(names)], fontsize=7)
    ax.set_xlim(0, 100)
    ax.set_xlabel("accuracy (%)")
    ax.set_title("Posebit accuracy per selected posebit (selection order)", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=2)
    save_figure(fig, path, tight_layout=False, bbox_inches="tight")


@dataclass
class DemoSettings(YAMLSettings):
    """Settings of the demo (``posenet-hybrid demo --config FILE --set key=value``).

    Attributes:
        seconds: length of each procedural motion (None: 2 s with ``quick``, else 4 s).
        motions: the procedural motions to show, from :data:`~.data.procedural.MOTIONS`
            (None: the first three with ``quick``, else all).
    """

    SECTION: ClassVar[str] = "demo"

    seconds: float | None = None
    motions: list[str] | None = None

    def __post_init__(self):
        if self.motions is not None and (not isinstance(self.motions, (list, tuple))
                                         or set(self.motions) - set(MOTIONS)):
            raise ConfigError(f"motions must be a list from {list(MOTIONS)}, got {self.motions!r}")
        if self.seconds is not None and not self.seconds > 0:
            raise ConfigError(f"seconds must be a positive number, got {self.seconds!r}")


def run_demo(out: Path | str = "runs/demo", quick: bool = False, device: str = "cpu",
             config=None) -> Path:
    """Run the demo and return the path of ``report.md``.

    Args:
        out: output directory (created).
        quick: fewer and shorter motions.
        device: torch device for the kinematics.
        config: :class:`DemoSettings`, a dict of them or a YAML file (None: the defaults).
    """
    from .body.mesh import BodyMesh

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = DemoSettings.load(config)
    settings = {"seconds": cfg.seconds if cfg.seconds is not None else (2.0 if quick else 4.0),
                "motions": list(cfg.motions if cfg.motions is not None
                                else (MOTIONS[:3] if quick else MOTIONS))}
    skel = thesis31()
    chain = KinematicChain(skel, dtype=torch.float64).to(device)
    rows, motions, joints = [], [], []
    for kind in _progress(settings["motions"], "motions"):
        m = procedural_motion(kind, seconds=float(settings["seconds"]))
        x = m.poses.to(device)
        t0 = time.perf_counter()
        with torch.no_grad():
            j = chain.joint_positions(x)
        fk_ms = 1e3 * (time.perf_counter() - t0)
        lengths = (j[:, 1:] - j[:, list(skel.parents[1:])]).norm(dim=-1)
        drift = (lengths - lengths[0]).abs().max().item()
        pts = skel.rest_positions.to(device)
        bone = torch.tensor(skel.joint_bone, device=device)
        Ja = chain.pose_jacobian(x[:8], pts, bone)
        Jg = chain.pose_jacobian_autograd(x[:8], pts, bone)
        jac_err = (Ja - Jg).abs().max().item()
        write_bvh(m, out / f"{kind}.bvh")
        rows.append({"motion": kind, "frames": len(m), "fps": m.fps,
                     "fk_ms_all_frames": round(fk_ms, 3),
                     "bone_length_drift_m": drift,
                     "min_height_m": j[..., 2].min().item(),
                     "jacobian_analytic_vs_autograd": jac_err})
        motions.append(m)
        joints.append(j.cpu())
    mesh = BodyMesh(skel)
    mid = motions[0].poses[len(motions[0]) // 2]
    mesh.export(mid, out / "posed_mesh.glb")
    mesh.export(mid, out / "posed_mesh.ply")
    _plot(motions, joints, skel, out / "motions.png")
    (out / "summary.json").write_text(json.dumps(rows, indent=2))
    lines = ["# posenet_hybrid demo", "",
             f"Body: thesis31 ({skel.n_bones} bones, {skel.pose_dim} DoF); device {device}.", "",
             "| motion | frames | FK of all frames (ms) | bone-length drift (m) | lowest point (m) "
             "| max abs(J_analytic − J_autograd) |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['motion']} | {r['frames']} | {r['fk_ms_all_frames']:.2f} | "
                     f"{r['bone_length_drift_m']:.1e} | {r['min_height_m']:.3f} | "
                     f"{r['jacobian_analytic_vs_autograd']:.1e} |")
    lines += ["", "![motions](motions.png)", "",
              "Files: " + ", ".join(f"`{m.name}.bvh`" for m in motions)
              + ", `posed_mesh.glb`, `posed_mesh.ply` (mid-frame of the first motion), "
              "`summary.json`.", ""]
    track_lines, track_rows = _tracking(out, quick)
    lines += track_lines
    (out / "tracking.json").write_text(json.dumps(track_rows, indent=2))
    bit_lines, bit_summary = _posebits(out, quick)
    lines += bit_lines
    (out / "posebits.json").write_text(json.dumps(bit_summary, indent=2))
    report = out / "report.md"
    report.write_text("\n".join(lines))
    from .evaluation.media import write_html_report

    write_html_report(report)
    return report
