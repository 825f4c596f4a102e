"""Pieces shared by the motion-file readers."""

from __future__ import annotations

import torch

from ...geometry import se3


def root_twist(R: torch.Tensor, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Root twist coordinates ``x[:6]`` of a root at position ``p`` with orientation ``R``.

    The root bone's motion maps its rest pose (position ``q``, identity
    orientation) to the posed one: ``G = T(p) · R · T(−q)``, and
    ``x[:6] = se3.log(G)`` (Eq. 2.20–2.23).

    Args:
        R: ``(..., 3, 3)`` root orientations in the world frame.
        p: ``(..., 3)`` root positions.
        q: ``(3,)`` rest position of the root joint.

    Returns:
        ``(..., 6)`` twist coordinates ``(v, ω)``.
    """
    t = p - (R @ q.to(R.dtype)[..., None])[..., 0]
    return se3.log(se3.from_rt(R, t))


def ball_dofs(joint: int, prefix: str, axes, suffixes, limits=None):
    """Consecutive revolute :class:`~posenet_hybrid.body.skeleton.Dof` s of one joint.

    Args:
        joint: joint index.
        prefix: joint name; DoF names are ``f"{prefix}_{suffix}"``.
        axes: iterable of unit 3-vectors (rest-frame world axes), in application order.
        suffixes: names of the DoFs, same length as ``axes``.
        limits: optional list of ``(lower, upper)`` radians per DoF.
    """
    from ..skeleton import Dof

    out = []
    for k, (axis, suffix) in enumerate(zip(axes, suffixes, strict=True)):
        lo, hi = (limits[k] if limits is not None else (float("-inf"), float("inf")))
        out.append(Dof(f"{prefix}_{suffix}", joint, tuple(float(a) for a in axis), lo, hi))
    return out
