"""Vectors: norms that stay differentiable at zero, and the component-tuple kernels.

Two forms of a vector are used in this package: a ``(..., 3)`` tensor, and, on
hot paths, a tuple ``(x, y, z)`` of component tensors of one broadcastable
shape ``(...)`` (type :data:`Vec`). On the CPU, element-wise operations on
contiguous rows cost far less than reductions over a trailing dimension of
size 3 or batched 3×3 products, so inverse kinematics and the sensor manifold
(:mod:`posenet_hybrid.tracking.ik`, :mod:`posenet_hybrid.tracking.manifold`)
run on the ``*_components`` kernels of this module, :mod:`.so3` and
:mod:`.quaternion`.
"""

from __future__ import annotations

import torch

Vec = tuple
"""A vector as its ``(x, y, z)`` component tensors (broadcastable against each other)."""


def eps_for(t: torch.Tensor) -> float:
    """A small positive number suited to ``t``'s dtype (1e-6 in float32, 1e-12 in float64)."""
    return 1e-12 if t.dtype == torch.float64 else 1e-6


def safe_norm(v: torch.Tensor, dim: int = -1, keepdim: bool = False) -> torch.Tensor:
    """Euclidean norm over ``dim`` whose gradient at the zero vector is 0, not NaN."""
    sq = (v * v).sum(dim=dim, keepdim=keepdim)
    tiny = torch.finfo(v.dtype).tiny ** 0.5 if v.is_floating_point() else 1e-30
    positive = sq > tiny
    return torch.where(positive, torch.sqrt(torch.where(positive, sq, torch.ones_like(sq))),
                       torch.zeros_like(sq))


def dot_components(a: Vec, b: Vec) -> torch.Tensor:
    """``aᵀb`` of two component vectors: ``3 × (...) -> (...)``."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross_components(a: Vec, b: Vec) -> Vec:
    """``a × b`` (``= â b``, Eq. 2.11) of two component vectors: ``3 × (...) -> 3 × (...)``."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
