"""The demo behind ``posenet-hybrid demo``: runs on built-in procedural motion, no external data.

Procedural motions of the thesis31 body → batched forward kinematics → checks
(bone lengths, ground contact, analytic vs autograd Jacobian) → BVH per motion,
a posed mesh (GLB and PLY), a PNG figure; then synthetic indoor and outdoor
sequences of a procedural walk → the local hybrid tracker vs its video-only
version and the IK sampling tracker vs the global video-only tracker → one
``report.md`` (and ``report.html`` with the figures inline) with the tables and error
curves, the tracked motions as BVH and overlay videos (MP4) of the tracked body on
the silhouettes.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from .body.formats import write_bvh
from .body.kinematics import KinematicChain
from .body.presets import thesis31
from .data.procedural import MOTIONS, procedural_motion


def _progress(iterable, desc: str):
    try:
        from tqdm import tqdm

        return tqdm(iterable, desc=desc, unit="motion")
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return iterable


def _plot(motions, joints, skel, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _tracking(out: Path, quick: bool) -> tuple[list[str], dict]:
    """Both trackers against their video-only baselines on procedural indoor/outdoor sequences."""
    import torch as _torch

    from .data.synth import make_sequence
    from .evaluation.report import evaluate_sequence, plot_error_curves, sensor_errors
    from .tracking.registry import make_tracker

    threads = _torch.get_num_threads()
    _torch.set_num_threads(1)  # small batched ops: one thread is fastest on a shared CPU
    try:
        frames = 12 if quick else 40
        lines, rows = ["## Tracking (synthetic suites of BENCHMARK.md on a procedural walk)", "",
                       "| suite | tracker | frames | error (deg) | MPJPE (mm) | frames/s |",
                       "|---|---|---:|---:|---:|---:|"], {}
        indoor = make_sequence(procedural_motion("walking", frames / 40 + 0.2), "indoor", seed=0)
        outdoor = make_sequence(procedural_motion("walking", frames / 40 + 0.2), "outdoor", seed=1)
        small = {"n_particles": 60 if quick else 100, "n_layers": 6 if quick else 10}
        curves, results = {}, {}
        for suite, seq, trackers in (("indoor", indoor, ("video-local", "lht")),
                                     ("outdoor", outdoor, ("video-global", "ikst"))):
            for name in trackers:
                cfg = "configs/lht.yaml" if name in ("lht", "video-local") else small
                if isinstance(cfg, str) and not Path(cfg).exists():
                    cfg = {"jacobian": "analytic", "per_camera": 80, "icp_rounds": 3,
                           "lm_iterations": 3}
                res = make_tracker(name, seq, cfg).track(seq, frames=frames, progress=True)
                m = evaluate_sequence(seq, res.poses, res.fps)
                results[(suite, name)] = (seq, res.poses)
                err = m["validation_mean_deg"] if suite == "outdoor" else m["mean_deg"]
                rows[f"{suite}/{name}"] = m
                lines.append(f"| {suite} | {name} | {frames} | {err:.1f} | {m['mpjpe_mm']:.1f} | "
                             f"{res.fps:.2f} |")
                if suite == "indoor":
                    curves[name] = sensor_errors(seq, res.poses)
        plot_error_curves(curves, indoor.rig.names("tracking"), out / "error_curves.png", indoor.fps,
                          title="indoor: video-only (red) vs hybrid (black)")
        lines += ["", "Error: d_ang of the tracking sensors indoors (Eq. 4.29), d_quat of the "
                  "validation sensors outdoors (Eq. 5.40), against the noise-free truth.", "",
                  "![error curves](error_curves.png)", ""]
        lines += _tracked_outputs(out, results)
        return lines, rows
    finally:
        _torch.set_num_threads(threads)


def _tracked_outputs(out: Path, results: dict) -> list[str]:
    """The hybrid trackers' motions as BVH and overlay videos of the tracked body on the silhouettes."""
    from .body.motion import Motion
    from .evaluation.media import overlay_frames, render_tracked, write_overlay_video

    files = []
    for (suite, name), (seq, poses) in results.items():
        if name not in ("lht", "ikst"):
            continue
        stem = f"tracked_{suite}_{name}"
        write_bvh(Motion(seq.skeleton, poses, fps=seq.fps, name=stem), out / f"{stem}.bvh")
        model = render_tracked(seq, poses)
        write_overlay_video(out / f"{stem}.mp4", overlay_frames(seq.silhouettes[:len(poses)], model), seq.fps)
        files += [f"`{stem}.bvh`", f"`{stem}.mp4`"]
    return ["Tracked motions and overlay videos (observed silhouettes grey; the tracked body green where "
            "it covers them, red where it covers background; the first four cameras): "
            + ", ".join(files) + ".", ""]


def _read_settings(path: Path, defaults: dict) -> dict:
    """The demo's YAML settings (keys of ``defaults`` only), with errors naming the file."""
    import yaml

    from .errors import ConfigError

    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise ConfigError(f"{path}: cannot read the demo settings: {e}") from None
    if not isinstance(data, dict) or set(data) - set(defaults):
        raise ConfigError(f"{path}: expected a mapping with keys from {sorted(defaults)}, got "
                          f"{sorted(data) if isinstance(data, dict) else type(data).__name__}")
    if "motions" in data and (not isinstance(data["motions"], list)
                              or set(data["motions"]) - set(MOTIONS)):
        raise ConfigError(f"{path}: motions must be a list from {list(MOTIONS)}")
    if "seconds" in data and not (isinstance(data["seconds"], (int, float)) and data["seconds"] > 0):
        raise ConfigError(f"{path}: seconds must be a positive number")
    return data


def run_demo(out: Path | str = "runs/demo", quick: bool = False, device: str = "cpu",
             config=None) -> Path:
    """Run the demo and return the path of ``report.md``.

    Args:
        out: output directory (created).
        quick: fewer and shorter motions.
        device: torch device for the kinematics.
        config: optional YAML file overriding ``seconds`` and ``motions``.
    """
    from .body.mesh import BodyMesh

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"seconds": 2.0 if quick else 4.0,
                "motions": list(MOTIONS[:3] if quick else MOTIONS)}
    if config is not None:
        settings.update(_read_settings(Path(config), settings))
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
    report = out / "report.md"
    report.write_text("\n".join(lines))
    from .evaluation.media import write_html_report

    write_html_report(report)
    return report
