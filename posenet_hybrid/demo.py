"""The demo behind ``posenet-hybrid demo``: runs on built-in procedural motion, no external data.

Procedural motions of the thesis31 body → batched forward kinematics → checks
(bone lengths, ground contact, analytic vs autograd Jacobian) → BVH per motion,
a posed mesh (GLB and PLY), a PNG figure; then synthetic indoor and outdoor
sequences of a procedural walk → the local hybrid tracker vs its video-only
version and the IK sampling tracker vs the global video-only tracker, tracked and
scored by the evaluation runner (the same path as the CLI and the scripts) → one
``report.md`` (and ``report.html`` with the figures inline and the videos playing) that
says which command made it, what each suite, tracker and number means, with the tables,
both suites' error curves, the tracked motions as BVH and labelled overlay videos (H.264
MP4 and VP9 WebM, :mod:`.evaluation.media`) of the tracked body on the silhouettes; then
a small posebit model (ch. 6) trained on rendered images of the procedural motions,
tested on other frames and views (``posebits.json``, the model in ``posebits_model/``).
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
    """Per motion a filmstrip of 6 stick figures (side view, each at its own place so none
    overlaps) above the heights of the ankles and the left wrist; at most 4 motions per row,
    one scale for every panel (equal sizes), one legend for the figure."""
    from .evaluation.report import pyplot, save_figure

    plt = pyplot()
    n = len(motions)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(2 * rows, cols, figsize=(2.9 * cols + 0.6, 3.9 * rows + 0.9),
                             squeeze=False, gridspec_kw={"height_ratios": [1.2, 1] * rows})
    step, snaps = 0.6, 5
    duration = max(float((len(m) - 1) / m.fps) for m in motions)
    top = max(float(j[..., 2].max()) for j in joints)
    lines = {}
    for k in range(rows * cols):
        ax, ah = axes[2 * (k // cols), k % cols], axes[2 * (k // cols) + 1, k % cols]
        if k >= n:
            ax.axis("off")
            ah.axis("off")
            continue
        m, j = motions[k], joints[k]
        frames = torch.linspace(0, len(m) - 1, snaps).round().long()
        for a, f in enumerate(frames):
            alpha = 0.35 + 0.65 * a / max(snaps - 1, 1)
            x0 = float(j[f, 0, 0]) - a * step     # each snapshot at its own place, time → right
            for c, p in enumerate(skel.parents):
                if p < 0:
                    continue
                seg = j[f, [p, c]]
                ax.plot(seg[:, 0] - x0, seg[:, 2], color="C0", alpha=alpha, lw=1.4)
        ax.set_xlim(-0.6, step * (snaps - 1) + 0.6)
        ax.set_ylim(-0.05, top + 0.1)
        ax.set_yticks([0, 1, 2] if top > 1.6 else [0, 1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"{m.name} ({len(m) / m.fps:.0f} s)", fontsize=11)
        ax.set_xticks([step * a for a in range(snaps)],
                      [f"{float(f) / m.fps:.1f}" for f in frames], fontsize=9)
        ax.tick_params(axis="y", labelsize=9)
        ax.set_xlabel("time of the snapshot (s)", fontsize=9)
        if k % cols == 0:
            ax.set_ylabel("height (m)", fontsize=9)
        t = torch.arange(len(m)) / m.fps
        for name, color in (("left_ankle", "C1"), ("right_ankle", "C2"), ("left_wrist", "C3")):
            lines[name] = ah.plot(t, j[:, skel.joint_index(name), 2], color=color, lw=1.3)[0]
        ah.set_box_aspect((top + 0.15) / (step * (snaps - 1) + 1.2))
        ah.set_xlim(0, duration)
        ah.set_ylim(0, top + 0.1)
        ah.tick_params(labelsize=9)
        ah.set_xlabel("time (s)", fontsize=9)
        if k % cols == 0:
            ah.set_ylabel("joint height (m)", fontsize=9)
    fig.legend(list(lines.values()), [n.replace("_", " ") for n in lines], loc="lower center",
               ncol=3, fontsize=10, frameon=False)
    fig.suptitle("Procedural motions of thesis31: side-view snapshots (above) and joint heights "
                 "(below)", fontsize=12)
    height = fig.get_figheight()
    fig.tight_layout(rect=(0, 0.45 / height, 1, 1 - 0.1 / height), h_pad=2.2)
    save_figure(fig, path, tight_layout=False)


#: the demo's two comparisons: suite → (sequence seed, the video-only baseline, the hybrid tracker)
_SUITES = {"indoor": (0, "video-local", "lht"), "outdoor": (1, "video-global", "ikst")}
#: what each tracker is, in words (the thesis' label is in tracking.registry.LABELS)
_TRACKERS = {
    "video-local": "local optimisation of one pose against the silhouettes only (the video-only "
                   "baseline of ch. 4)",
    "lht": "the local hybrid tracker: silhouette contours and the 5 IMU orientations in one "
           "Levenberg-Marquardt energy (ch. 4)",
    "video-global": "annealed particle optimisation against the silhouettes only (the video-only "
                    "global baseline of ch. 5)",
    "ikst": "the inverse-kinematics sampling tracker: annealed particles that only visit poses "
            "agreeing with the 5 IMU orientations (ch. 5)",
}
#: the suites in words (the shared synthetic benchmark protocol, version 1)
_SUITE_TEXT = {
    "indoor": "stands in for the thesis' MPI08 studio (ch. 4): 8 cameras on a ring of 4 m, "
              "320×240 px, exact calibration, exact silhouettes; 5 tracking IMUs (shins, hands, "
              "neck) with von Mises-Fisher noise κ = 10,000 (about 1.8°)",
    "outdoor": "stands in for the thesis' outdoor recordings (ch. 5): 4 irregular cameras 3–7 m "
               "away, calibration off by 0.3° and 1.5 cm, noisy silhouettes (eroded/dilated edges, "
               "holes, clutter blobs, a shadow, 2 % broken masks); 5 tracking IMUs (back, forearms, "
               "shins) with κ = 1,000 (about 5.8°), 25 ms latency, a 5° heading offset, video and "
               "IMUs one frame apart; 5 validation IMUs (chest, upper arms, thighs) that the "
               "trackers never see",
}
#: playback rate of the overlay videos (frames per second; the sequences have 40)
_VIDEO_FPS = 10.0


def _fmt(value: float, digits: int = 3) -> str:
    """``value`` with ``digits`` decimals, never ``-0.000``."""
    text = f"{value:.{digits}f}"
    return text.lstrip("-") if float(text) == 0 else text


def _tracking(out: Path, quick: bool) -> tuple[list[str], dict]:
    """Both trackers against their video-only baselines on procedural indoor/outdoor sequences,
    through the evaluation runner (:func:`~.evaluation.runner.run_experiment`)."""
    from .data.synth import make_sequence
    from .evaluation.runner import run_experiment
    from .tracking.registry import LABELS

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small batched ops: one thread is fastest on a shared CPU
    try:
        frames = 12 if quick else 40
        # the demo's sequences have silhouettes and IMUs only (no colour images, for speed): the
        # appearance term of Eq. 5.36 is off here, as it would be (with a warning) for any such sequence
        small = {"n_particles": 60 if quick else 100, "n_layers": 6 if quick else 10,
                 "appearance_weight": 0.0}
        lines = ["## Tracking: two synthetic suites, each tracker against its video-only baseline", "",
                 f"Each suite renders the built-in procedural walk ({frames} frames at 40 fps, "
                 f"{frames / 40:g} s) as the synthetic benchmark does; every tracker gets the true "
                 "pose of frame 0 and the exact body. The global trackers run with "
                 f"{small['n_particles']} particles × {small['n_layers']} annealing layers "
                 "(the benchmark runs use 200 × 15; no colour images, so no appearance term), the "
                 "local ones with their defaults.", ""]
        rows, runs = {}, []
        for suite, (seed, *trackers) in _SUITES.items():
            seq = make_sequence(procedural_motion("walking", frames / 40 + 0.2), suite, seed=seed)
            seq.name = f"{suite}_walking"
            # the local trackers with their defaults, the global ones with fewer particles
            exp = run_experiment([seq], trackers, frames=frames,
                                 configs={"video-global": small, "ikst": small})
            rows.update({f"{suite}/{r.tracker}": r.metrics for r in exp.runs})
            runs += [(suite, r) for r in exp.runs]
            which = "validation" if suite == "outdoor" else "tracking"
            curves = f"error_curves_{seq.name}.png"
            base, hybrid = trackers
            exp.plot_curves(out, curves="error_curves_{sequence}.png", histogram=None,
                            title=f"{suite} suite: {which}-sensor error per frame (lower is "
                                  f"better)\n{base} ({LABELS[base]}, video only) vs {hybrid} "
                                  f"({LABELS[hybrid]}, video + IMUs)")
            lines += [f"### {suite.capitalize()} suite", "", f"The {suite} suite {_SUITE_TEXT[suite]}.",
                      "", exp.table(average=False), "", _comment(suite, rows, base, hybrid), "",
                      f"![{suite} error curves]({curves})", ""]
        lines += _tracked_outputs(out, runs)
        lines += ["Every metric of every run: [tracking.json](tracking.json).", ""]
        return lines, rows
    finally:
        torch.set_num_threads(threads)


def _comment(suite: str, rows: dict, base: str, hybrid: str) -> str:
    """The suite's result in words, from its numbers."""
    from .evaluation.runner import headline_error
    from .tracking.registry import LABELS

    b, h = rows[f"{suite}/{base}"], rows[f"{suite}/{hybrid}"]
    eb, eh = headline_error(b)[1], headline_error(h)[1]
    B, H = LABELS[base], LABELS[hybrid]
    if suite == "indoor":
        joints = (f"MPJPE {h['mpjpe_mm']:.0f} vs {b['mpjpe_mm']:.0f} mm"
                  if h["mpjpe_mm"] <= b["mpjpe_mm"] else
                  f"but its joints are further off: MPJPE {h['mpjpe_mm']:.0f} vs {b['mpjpe_mm']:.0f} mm")
        verdict = (f"The sensors help: {H} is {eb / max(eh, 1e-9):.1f}× closer to the truth than "
                   f"{B} in the sensor orientations ({eh:.1f}° vs {eb:.1f}°), {joints}."
                   if eh < eb else
                   f"On this short walk {B} is as good as {H} ({eb:.1f}° vs {eh:.1f}°): with 8 "
                   "cameras and exact silhouettes video alone suffices for a while; the IMUs "
                   "matter for longer and harder motions.")
        return verdict + (" Indoors both are local trackers started at the truth, so neither "
                          "should lose the body.")
    lost = b.get("tau45_percent", 0.0)
    if eb > 1.5 * eh or eb > 30:
        return (f"**{B} fails outdoors**: with only 4 cameras and corrupted silhouettes (clutter "
                f"blobs and the shadow look like body parts, holes remove them) and no IMUs, its "
                f"particles settle on poses that fit the noise, so the limbs drift away from the truth: "
                f"{eb:.1f}° on the validation sensors and {b['mpjpe_mm']:.0f} mm MPJPE, "
                f"{lost:.0f} % of the frames more than 45° off. {H} samples only poses that agree "
                f"with the 5 IMU orientations, so the silhouette noise cannot pull the sensored limbs "
                f"away: {eh:.1f}° and {h['mpjpe_mm']:.0f} mm (the thesis' Fig. 5.14: P 10.8°, "
                "well below G).")
    return (f"On this short walk {B} stays near {H} ({eb:.1f}° vs {eh:.1f}° on the validation "
            f"sensors), as on real mocap over 60 frames (RESULTS.md: G 14.8°, P 13.1°; P's MPJPE is "
            f"lower on 2 of the 4 sequences).")


