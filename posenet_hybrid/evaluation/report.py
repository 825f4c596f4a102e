"""Per-sequence evaluation of tracking results: metrics.json and figures (thesis Fig. 4.7, 4.9, 4.11).

Errors are measured against the noise-free ground truth (``../shared/BENCHMARK.md``):
the tracking sensors' orientations (d_ang, Eq. 4.29) for the indoor suite, the
validation sensors' (d_quat, Eq. 5.40) when the sequence has them, and MPJPE
over all joints. The first frame is excluded where it was given to the tracker as
the truth (benchmark version 1). Recordings have no ground truth: their errors are
measured against their own IMUs (the validation sensors, which no tracker reads,
and the tracking sensors' residual).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ..body.kinematics import KinematicChain
from ..errors import ConfigError
from ..geometry import quaternion
from ..sensors.imu import estimate_offsets
from .metrics import d_ang, d_quat, mpjpe, tau


def first_scored_frame(sequence) -> int:
    """Frame from which errors are counted: 1 where frame 0 was given to the tracker as the truth
    (benchmark version 1) or fixes the sensor offsets (recordings), 0 in version 2 (BENCHMARK.md)."""
    truth = getattr(sequence, "ground_truth", None)
    return 0 if truth is not None and int(sequence.meta.get("benchmark_version", 1)) >= 2 else 1


def sensor_quaternions(sequence, poses: torch.Tensor, which: str = "tracking"
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference and tracked orientations ``(T, S, 4)`` (w, x, y, z) of the sensors ``which``.

    With ground truth the bone orientations ``R_TB`` of the truth and of ``poses (T, D)``
    (the angle between ``R_TB R_BS`` and ``R̂_TB R_BS`` does not depend on ``R_BS``,
    §2.1.7). Without, the measured orientations of the sequence's IMUs (``imu`` for
    "tracking", ``validation_imu`` for "validation") and ``R̂_TB(x_t) R_BS`` with the offsets
    of Eq. 4.9 fixed at frame 0 by the tracked pose; lost samples stay NaN.
    """
    chain = KinematicChain(sequence.skeleton, torch.float64)
    T = poses.shape[0]
    bones = sequence.rig.bone_index(sequence.skeleton, which)
    R_TB = chain.bone_rotations(poses.double())[:, bones]
    truth = getattr(sequence, "ground_truth", None)
    if truth is not None:
        R_ref = chain.bone_rotations(truth.poses[:T].double())[:, bones]
        return quaternion.from_matrix(R_ref), quaternion.from_matrix(R_TB)
    stream = sequence.imu if which == "tracking" else sequence.validation_imu
    if stream is None:
        raise ConfigError(f"sequence {sequence.name!r} has no {which} IMUs to evaluate against")
    q = stream.quats[:T].double()
    return q, quaternion.from_matrix(R_TB @ estimate_offsets(q[0], R_TB[0]))


def sensor_errors(sequence, poses: torch.Tensor, which: str = "tracking") -> torch.Tensor:
    """``(T, S)`` d_ang (Eq. 4.29) in degrees between the tracked sensors ``which`` at
    ``poses (T, D)`` and the truth, or the recorded IMUs without one
    (:func:`sensor_quaternions`); NaN where a sample was lost."""
    return _angles(*sensor_quaternions(sequence, poses, which))


def _angles(q_ref: torch.Tensor, q_track: torch.Tensor) -> torch.Tensor:
    """d_ang ``(T, S)`` degrees of ``(T, S, 4)`` pairs, NaN where ``q_ref`` is a lost sample."""
    ok = torch.isfinite(q_ref).all(-1)
    e = d_ang(torch.where(ok[..., None], q_ref, q_track), q_track)
    return torch.where(ok, e, torch.full_like(e, float("nan")))


def evaluate_sequence(sequence, poses: torch.Tensor, fps: float | None = None, skeleton=None) -> dict:
    """Metrics of one tracked sequence (degrees, millimetres, percent).

    With ground truth (synthetic sequences): ``mean_deg``, ``std_deg``, ``tau45_percent``
    (tracking sensors, d_ang of Eq. 4.29), ``mpjpe_mm``, ``per_sensor``; with validation
    sensors ``validation_mean_deg`` (d_quat, Eq. 5.40), ``validation_std_deg``,
    ``validation_per_sensor``. Without ground truth (recordings) the same sensor keys,
    measured against the recorded IMUs (``against: "measured IMUs"``; no MPJPE).
    Always ``frames``, ``fps``, ``first_frame`` (the first frame counted,
    :func:`first_scored_frame`). ``skeleton``: the body the poses were tracked with (a fitted
    one; default the sequence's): MPJPE compares its joints with the true joints of the
    subject's body, so body errors count.
    """
    poses = poses.double()
    T = poses.shape[0]
    f0 = first_scored_frame(sequence)
    truth = getattr(sequence, "ground_truth", None)
    out = {"frames": T, "first_frame": f0, "fps": None if fps is None else float(fps),
           "against": "ground truth" if truth is not None else "measured IMUs"}
    if truth is not None:
        chain = KinematicChain(skeleton or sequence.skeleton, torch.float64)
        out["mpjpe_mm"] = float(mpjpe(chain.joint_positions(poses[f0:]), truth.joints[f0:T].double()))
    if sequence.rig is not None and (truth is not None or sequence.imu is not None):
        e = sensor_errors(sequence, poses)[f0:]
        names = sequence.rig.names("tracking")
        out.update(_sensor_stats(e, names, ""))
        out["tau45_percent"] = float(tau(e.nan_to_num(0.0), 45.0))
    if sequence.rig is not None and sequence.rig.validation and (
            truth is not None or sequence.validation_imu is not None):
        q_val, q_track = (q[f0:] for q in sensor_quaternions(sequence, poses, "validation"))
        out.update(_sensor_stats(_angles(q_val, q_track), sequence.rig.names("validation"), "validation_"))
        out["validation_mean_deg"] = float(d_quat(q_val, q_track))  # Eq. 5.40
    return out


