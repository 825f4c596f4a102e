"""Points of a silhouette mask: boundary contours, their outward normals, foreground samples.

The image side of the local tracker's contour correspondences (§2.6, §4.3: model occluding-contour
points are matched to these boundary points and normals) and the image points of the silhouette
cost's image → model term (§2.4.1). Conventions as in :mod:`.silhouettes`: masks ``(H, W)``,
foreground ``True`` (or > 0.5); pixel coordinates ``(x, y) = (column, row)``, origin at the
top-left pixel's centre.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from .. import _ext
from ..errors import ShapeError
from ._inputs import _as_mask, _as_tensor

__all__ = ["contour_normals", "contour_points", "extract_contours", "foreground_samples",
           "silhouette_samples"]


def extract_contours(mask, dtype: torch.dtype = torch.float32) -> list[torch.Tensor]:
    """Outer and inner (hole) boundaries of a silhouette, as ordered pixel chains.

    ``cv2.findContours(RETR_LIST, CHAIN_APPROX_NONE)``: every boundary pixel of
    each 8-connected foreground component and of each hole, in traversal order
    (a closed chain; OpenCV keeps the foreground on the same side of every
    chain, which :func:`contour_normals` relies on).

    Args:
        mask: ``(H, W)`` bool (or numeric, foreground where ``> 0.5``).

    Returns:
        A list of ``(K, 2)`` tensors of pixel coordinates ``(x, y)``.
    """
    m = _as_mask(mask, image_only=True)
    img = np.ascontiguousarray(m.cpu().numpy().astype(np.uint8))
    contours, _ = cv2.findContours(img, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    return [torch.from_numpy(c[:, 0, :].astype(np.float64)).to(m.device, dtype)
            for c in contours]


def _even_subsample(count: int, n: int | None, device) -> torch.Tensor | None:
    if n is None:
        return None
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ShapeError(f"n must be a non-negative int or None, got {n!r}")
    if n >= count:
        return None
    return torch.arange(n, device=device) * count // n


def contour_points(mask, n: int | None = None, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """All boundary pixels ``(N, 2)`` ``(x, y)`` of :func:`extract_contours`, chain after chain.

    With ``n`` (< N) the concatenated chains are subsampled evenly to ``n``
    points (every ``N/n``-th); with ``n ≥ N`` all N points are returned.
    """
    chains = extract_contours(mask, dtype)
    m_dev = chains[0].device if chains else _as_tensor(mask, "mask").device
    pts = torch.cat(chains) if chains else torch.zeros((0, 2), dtype=dtype, device=m_dev)
    keep = _even_subsample(pts.shape[0], n, pts.device)
    return pts if keep is None else pts[keep]


def _chain_normals(chains: list[torch.Tensor], sigma: float) -> torch.Tensor:
    """Outward unit normals ``(N, 2)`` of closed OpenCV chains ``(K_c, 2)``, concatenated.

    Chain by chain in numpy/scipy (the chains come from OpenCV on the CPU, a few per mask; there
    torch's per-op cost would dominate): a circular Gaussian window (``correlate1d``, periodic),
    central differences; chains of fewer than 3 points get zero normals. On the CPU the compiled
    op (``_ext/contours.cpp``, ``chain_normals``: every chain of the mask in one pass) computes
    the same normals; this loop is its tested reference.
    """
    from scipy.ndimage import correlate1d

    r = max(1, int(np.ceil(3 * sigma))) if sigma > 0 else 0
    offs = np.arange(-r, r + 1)
    w = np.exp(-0.5 * (offs / max(sigma, 1e-6)) ** 2)
    w /= w.sum()
    c0 = chains[0]
    ops = _ext.load_for("contours", c0)
    if ops is not None and c0.is_cpu:   # all chains in one compiled pass (tested equal)
        pts = torch.cat(chains).to(torch.float64)
        lens = torch.tensor([len(ch) for ch in chains], dtype=torch.long)
        return ops.chain_normals(pts, lens, torch.from_numpy(w)).to(c0.dtype)
    out = []
    for ch in chains:
        c = ch.detach().cpu().numpy().astype(np.float64)
        if len(c) < 3:
            out.append(np.zeros_like(c))
            continue
        sm = correlate1d(c, w, axis=0, mode="wrap")                       # smoothed chain
        t = np.roll(sm, -1, 0) - np.roll(sm, 1, 0)                         # central tangent
        raw = np.roll(c, -1, 0) - np.roll(c, 1, 0)
        t = np.where(np.linalg.norm(t, axis=1, keepdims=True) > 1e-3, t, raw)  # cusp: unsmoothed
        normal = np.stack([-t[:, 1], t[:, 0]], -1)   # foreground stays on the other side
        norm = np.linalg.norm(normal, axis=1, keepdims=True)
        out.append(np.where(norm > 0, normal / np.maximum(norm, 1e-12), 0.0))
    return torch.from_numpy(np.concatenate(out)).to(c0.device, c0.dtype)


def contour_normals(mask, n: int | None = None, sigma: float = 2.0,
                    dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Boundary pixels and their outward unit normals (foreground → background).

    The image side of the contour correspondences of §2.4.1/§4.3: model
    occluding-contour points are matched to these points (and normals).
    The tangent at each chain point is the central difference of the chain
    smoothed circularly with a Gaussian of ``sigma`` chain steps (≈ pixels);
    the normal is the tangent turned by 90° towards the background (also
    into the hole for a hole boundary). Chains of fewer than 3 pixels (single
    pixels, pairs) get zero normals.

    Returns:
        ``points (N, 2)`` ``(x, y)`` exactly as :func:`contour_points` with the
        same ``n``, and ``normals (N, 2)``.
    """
    if sigma < 0:
        raise ShapeError(f"sigma must be ≥ 0, got {sigma}")
    chains = extract_contours(mask, torch.float64)
    if not chains:
        dev = _as_tensor(mask, "mask").device
        empty = torch.zeros((0, 2), dtype=dtype, device=dev)
        return empty, empty.clone()
    pts = torch.cat(chains)
    normals = _chain_normals(chains, float(sigma))
    keep = _even_subsample(pts.shape[0], n, pts.device)
    if keep is not None:
        pts, normals = pts[keep], normals[keep]
    return pts.to(dtype), normals.to(dtype)


def silhouette_samples(mask, n: int, generator: torch.Generator | None,
                       dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``n`` foreground pixels ``(n, 2)`` ``(x, y)`` drawn uniformly with replacement.

    The image points of the reverse (image → model) likelihood term (§2.4.1).
    Deterministic given the state of ``generator`` (drawn on the generator's
    device; ``None``: torch's global generator). A mask without foreground
    gives a ``(0, 2)`` tensor.

    Args:
        mask: ``(H, W)`` bool (or numeric, foreground where ``> 0.5``).
        n: number of samples, ≥ 0.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ShapeError(f"n must be a non-negative int, got {n!r}")
    m = _as_mask(mask, image_only=True)
    return foreground_samples(torch.nonzero(m), n, generator, dtype)


def foreground_samples(fg: torch.Tensor, n: int, generator: torch.Generator | None,
                       dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """:func:`silhouette_samples` of a mask's foreground pixels ``fg (F, 2)`` (rows ``(y, x)``, as
    ``torch.nonzero`` gives them), for callers that already hold them: ``(n, 2)`` ``(x, y)``."""
    if fg.shape[0] == 0:
        return torch.zeros((0, 2), dtype=dtype, device=fg.device)
    gen_device = generator.device if generator is not None else torch.device("cpu")
    pick = torch.randint(fg.shape[0], (n,), generator=generator, device=gen_device)
    return fg[pick.to(fg.device)].flip(-1).to(dtype)
