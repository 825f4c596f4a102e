"""Helpers that keep values and gradients finite at singular points."""

from __future__ import annotations

import torch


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
