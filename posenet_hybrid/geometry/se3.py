"""Rigid motions SE(3) in exponential coordinates (thesis §2.1.4, Eq. 2.17–2.27).

A twist is ``ξ = (v, ω) ∈ R⁶`` (linear part first, as in the thesis); a rigid
motion is a ``(..., 4, 4)`` homogeneous matrix ``G = [R t; 0 1]`` acting on
column vectors, ``p_s = R p_b + t``. All functions are batched over ``...``.
"""

from __future__ import annotations

import torch

from ..errors import check_last_dims
from . import so3


def hat(xi: torch.Tensor) -> torch.Tensor:
    """Twist action ``ξ̂ = [ω̂ v; 0 0]`` of twist coordinates, ``(..., 6) -> (..., 4, 4)`` (Eq. 2.18).
    """
    check_last_dims("xi", xi, (6,))
    top = torch.cat([so3.hat(xi[..., 3:]), xi[..., :3, None]], dim=-1)
    return torch.cat([top, torch.zeros_like(top[..., :1, :])], dim=-2)


def vee(X: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`hat`: ``(..., 4, 4) -> (..., 6)`` as ``(v, ω)``."""
    check_last_dims("X", X, (4, 4))
    return torch.cat([X[..., :3, 3], so3.vee(X[..., :3, :3])], dim=-1)


def from_rt(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Homogeneous ``(..., 4, 4)`` matrices ``[R t; 0 1]``.

    Args:
        R: ``(..., 3, 3)`` rotations; t: ``(..., 3)`` translations (broadcasting).
    """
    R, t = torch.broadcast_tensors(R, t[..., None])
    top = torch.cat([R, t[..., :1]], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def exp(xi: torch.Tensor) -> torch.Tensor:
    """Exponential of twist coordinates ``ξ = (v, ω)``: ``(..., 6) -> (..., 4, 4)`` (Eq. 2.19).

    With ``θ = |ω|`` (ω not normalised), ``R = exp(ω̂)`` by Rodrigues and
    ``t = V v`` with ``V = I + (1−cos θ)/θ² ω̂ + (θ−sin θ)/θ³ ω̂²``, which
    equals Eq. (2.19) ``(I − R)(ω × v) + ω ωᵀ v θ`` for unit ω; finite and
    smooth at θ = 0 (pure translation, Eq. 2.20).
    """
    check_last_dims("xi", xi, (6,))
    v, w = xi[..., :3], xi[..., 3:]
    t = (so3.left_jacobian(w) @ v[..., None])[..., 0]
    return from_rt(so3.exp(w), t)


def log(G: torch.Tensor) -> torch.Tensor:
    """Twist coordinates ``(v, ω)`` of rigid motions, ``(..., 4, 4) -> (..., 6)`` (Eq. 2.20–2.23).

    ``ω = so3.log(R)`` (angle in ``[0, π]``) and ``v = A⁻¹ t`` with the closed
    form of ``A⁻¹`` (no matrix inverse), exact at θ = 0 (Eq. 2.20).
    """
    check_last_dims("G", G, (4, 4))
    w = so3.log(G[..., :3, :3])
    v = (so3.left_jacobian_inverse(w) @ G[..., :3, 3:])[..., 0]
    return torch.cat([v, w], dim=-1)


def inverse(G: torch.Tensor) -> torch.Tensor:
    """``G⁻¹ = [Rᵀ −Rᵀt; 0 1]`` for ``(..., 4, 4)`` rigid motions."""
    check_last_dims("G", G, (4, 4))
    Rt = G[..., :3, :3].transpose(-1, -2)
    return from_rt(Rt, -(Rt @ G[..., :3, 3:])[..., 0])


def transform(G: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Apply ``(..., 4, 4)`` rigid motions to ``(..., 3)`` points (broadcasting): ``R p + t``."""
    check_last_dims("G", G, (4, 4))
    check_last_dims("p", p, (3,))
    return (G[..., :3, :3] @ p[..., None])[..., 0] + G[..., :3, 3]


def adjoint(G: torch.Tensor) -> torch.Tensor:
    """Adjoint ``Ad_G = [R t̂R; 0 R]``: ``(v, ω)`` twists from body to spatial frame (Eq. 2.24).

    Args:
        G: ``(..., 4, 4)`` rigid motions.

    Returns:
        ``(..., 6, 6)``; ``hat(Ad_G ξ) == G hat(ξ) G⁻¹`` (Eq. 2.25).
    """
    check_last_dims("G", G, (4, 4))
    R, t = G[..., :3, :3], G[..., :3, 3]
    top = torch.cat([R, so3.hat(t) @ R], dim=-1)
    bottom = torch.cat([torch.zeros_like(R), R], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def revolute_twist(axis: torch.Tensor, point: torch.Tensor) -> torch.Tensor:
    """Twist ``ξ = (−ω × q, ω)`` of a revolute joint with unit axis ω through point q (Eq. 2.53).

    Args:
        axis: ``(..., 3)`` unit axes.
        point: ``(..., 3)`` points on the axis (metres).

    Returns:
        ``(..., 6)`` twist coordinates.
    """
    axis, point = torch.broadcast_tensors(axis, point)
    return torch.cat([-torch.cross(axis, point, dim=-1), axis], dim=-1)
