"""A built-in procedural motion library on :func:`~posenet_hybrid.body.presets.thesis31`.

So that a fresh clone runs the demo and tests without external mocap: simple
periodic or scripted joint-angle curves (walking, jogging, turning, jumping,
arm circles, kicks, sitting down), always inside the joint limits, with the
root height chosen so the lower foot touches the ground. Not real human
motion — the benchmarks use the real mocap in ``../shared/data/mocap``.
"""

from __future__ import annotations

import math

import torch

from ..body.kinematics import KinematicChain, root_twist
from ..body.motion import Motion
from ..body.presets import thesis31
from ..body.skeleton import Skeleton
from ..geometry import so3

MOTIONS = ("walking", "jogging", "turning", "jumping", "arm_circles", "kicks", "sitting_down")


def _curves(kind: str, t: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """Joint angles by DoF name, forward speed (m/s) and yaw rate (rad/s) at times ``t`` (s)."""
    z = torch.zeros_like(t)
    a: dict[str, torch.Tensor] = {}
    speed, yaw_rate = z.clone(), z.clone()
    if kind in ("walking", "jogging", "turning"):
        f = 0.9 if kind != "jogging" else 1.4  # strides per second
        ph = 2 * math.pi * f * t
        amp = 1.0 if kind != "jogging" else 1.35
        for side, sgn in (("left", 1.0), ("right", -1.0)):
            p = ph + (0 if sgn > 0 else math.pi)
            a[f"{side}_hip_flexion"] = amp * (0.1 + 0.4 * torch.sin(p))
            a[f"{side}_knee_flexion"] = amp * (0.35 + 0.35 * torch.sin(p + 1.3)).clamp_min(0.05)
            a[f"{side}_ankle_flexion"] = 0.15 * torch.sin(p - 0.5)
            a[f"{side}_shoulder_flexion"] = -amp * 0.35 * torch.sin(p)
            a[f"{side}_shoulder_abduction"] = 0.12 + z
            a[f"{side}_elbow_flexion"] = amp * (0.35 + 0.15 * torch.sin(p + 0.5))
        a["spine_twist"] = 0.08 * torch.sin(ph)
        a["spine_flexion"] = 0.05 + (0.1 if kind == "jogging" else 0.0) + z
        speed = z + (1.2 if kind == "walking" else 2.6 if kind == "jogging" else 0.9)
        if kind == "turning":
            yaw_rate = z + 0.6
    elif kind == "jumping":
        ph = (t % 1.2) / 1.2
        crouch = torch.exp(-((ph - 0.3) / 0.12) ** 2)
        for side in ("left", "right"):
            a[f"{side}_hip_flexion"] = 0.9 * crouch
            a[f"{side}_knee_flexion"] = 1.5 * crouch + 0.05
            a[f"{side}_ankle_flexion"] = -0.5 * crouch
            a[f"{side}_shoulder_flexion"] = -0.6 * crouch + 2.0 * torch.exp(-((ph - 0.5) / 0.1) ** 2)
            a[f"{side}_elbow_flexion"] = 0.3 + z
        a["spine_flexion"] = 0.4 * crouch
    elif kind == "arm_circles":
        ph = 2 * math.pi * 0.5 * t
        for side in ("left", "right"):
            a[f"{side}_shoulder_abduction"] = 1.3 + 0.35 * torch.sin(ph)
            a[f"{side}_shoulder_flexion"] = 0.35 * torch.cos(ph)
            a[f"{side}_shoulder_twist"] = 0.3 * torch.sin(ph)
            a[f"{side}_elbow_flexion"] = 0.1 + z
        a["neck_flexion"] = 0.1 * torch.sin(ph)
    elif kind == "kicks":
        ph = 2 * math.pi * 0.6 * t
        kick = torch.sin(ph).clamp_min(0) ** 2
        a["right_hip_flexion"] = 1.4 * kick
        a["right_knee_flexion"] = 1.2 * (1 - kick) * torch.sin(ph / 2).abs() + 0.05
        a["left_knee_flexion"] = 0.15 + z
        a["left_shoulder_abduction"] = 0.5 + 0.3 * kick
        a["right_shoulder_abduction"] = 0.5 + 0.3 * kick
        a["spine_flexion"] = -0.15 * kick
    elif kind == "sitting_down":
        s = (0.5 - 0.5 * torch.cos(math.pi * (t / 3.0).clamp(0, 1)))
        for side in ("left", "right"):
            a[f"{side}_hip_flexion"] = 1.5 * s
            a[f"{side}_knee_flexion"] = 1.55 * s + 0.02
            a[f"{side}_shoulder_flexion"] = 0.5 * s
            a[f"{side}_elbow_flexion"] = 0.8 * s + 0.1
        a["spine_flexion"] = 0.35 * s
        a["neck_flexion"] = 0.2 * s
    else:
        raise KeyError(f"unknown procedural motion {kind!r}; known: {', '.join(MOTIONS)}")
    return a, speed, yaw_rate


def procedural_motion(kind: str = "walking", seconds: float = 4.0, fps: float = 40.0,
                      skeleton: Skeleton | None = None) -> Motion:
    """A procedural motion of ``thesis31`` (or another skeleton with the same DoF names).

    Args:
        kind: one of :data:`MOTIONS`.
        seconds: duration.
        fps: frame rate.
        skeleton: defaults to :func:`thesis31`.

    Returns:
        :class:`Motion` with ``(T, 31)`` float64 poses within the joint limits, the
        body walking along its heading and the lowest foot point on ``z = 0``
        (jumps leave the ground).
    """
    skel = skeleton or thesis31()
    T = max(int(round(seconds * fps)), 1)
    t = torch.arange(T, dtype=torch.float64) / fps
    angles, speed, yaw_rate = _curves(kind, t)
    x = torch.zeros(T, skel.pose_dim, dtype=torch.float64)
    for name, curve in angles.items():
        x[:, 6 + skel.dof_index(name)] = curve
    x = skel.clamp_to_limits(x)
    # Heading and ground-plane translation: integrate speed along the yaw.
    dt = 1.0 / fps
    yaw = torch.cumsum(yaw_rate * dt, 0) - yaw_rate[0] * dt
    step = torch.stack([speed * torch.cos(yaw), speed * torch.sin(yaw)], -1) * dt
    xy = torch.cumsum(step, 0) - step[0]
    # Height: the lowest joint of the posed body touches the ground (except in flight phases).
    chain = KinematicChain(skel, dtype=torch.float64)
    low = chain.joint_positions(x)[..., 2].amin(-1)  # with the root at its rest height
    lift = -low
    if kind == "jumping":
        ph = (t % 1.2) / 1.2
        lift = lift + 0.35 * torch.exp(-((ph - 0.55) / 0.1) ** 2)
    q0 = skel.rest_positions[0]
    Rz = so3.exp(torch.stack([torch.zeros_like(yaw), torch.zeros_like(yaw), yaw], -1))
    p = torch.stack([xy[:, 0], xy[:, 1], lift], -1) + q0
    x[:, :6] = root_twist(Rz, p, q0)
    return Motion(skel, x, fps=fps, name=kind)
