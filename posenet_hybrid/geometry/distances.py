"""Distances between rotations (thesis §2.1.7, Eq. 2.36–2.47).

All are batched over ``...``, return radians (geodesic) or unitless chordal
and quaternion distances, and stay finite with finite gradients at zero
distance and at π. Quaternions are (w, x, y, z).
"""

from __future__ import annotations

import math

import torch

from ..errors import check_last_dims
from . import quaternion
from .vector import safe_norm


def geodesic(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Angle ``θ = ‖log(R1 R2ᵀ)‖`` in radians, ``[0, π]`` (Eq. 2.36).

    Computed as ``atan2(‖vee(R − Rᵀ)‖/2·…, (tr R − 1)/2)`` of the relative
    rotation — no ``acos`` of the trace, so it is accurate near 0 and π and its
    gradient is finite (0 at θ = 0).

    Args:
        R1, R2: ``(..., 3, 3)`` rotation matrices (broadcasting).
    """
    check_last_dims("R1", R1, (3, 3))
    check_last_dims("R2", R2, (3, 3))
    R = R1 @ R2.transpose(-1, -2)
    skew = torch.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    sin_t = 0.5 * safe_norm(skew)
    cos_t = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1)
    return torch.atan2(sin_t, cos_t)


def chordal(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Frobenius distance ``‖R1 − R2‖_F`` (Eq. 2.37); equals ``2√2 sin(θ/2)`` (Eq. 2.42)."""
    check_last_dims("R1", R1, (3, 3))
    check_last_dims("R2", R2, (3, 3))
    return safe_norm((R1 - R2).flatten(-2))


def quaternion_distance(q1: torch.Tensor, q2: torch.Tensor, sign_invariant: bool = True
                        ) -> torch.Tensor:
    """Euclidean distance of (w, x, y, z) quaternions ``‖q1 − q2‖`` (Eq. 2.43).

    With ``sign_invariant=True`` (default) returns ``min(‖q1 − q2‖, ‖q1 + q2‖)``,
    a true distance on rotations, equal to ``2 sin(θ/4)`` (Eq. 2.47) where θ is
    the angle between them.
    """
    check_last_dims("q1", q1, (4,))
    check_last_dims("q2", q2, (4,))
    d = safe_norm(q1 - q2)
    if not sign_invariant:
        return d
    return torch.minimum(d, safe_norm(q1 + q2))


def quaternion_angle(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Rotation angle in radians ``[0, π]`` between (w, x, y, z) quaternions, sign invariant.

    ``θ = 4·atan2(d₋, d₊)`` with ``d∓ = min/max(‖q1 ∓ q2‖)``; this is the
    measure ``d_quat`` of Eq. (5.40) converted to an angle through Eq. (2.47).
    """
    q1, q2 = quaternion.normalize(q1), quaternion.normalize(q2)
    a, b = safe_norm(q1 - q2), safe_norm(q1 + q2)
    return 4 * torch.atan2(torch.minimum(a, b), torch.maximum(a, b))


def degrees(radians: torch.Tensor) -> torch.Tensor:
    """Radians → degrees (for reports only)."""
    return radians * (180.0 / math.pi)
