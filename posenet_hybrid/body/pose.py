"""Pose vectors from a root placement: upright poses at a position and heading, and the heading of a pose.

Pose vectors are ``x = (θξ, θ_1 … θ_n)`` (root twist ``(v, ω)``, then joint angles; Eq. 2.54);
the root twist's ``G = exp(ξ̂)`` maps rest-pose world points to posed ones, so the root joint
``q_0`` goes to ``R q_0 + t``. Heading is the angle (radians) of the root's x axis (forward in
the thesis31 rest pose) about the vertical z axis.
"""

from __future__ import annotations

import torch

from ..errors import ShapeError
from ..geometry import se3, so3
from .skeleton import Skeleton

__all__ = ["heading", "pose_batch", "upright_pose"]


def pose_batch(x, pose_dim: int, dtype: torch.dtype) -> torch.Tensor:
    """Poses ``x`` (``(B, D)`` or ``(D,)``, ``D = pose_dim``) as a ``(B, D)`` tensor of ``dtype``
    for the batched costs; a :class:`~posenet_hybrid.errors.ShapeError` for another shape or a
    non-finite entry."""
    x = torch.as_tensor(x)
    D = int(pose_dim)
    if x.shape[-1:] != (D,) or x.dim() > 2:
        raise ShapeError(f"x must have shape (B, {D}) or ({D},), got {tuple(x.shape)}")
    if not bool(torch.isfinite(x.detach()).all()):
        raise ShapeError("x has non-finite entries")
    return x.reshape(-1, D).to(dtype)


def upright_pose(skeleton: Skeleton, root_position, yaw, angles=None) -> torch.Tensor:
    """Poses with the root joint at ``root_position`` (metres), no tilt, turned by ``yaw``
    (radians about z), joint angles ``angles`` (default 0: arms down, legs straight).

    Batched: ``root_position (..., 3)``, ``yaw (...)`` (a float or a tensor; the leading shapes
    broadcast), ``angles (..., n)`` give poses ``(..., D)`` float64; one root and one yaw give ``(D,)``.
    """
    root = torch.as_tensor(root_position, dtype=torch.float64)
    yaw = torch.as_tensor(yaw, dtype=torch.float64)
    lead = torch.broadcast_shapes(root.shape[:-1], yaw.shape)
    w = torch.zeros(*lead, 3, dtype=torch.float64)
    w[..., 2] = yaw
    R = so3.exp(w)                                                        # (..., 3, 3)
    G = torch.zeros(*lead, 4, 4, dtype=torch.float64)
    G[..., :3, :3] = R
    G[..., :3, 3] = root.expand(*lead, 3) - R @ skeleton.rest_positions[0].double()
    G[..., 3, 3] = 1.0
    x = torch.zeros(*lead, skeleton.pose_dim, dtype=torch.float64)
    x[..., :6] = se3.log(G)
    if angles is not None:
        x[..., 6:] = torch.as_tensor(angles, dtype=torch.float64)
    return x


def heading(x: torch.Tensor) -> torch.Tensor:
    """Yaw (radians, in (−π, π]) of the root orientation of poses ``(..., D)``."""
    R = se3.exp(x[..., :6])[..., :3, :3]
    return torch.atan2(R[..., 1, 0], R[..., 0, 0])
