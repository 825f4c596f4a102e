"""Per-sequence evaluation of tracking results: metrics.json and figures (thesis Fig. 4.7, 4.9, 4.11).

Errors are measured against the noise-free ground truth (``../shared/BENCHMARK.md``):
the tracking sensors' orientations (d_ang, Eq. 4.29) for the indoor suite, the
validation sensors' (d_quat, Eq. 5.40) when the sequence has them, and MPJPE
over all joints. The first frame (given to the tracker) is excluded.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ..body.kinematics import KinematicChain
from .metrics import bone_orientation_errors, mpjpe, tau


def sensor_errors(sequence, poses: torch.Tensor, which: str = "tracking") -> torch.Tensor:
    """``(T, S)`` d_ang in degrees of the rig's sensors between ``poses (T, D)`` and the truth."""
    chain = KinematicChain(sequence.skeleton, torch.float64)
    T = poses.shape[0]
    bones = sequence.rig.bone_index(sequence.skeleton, which)
    return bone_orientation_errors(chain, poses.double(),
                                   sequence.ground_truth.poses[:T].double(), bones)


def evaluate_sequence(sequence, poses: torch.Tensor, fps: float | None = None) -> dict:
    """Metrics of one tracked sequence (degrees, millimetres, percent).

    Keys: ``mean_deg``, ``std_deg``, ``tau45_percent`` (tracking sensors), ``mpjpe_mm``,
    ``fps``, ``frames``, ``per_sensor``; with validation sensors also
    ``validation_mean_deg``, ``validation_std_deg``, ``validation_per_sensor``.
    """
    poses = poses.double()
    T = poses.shape[0]
    chain = KinematicChain(sequence.skeleton, torch.float64)
    e = sensor_errors(sequence, poses)[1:]
    names = sequence.rig.names("tracking")
    j = mpjpe(chain.joint_positions(poses[1:]),
              chain.joint_positions(sequence.ground_truth.poses[1:T].double()))
    out = {"frames": T, "mean_deg": float(e.mean()), "std_deg": float(e.std()),
           "tau45_percent": float(tau(e, 45.0)), "mpjpe_mm": float(j),
           "fps": None if fps is None else float(fps),
           "per_sensor": {n: {"mean_deg": float(e[:, s].mean()), "std_deg": float(e[:, s].std()),
                              "max_deg": float(e[:, s].max())} for s, n in enumerate(names)}}
    if sequence.rig.validation:
        v = sensor_errors(sequence, poses, "validation")[1:]
        out["validation_mean_deg"] = float(v.mean())
        out["validation_std_deg"] = float(v.std())
        out["validation_per_sensor"] = {
            n: {"mean_deg": float(v[:, s].mean()), "std_deg": float(v[:, s].std())}
            for s, n in enumerate(sequence.rig.names("validation"))}
    return out


def plot_error_curves(curves: dict[str, torch.Tensor], sensor_names: list[str], path: Path,
                      fps: float, title: str = "") -> Path:
    """Error curves per sensor (Fig. 4.7 / 4.9 style): one panel per sensor, one line per tracker.

    Args:
        curves: tracker name → ``(T, S)`` errors in degrees.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    S = len(sensor_names)
    fig, axes = plt.subplots(S, 1, figsize=(8, 1.6 * S + 0.6), sharex=True, squeeze=False)
    colors = {"video-local": "tab:red", "lht": "black"}
    for s, ax in enumerate(axes[:, 0]):
        for k, (name, e) in enumerate(curves.items()):
            t = torch.arange(e.shape[0]) / fps
            ax.plot(t, e[:, s], color=colors.get(name, f"C{k}"), lw=1, label=name)
        ax.set_ylabel(f"{sensor_names[s]}\n(deg)", fontsize=8)
        ax.set_ylim(bottom=0)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "orientation error per sensor (d_ang, Eq. 4.29)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_error_histogram(errors: dict[str, torch.Tensor], path: Path, bins: int = 36) -> Path:
    """Normalised histogram of all sensor errors per tracker (Fig. 4.11 style)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    colors = {"video-local": "tab:red", "lht": "black"}
    for k, (name, e) in enumerate(errors.items()):
        ax.hist(e.flatten().numpy(), bins=bins, range=(0, 180), density=True, histtype="step",
                lw=1.5, color=colors.get(name, f"C{k}"), label=name)
    ax.set_xlabel("orientation error (deg)")
    ax.set_ylabel("normalised frequency")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_metrics(metrics: dict, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "metrics.json"
    path.write_text(json.dumps(metrics, indent=2))
    return path
