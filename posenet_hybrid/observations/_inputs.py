"""Input checks shared by the silhouette modules (:mod:`.silhouettes`, :mod:`.mask_points`)."""

from __future__ import annotations

import numpy as np
import torch

from ..errors import ShapeError


def _as_tensor(x, name: str) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x))
    if isinstance(x, torch.Tensor):
        return x
    raise ShapeError(f"{name} must be a torch.Tensor or numpy array, got {type(x).__name__}")


def _as_mask(mask, name: str = "mask", image_only: bool = False) -> torch.Tensor:
    """Bool tensor of ``mask`` (bool, or numeric with foreground ``> 0.5``), at least 2-D."""
    m = _as_tensor(mask, name)
    if image_only and m.dim() != 2:
        raise ShapeError(f"{name} must have shape (H, W), got {tuple(m.shape)}")
    if m.dim() < 2:
        raise ShapeError(f"{name} must have shape (..., H, W), got {tuple(m.shape)}")
    if m.dtype == torch.bool:
        return m
    if m.is_complex():
        raise ShapeError(f"{name} must be bool or real-valued, got {m.dtype}")
    if m.is_floating_point() and not bool(torch.isfinite(m).all()):
        raise ShapeError(f"{name} has non-finite values")
    return m > 0.5
