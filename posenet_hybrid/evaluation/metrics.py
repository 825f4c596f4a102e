"""Error measures of the thesis' evaluations, in degrees and millimetres (reports only).

- ``d_ang`` (Eq. 4.29): angle between tracked and true sensor orientations, ch. 4.
- ``d_quat`` (Eq. 5.40): mean of that angle over the validation sensors and frames, ch. 5.
- ``tau`` (Table 4.1): share of frames in which any sensor's error exceeds a threshold.
- ``mpjpe``: mean per-joint position error.
- ``mask_iou``: intersection over union of the rendered body and the silhouettes, per camera;
  ``mask_iou_frames`` the same over frames (the one measure a recording without ground truth has).

Quaternions are (w, x, y, z); ``q`` and ``−q`` give the same error.
"""

from __future__ import annotations

import torch

from ..body.kinematics import KinematicChain
from ..errors import ShapeError
from ..geometry import distances, quaternion


def d_ang(q_true: torch.Tensor, q_est: torch.Tensor) -> torch.Tensor:
    """``(360/π)·arccos|⟨q, q̂⟩|`` in degrees (Eq. 4.29), computed without ``arccos``.

    Args:
        q_true, q_est: ``(..., 4)`` (w, x, y, z) unit quaternions (broadcasting).

    Returns:
        ``(...)`` angles in degrees in ``[0, 180]``.
    """
    return distances.degrees(distances.quaternion_angle(q_true, q_est))


def d_quat(q_val: torch.Tensor, q_track: torch.Tensor) -> torch.Tensor:
    """Mean angle in degrees over frames and validation sensors (Eq. 5.40).

    Args:
        q_val: ``(T, S, 4)`` validation (true or measured) sensor-bone orientations, (w, x, y, z);
            a lost sample (a NaN row) is left out of the mean.
        q_track: ``(T, S, 4)`` the tracked ones.
    """
    if q_val.shape != q_track.shape:
        raise ShapeError(f"shapes differ: {tuple(q_val.shape)} vs {tuple(q_track.shape)}")
    ok = torch.isfinite(q_val).all(-1)
    return d_ang(torch.where(ok[..., None], q_val, q_track), q_track)[ok].mean()


def tau(errors_deg: torch.Tensor, threshold_deg: float = 45.0) -> torch.Tensor:
    """Percentage of frames where any sensor's error exceeds ``threshold_deg`` (τ(s), Table 4.1).

    Args:
        errors_deg: ``(T, S)`` per-frame, per-sensor errors in degrees.
    """
    if errors_deg.dim() != 2:
        raise ShapeError(f"errors must be (T, S), got {tuple(errors_deg.shape)}")
    return 100.0 * (errors_deg > threshold_deg).any(-1).double().mean()


def mpjpe(joints_est: torch.Tensor, joints_true: torch.Tensor) -> torch.Tensor:
    """Mean per-joint position error in millimetres: ``(..., J, 3)`` pairs (metres) → scalar."""
    if joints_est.shape != joints_true.shape:
        raise ShapeError(f"shapes differ: {tuple(joints_est.shape)} vs {tuple(joints_true.shape)}")
    return 1000.0 * (joints_est - joints_true).norm(dim=-1).mean()


def bone_orientation_errors(chain: KinematicChain, poses_est: torch.Tensor,
                            poses_true: torch.Tensor, bone_index: torch.Tensor) -> torch.Tensor:
    """``(T, S)`` d_ang in degrees between tracked and true orientations of the given bones.

    A sensor rigidly mounted on bone ``b`` with offset ``R_BS`` has orientation
    ``R_TB R_BS``; the angle between two such orientations does not depend on
    ``R_BS`` (bi-invariance, §2.1.7), so this is the sensor orientation error of
    Eq. 4.29 measured against the noise-free truth.

    Args:
        chain: kinematic chain of the body.
        poses_est, poses_true: ``(T, D)``.
        bone_index: ``(S,)`` bones carrying the sensors.
    """
    R_est = chain.bone_rotations(poses_est)[:, bone_index]
    R_true = chain.bone_rotations(poses_true)[:, bone_index]
    return d_ang(quaternion.from_matrix(R_true), quaternion.from_matrix(R_est))


def mask_iou(body, cameras, pose: torch.Tensor, masks: torch.Tensor,
             skinning: bool = True) -> torch.Tensor:
    """IoU ``(C,)`` of the rendered body at ``pose (D,)`` with the masks ``(C, H, W)`` (NaN where both
    are empty)."""
    from ..data.render import render_silhouettes

    v = body.posed_vertices(torch.as_tensor(pose, dtype=body.vertices.dtype)[None], skinning=skinning)[0]
    model = render_silhouettes(v.detach(), body.faces, cameras)
    m = torch.as_tensor(masks).bool()
    inter = (model & m).flatten(1).sum(-1).double()
    union = (model | m).flatten(1).sum(-1).double()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.full_like(union, float("nan")))


def mask_iou_frames(body, cameras, poses: torch.Tensor, masks: torch.Tensor,
                    frames=None, skinning: bool = True) -> torch.Tensor:
    """IoU ``(F, C)`` of the rendered body at ``poses[t]`` with ``masks[t]`` for ``t`` in ``frames``.

    Args:
        body: the :class:`~posenet_hybrid.body.mesh.BodyMesh` the poses were tracked with.
        cameras: the ``C`` cameras of the masks.
        poses: ``(T, D)`` poses (root twist in metres, joint angles in radians; Eq. 2.54).
        masks: ``(T', C, H, W)`` boolean silhouettes, ``T' ≥ max(frames) + 1``.
        frames: frame indices (default: all ``T``).

    Returns:
        ``(F, C)`` float64 IoU in ``[0, 1]``, NaN where the body and the mask are both empty.
    """
    T = poses.shape[0]
    frames = list(range(T)) if frames is None else [int(t) for t in frames]
    if any(t < 0 or t >= T or t >= masks.shape[0] for t in frames):
        raise ShapeError(f"frames must lie in [0, {min(T, masks.shape[0])}), got {frames}")
    if not frames:
        return torch.empty(0, len(cameras), dtype=torch.float64)
    return torch.stack([mask_iou(body, cameras, poses[t], masks[t], skinning) for t in frames])