def _sensor_stats(e: torch.Tensor, names, prefix: str) -> dict:
    """Mean (d_quat, Eq. 5.40, over frames and sensors), std and per-sensor stats of ``e (T, S)``
    degrees, NaN (lost samples) left out."""
    ok = ~torch.isnan(e)
    mean = lambda x: float(x[~torch.isnan(x)].mean()) if bool((~torch.isnan(x)).any()) else float("nan")
    std = lambda x: float(x[~torch.isnan(x)].std()) if int((~torch.isnan(x)).sum()) > 1 else float("nan")
    per = {n: {"mean_deg": mean(e[:, s]), "std_deg": std(e[:, s]),
               "max_deg": float(e[ok[:, s], s].max()) if bool(ok[:, s].any()) else float("nan")}
           for s, n in enumerate(names)}
    return {f"{prefix}mean_deg": mean(e), f"{prefix}std_deg": std(e), f"{prefix}per_sensor": per}


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (every figure goes to a file)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int = 90, tight_layout: bool = True, **savefig) -> Path:
    """Lay out (``tight_layout``), write ``fig`` to ``path`` as PNG at ``dpi`` and close it."""
    import matplotlib.pyplot as plt

    if tight_layout:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi, **savefig)
    plt.close(fig)
    return Path(path)


#: one colour per tracker in every figure (the thesis' red video-only, black hybrid)
TRACKER_COLORS = {"video-local": "tab:red", "lht": "black", "video-global": "tab:orange", "ikst": "tab:blue",
                  "global-sensor-cost": "tab:green", "rejection": "tab:purple", "hybrid": "tab:cyan"}


def tracker_label(name: str) -> str:
    """A tracker's name with the thesis' label where it has one: ``"lht (LS)"``, ``"ikst (P)"``."""
    from ..tracking.registry import LABELS

    return f"{name} ({LABELS[name]})" if name in LABELS else name


def plot_error_curves(curves: dict[str, torch.Tensor], sensor_names: list[str], path: Path,
                      fps: float, title: str = "", marks: dict[str, list[int]] | None = None) -> Path:
    """Error curves per sensor (Fig. 4.7 / 4.9 style): one panel per sensor, one line per tracker.

    Args:
        curves: tracker name → ``(T, S)`` errors in degrees.
        marks: tracker name → frames with events (flags, losses, recoveries), drawn as ticks
            in the tracker's colour at the top of every panel.
    """
    plt = pyplot()
    S = len(sensor_names)
    fig, axes = plt.subplots(S, 1, figsize=(8, 1.6 * S + 0.6), sharex=True, squeeze=False)
    colors = TRACKER_COLORS
    for s, ax in enumerate(axes[:, 0]):
        for k, (name, e) in enumerate(curves.items()):
            t = torch.arange(e.shape[0]) / fps
            ax.plot(t, e[:, s], color=colors.get(name, f"C{k}"), lw=1, label=tracker_label(name))
            frames = (marks or {}).get(name, [])
            if frames:
                ax.plot([f / fps for f in frames], [1.0] * len(frames), "|", color=colors.get(name, f"C{k}"),
                        ms=8, transform=ax.get_xaxis_transform(), clip_on=False)
        ax.set_ylabel(f"{sensor_names[s]}\n(deg)", fontsize=8)
        ax.set_ylim(bottom=0)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "orientation error per sensor (d_ang, Eq. 4.29)", fontsize=10)
    save_figure(fig, path)
    return path


def plot_error_histogram(errors: dict[str, torch.Tensor], path: Path, bins: int = 36) -> Path:
    """Normalised histogram of all sensor errors per tracker (Fig. 4.11 style)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    colors = TRACKER_COLORS
    for k, (name, e) in enumerate(errors.items()):
        e = e.flatten()
        ax.hist(e[~torch.isnan(e)].numpy(), bins=bins, range=(0, 180), density=True, histtype="step",
                lw=1.5, color=colors.get(name, f"C{k}"), label=tracker_label(name))
    ax.set_xlabel("orientation error (deg)")
    ax.set_ylabel("normalised frequency")
    ax.set_yscale("log")
    ax.legend()
    save_figure(fig, path)
    return path


def write_metrics(metrics: dict, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "metrics.json"
    path.write_text(json.dumps(metrics, indent=2))
    return path