def _tracked_outputs(out: Path, runs: list) -> list[str]:
    """The hybrid trackers' motions as BVH and overlay videos of the tracked body on the silhouettes
    (``runs``: ``(suite, Run)`` pairs of the runner): every tracked frame, H.264 MP4 + VP9 WebM,
    labelled in the frames with the suite, the tracker and the cameras."""
    from .body.motion import Motion
    from .evaluation.media import overlay_frames, render_tracked, video_html, write_overlay_video
    from .tracking.registry import LABELS

    lines = ["### Overlay videos", "",
             "Every tracked frame of the hybrid trackers in the first four cameras: the "
             "observed silhouettes grey, the tracked body rendered on top — green where it covers "
             "the silhouette, red where it covers background (a perfect track is all green, no "
             f"grey, no red). Played at {_VIDEO_FPS:g} frames/s (the sequences have 40: a quarter "
             "of real time); the title bar gives the frame and its time in the sequence.", ""]
    for suite, run in runs:
        if run.tracker not in ("lht", "ikst"):
            continue
        seq, poses = run.sequence, run.result.poses
        stem = f"tracked_{suite}_{run.tracker}"
        write_bvh(Motion(seq.skeleton, poses, fps=seq.fps, name=stem), out / f"{stem}.bvh")
        model = render_tracked(seq, poses)
        n_cam = min(model.shape[1], 4)
        names = list(getattr(seq, "camera_names", ()) or [f"camera {c + 1}" for c in range(n_cam)])
        title = f"{suite} suite - {run.tracker} ({LABELS[run.tracker]}) on the observed silhouettes"
        cols = 2 if n_cam > 2 else n_cam
        write_overlay_video(out / f"{stem}.mp4",
                            overlay_frames(seq.silhouettes[:len(poses)], model, columns=cols),
                            min(_VIDEO_FPS, seq.fps), title=title, tile_labels=names[:n_cam],
                            grid=(-(-n_cam // cols), cols), clock_fps=seq.fps)
        lines += [video_html(out / f"{stem}.mp4", f"{suite} suite, {run.tracker} "
                             f"({LABELS[run.tracker]}), {len(poses)} frames.", out), "",
                  f"The tracked motion: [{stem}.bvh]({stem}.bvh) (thesis31 BVH, metres; every "
                  f"command that takes mocap reads it, e.g. `posenet-hybrid render-posebits "
                  f"--mocap {stem}.bvh --out DIR`).", ""]
    return lines


def _posebits(out: Path, quick: bool) -> tuple[list[str], dict]:
    """Posebits (ch. 6) on procedural motion: train a small model, test it on other frames and views.

    Training images: the 7 procedural motions at ``fps``; test images: the same motions sampled at
    0.77 × that rate (other frames), rendered with another seed (other views, colours, backgrounds).
    The motions are periodic, so test poses resemble training poses: a smoke test of the pipeline,
    not the thesis' evaluation (``scripts/eval_posebits.py`` on real mocap).
    """
    import tempfile

    import cv2

    from .posebits.definitions import FULL_POOL
    from .posebits.estimate import DETECTOR_JOINTS
    from .posebits.evaluation import camera_frame_poses, joint_errors_mm
    from .posebits.files import write_joints2d
    from .posebits.fitting import train_posebit_model
    from .posebits.imageset import load_image_set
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
            ds = load_image_set(render_posebit_images(test, Path(tmp) / "test", posebits=FULL_POOL,
                                                      per_motion=per_test, seed=1))
            images = ds.read_images()
        rep["timings_s"]["render_test"] = time.perf_counter() - t0
        jn = ds.meta["joint_names"]
        j2d = ds.joints2d[:, [jn.index(j) for j in DETECTOR_JOINTS]]
        t0 = time.perf_counter()
        est = model.estimate(images, j2d)
        t_est = time.perf_counter() - t0
        names = [p.name for p in est.posebit_defs]  # the default (soft) pipeline's posebits
        labels = ds.labels[:, [ds.names.index(n) for n in names]]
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
        rate = torch.tensor([rep["train_label_rate"][n] for n in names], dtype=torch.float64)
        const = torch.where(rate >= 0.5, labels.double().mean(0), 1 - labels.double().mean(0))
        model.save(out / "posebits_model")
        cv2.imwrite(str(out / "posebits_example.png"), cv2.cvtColor(images[0].numpy(), cv2.COLOR_RGB2BGR))
        write_joints2d(out / "posebits_example_joints.json", j2d[0])
        _plot_posebits(names, acc, const, out / "posebits_accuracy.png")
        rep["timings_s"]["total"] = time.perf_counter() - t_start
    finally:
        torch.set_num_threads(threads)
    c = rep["counts"]
    summary = {"accuracy_mean": float(acc.mean()), "accuracy_constant_mean": float(const.mean()),
               "accuracy_per_posebit": dict(zip(names, acc.tolist(), strict=True)),
               "error_mm_selected": float(err.mean()), "error_mm_no_posebits": float(err0.mean()),
               "fps": len(images) / t_est, "selected": names, "test_images": len(images),
               "train_images": c["train_images"], "database_poses": c["database_poses"],
               "train_fps": fps, "test_fps": 0.77 * fps, "timings_s": rep["timings_s"]}
    lines = ["## Posebits (ch. 6: person image → posebits → 3D pose)", "",
             f"Model: {len(names)} posebits selected by the pipeline's 3D error from the 39 of the "
             f"pool ({c['validation_images']} of its {c['train_images']} training images rendered from "
             f"the 7 procedural motions at {fps:g} fps validate the selection), one-bit SVMs on HOG + "
             f"2D-joint features, soft prior over {c['database_poses']} database poses with camera "
             f"posebits per yaw (the default pipeline), {model.n_yaw} yaws. Test: {len(images)} images "
             "of the same motions "
             f"sampled at {0.77 * fps:g} fps (other frames) with other views, colours and backgrounds; the "
             "motions are periodic, so this is a smoke test (the evaluation on real mocap is "
             "`scripts/eval_posebits.py`).", "",
             "| measure | value |", "|---|---:|",
             f"| mean test accuracy of the {len(names)} posebits | {100 * acc.mean():.1f} % "
             f"(constant answer: {100 * const.mean():.1f} %) |",
             f"| 3D error, 15 joints, selected posebits | {err.mean():.0f} mm |",
             f"| 3D error, 0 posebits (whole database) | {err0.mean():.0f} mm |",
             f"| frames/s (features + classifiers + proposals + 2D fit) | {len(images) / t_est:.0f} |", "",
             "![posebit accuracy](posebits_accuracy.png)", "",
             "The model is in [posebits_model/](posebits_model/), the numbers in "
             "[posebits.json](posebits.json); one test image and its 2D joints: "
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


def demo_command(out, quick: bool = False, device: str = "cpu", config=None, sets=()) -> str:
    """The ``posenet-hybrid demo`` command line that makes a report like this one."""
    import shlex

    words = ["posenet-hybrid", "demo", "--out", str(out)] + (["--quick"] if quick else [])
    if isinstance(config, (str, Path)):
        words += ["--config", str(config)]
    if sets:
        words += ["--set", *sets]
    if device != "cpu":
        words += ["--device", str(device)]
    return shlex.join(words)


def _preamble(command: str, quick: bool, device: str) -> list[str]:
    """What made the report, what is in it and how to read its numbers."""
    from . import __version__

    return [
        f"Made by `{command}` (posenet_hybrid {__version__}, {time.strftime('%Y-%m-%d %H:%M')}, "
        f"{'quick version, ' if quick else ''}kinematics on {device}, trackers on the CPU). "
        "Everything runs on built-in procedural motion: no data is needed.", "",
        "**What is here.** (1) The thesis' body model, thesis31 (25 bones, 31 degrees of freedom), "
        "moved through procedural motions, with checks of its kinematics. (2) Tracking: the "
        "thesis' two hybrid trackers, which combine multi-view video with 5 body-worn inertial "
        "sensors (IMUs), each against the same tracker without the sensors, on two synthetic "
        "suites. (3) Posebits: 3D pose from one image through yes/no pose questions (ch. 6).", "",
        "**The trackers** (thesis names in brackets):", "",
        *[f"- `{k}` ({lab}): {_TRACKERS[k]}." for k, lab in
          (("video-local", "L"), ("lht", "LS"), ("video-global", "G"), ("ikst", "P"))], "",
        "**The suites** follow the shared synthetic benchmark protocol of the project (version 1, "
        "`BENCHMARK.md` in the project's shared folder; its settings are repeated below), with the "
        "procedural walk instead of real motion capture: *indoor* for the local trackers L and LS, "
        "*outdoor* for the global ones G and P.", "",
        "**Reading the numbers.**", "",
        "- *error* (degrees): how far the orientation of a body-worn sensor in the tracked pose is "
        "from its orientation in the true pose, the angle between the two, averaged over sensors "
        "and frames. Indoors over the 5 tracking sensors (d_ang, Eq. 4.29); outdoors over 5 "
        "validation sensors that no tracker sees (d_quat, Eq. 5.40), so it measures the limbs "
        "between the sensors too.",
        "- *MPJPE* (mm): mean per-joint position error, the mean distance between the tracked and "
        "the true joint positions over all joints and frames.",
        "- *τ(45°)*: the share of frames more than 45° off (the body is lost there); *frames/s*: "
        "speed on this machine.",
        "- *What is good*: a few degrees and a few centimetres mean the tracked body follows the "
        "truth; tens of degrees mean limbs in the wrong place. On real mocap this project measures "
        "indoors LS 5.2° vs L 30.4° (MPJPE 42 vs 67 mm; the thesis' MPI08 study: 13.5° vs 30.3°) "
        "and outdoors P 13.1° vs G 14.8° (the thesis: P 10.8°). This demo's sequences are short "
        "(a second or less), so differences are smaller than over long sequences.",
        "- The kinematics table's drift, lowest-point and Jacobian columns are *pass checks*, not "
        "measurements: bone lengths "
        "must not change while the body moves, the feet stand on the ground (lowest point 0 m) and "
        "the analytic Jacobian must equal autograd's. Values around 1e-16 are floating-point "
        "round-off, i.e. exactly right; the check passes below 1e-9.", ""]


def run_demo(out: Path | str = "runs/demo", quick: bool = False, device: str = "cpu",
             config=None, command: str | None = None) -> Path:
    """Run the demo and return the path of ``report.md``.

    Args:
        out: output directory (created).
        quick: fewer and shorter motions.
        device: torch device for the kinematics.
        config: :class:`DemoSettings`, a dict of them or a YAML file (None: the defaults).
        command: the command line named in the report (default: :func:`demo_command`).
    """
    from .body.mesh import BodyMesh

    command = command or demo_command(out, quick, device, config)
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
    lines = ["# posenet_hybrid demo", "", *_preamble(command, quick, str(device)),
             "## The body model in motion", "",
             f"Body: thesis31 ({skel.n_bones} bones, {skel.pose_dim} DoF), {len(motions)} procedural "
             f"motions at {motions[0].fps:g} fps. Forward kinematics (FK) of all frames in one "
             "batched call; bone-length drift, lowest point and the Jacobian difference are pass checks "
             "(see above).", "",
             "| motion | frames | FK of all frames (ms) | bone-length drift (m) | lowest point (m) "
             "| max abs(J_analytic − J_autograd) | checks |",
             "|---|---:|---:|---:|---:|---:|:---:|"]
    for r in rows:
        ok = (r["bone_length_drift_m"] < 1e-9 and abs(r["min_height_m"]) < 1e-6
              and r["jacobian_analytic_vs_autograd"] < 1e-9)
        lines.append(f"| {r['motion']} | {r['frames']} | {r['fk_ms_all_frames']:.2f} | "
                     f"{r['bone_length_drift_m']:.1e} | {_fmt(r['min_height_m'])} | "
                     f"{r['jacobian_analytic_vs_autograd']:.1e} | {'pass' if ok else '**fail**'} |")
    lines += ["", "![motions](motions.png)", "",
              "Files: " + ", ".join(f"[{m.name}.bvh]({m.name}.bvh)" for m in motions)
              + " (the motions, thesis31 BVH in metres), [posed_mesh.glb](posed_mesh.glb), "
              "[posed_mesh.ply](posed_mesh.ply) (the body surface at the middle frame of the first "
              "motion), [summary.json](summary.json) (this table).", ""]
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
