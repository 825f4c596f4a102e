"""Silhouettes: background subtraction, distance transforms (contours and foreground samples:
:mod:`.mask_points`, re-exported here).

Thesis §2.4.1: a per-pixel background model ``B(x, y)`` is subtracted from the
image and thresholded to give the silhouette ``S(x, y)`` (the overlap
likelihood of Eq. 2.61), each background pixel modelled independently by a
Gaussian (Eq. 2.62); edge/contour likelihoods look up a distance transform
``D(x, y)`` of the image features (Eq. 2.66) or match model occluding-contour
points to image contour points (§2.6, §4.3: the local tracker's 2D-2D
correspondences). ``silhouette_samples`` draws the image points of the
bidirectional (reverse) term.

Conventions: masks are ``(..., H, W)`` with ``True`` (or a value > 0.5) on the
foreground; pixel coordinates are ``(x, y) = (column, row)`` with the origin at
the top-left pixel's centre (OpenCV's, as in :mod:`posenet_hybrid.geometry.camera`);
colour frames are ``(..., H, W, 3)``, ``uint8`` (scaled to [0, 1]) or floating
point in [0, 1].

Distance transform (exact Euclidean, not chamfer): the separable squared EDT
of Felzenszwalb & Huttenlocher (2012). Pass 1 takes, along every line of the
longer image side, the 1D distance ``g`` to the nearest foreground pixel (two
cumulative maxima). Pass 2 runs, along every line of the shorter side, the
lower envelope of the parabolas ``f_i + (j − i)²`` with ``f_i = g(i)²`` in
exact integer arithmetic, restricted to the integer points of the line; all
lines of the batch run at once, each with its own program counter (one pop or
one push per step), so the Python loop has at most ``2·min(H, W) + 8`` steps
whatever the batch. On the CPU OpenCV's C++ loop is faster (``backend="auto"``
uses it there; timings in ``BENCHMARKS.md``). Images without any foreground
pixel get the finite value ``H + W`` everywhere (larger than any
distance inside the image); nearest-pixel coordinates are ``-1`` there.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..errors import ShapeError
from ._inputs import _as_mask, _as_tensor
from .mask_points import (
    contour_normals,
    contour_points,
    extract_contours,
    foreground_samples,
    silhouette_samples,
)

__all__ = [
    "GaussianBackgroundModel",
    "clean_mask",
    "contour_normals",
    "contour_points",
    "distance_transform",
    "distance_transform_with_indices",
    "extract_contours",
    "foreground_samples",
    "mog2_foreground",
    "silhouette_samples",
]

_MAX_SQ = ((1 << 31) - 64) / 5   # H² + W² bound of the torch EDT's packed 32-bit fields
_MAX_SIDE = int((_MAX_SQ / 2) ** 0.5)
_M16 = 0xFFFF
_BACKENDS = ("auto", "torch", "opencv")


def _as_frames(frames, name: str, ndims: tuple[int, ...]) -> torch.Tensor:
    """Float tensor in [0, 1] of colour frames ``(..., H, W, 3)`` (uint8 scaled by 1/255)."""
    x = _as_tensor(frames, name)
    if x.dim() not in ndims or x.shape[-1] != 3:
        shapes = " or ".join("(" + ", ".join(["T", "H", "W", "3"][4 - d:]) + ")" for d in ndims)
        raise ShapeError(f"{name} must have shape {shapes}, got {tuple(x.shape)}")
    if x.dtype == torch.uint8:
        return x.to(torch.float32) / 255.0
    if not x.is_floating_point():
        raise ShapeError(f"{name} must be uint8 or floating point in [0, 1], got {x.dtype}")
    if not bool(torch.isfinite(x).all()):
        raise ShapeError(f"{name} has non-finite values")
    return x if x.dtype == torch.float64 else x.to(torch.float32)


def _to_uint8_images(frames, name: str) -> np.ndarray:
    """``(T, H, W, 3)`` uint8 numpy array of frames given as uint8 or floats in [0, 1]."""
    x = _as_tensor(frames, name)
    if x.dtype != torch.uint8:
        x = (_as_frames(x, name, (4,)) * 255.0).round().clamp(0, 255).to(torch.uint8)
    if x.dim() != 4 or x.shape[-1] != 3:
        raise ShapeError(f"{name} must have shape (T, H, W, 3), got {tuple(x.shape)}")
    return np.ascontiguousarray(x.cpu().numpy())


# --------------------------------------------------------------------------- exact EDT (torch)
def _first_pass(m: torch.Tensor, nearest: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Along the last axis of ``m (..., L)``: distance to (and index of) the nearest True.

    int32; the distance is > L where the line has no True; ties go to the lower index.
    """
    L = m.shape[-1]
    idx = torch.arange(L, dtype=torch.int32, device=m.device)
    none = -(1 << 20)
    dp = idx - torch.where(m, idx, none).cummax(-1).values           # back to the last True
    dn = torch.where(m.flip(-1), idx, none).cummax(-1).values.flip(-1)
    dn = (L - 1) - idx - dn                                           # on to the next True
    if not nearest:
        return torch.minimum(dp, dn), None
    return torch.minimum(dp, dn), torch.where(dp <= dn, idx - dp, idx + dn)


def _lower_envelope(F: torch.Tensor, n: int, R: int, big: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Stacks of the lower envelope of ``f_i + (j − i)²`` on integers ``j ∈ [0, n)``, per column.

    ``F ((n + 1) R,)`` int64 packs ``c_i << 32 | i << 16`` of row ``i``, column
    ``r`` at ``i R + r``, with ``c_i = f_i + i²`` and ``f_i = big`` where there is
    no parabola (row ``n`` all ``big``). Felzenszwalb–Huttenlocher with integer
    breakpoints: parabola ``q`` beats the stack top from
    ``T = ⌊(c_q − c_top) / (2(q − v_top))⌋ + 1`` on; the top is popped when ``T ≤``
    its own start. Stack slot 0 is a sentinel (never popped, beaten from 0 by
    any real parabola, never by a ``big`` one). Each slot packs
    ``c << 32 | v << 16 | start + 1``. Returns the flat stacks ``((n + 2) R,)``
    and the flat index of each column's top.
    """
    dev = F.device
    S = torch.empty((n + 2) * R, dtype=torch.int64, device=dev)
    S[:R] = (big // 2) << 32
    above = S[R:]                       # writing at ``above[top]`` fills slot top + 1
    ar = torch.arange(R, dtype=torch.int64, device=dev)
    qi, last, top = ar.clone(), n * R + ar, ar.clone()
    it = 0
    while True:
        Pq = F.gather(0, qi)
        P = S.gather(0, top)
        num = (Pq >> 32) - (P >> 32)
        den = ((Pq >> 16) - (P >> 16)) & _M16           # q − v_top (≥ 0, no borrow)
        den <<= 1
        den.clamp_(min=1)
        t = torch.div(num, den, rounding_mode="floor")
        t += 2                                          # start + 1 of parabola q ...
        t.clamp_(1, n + 1)                              # ... on [0, n], n: never in range
        pop = t <= (P & _M16)
        stay = ~pop
        push = (t <= n) & stay
        above.scatter_(0, top, Pq | t)                 # garbage above the top when no push
        top += torch.where(pop, -R, push * R)
        qi += stay * R
        torch.minimum(qi, last, out=qi)
        it += 1
        if it >= n and (it - n) % 8 == 0 and bool((qi >= last).all()):
            return S, top


def _envelope_values(S: torch.Tensor, top: torch.Tensor, n: int, B: int, W: int,
                     dtype: torch.dtype, want_arg: bool):
    """Squared distances ``(B, n, W)`` (in ``dtype``) of the stacks, the winning parabola
    indices ``(n, B·W)`` (or None) and ``empty (B·W,)`` (column without any parabola).
    """
    R = B * W
    dev = S.device
    ar = torch.arange(R, dtype=torch.int64, device=dev)
    k = (top // R).to(torch.int32)                   # top slot, 0 = sentinel only
    start = (S[R:(n + 1) * R].view(n, R) & _M16).to(torch.int32) - 1
    slot = torch.arange(1, n + 1, dtype=torch.int32, device=dev).view(n, 1)
    A = torch.zeros((n + 1, R), dtype=torch.int32, device=dev)
    A.scatter_(0, torch.where(slot <= k, start, n).long(), slot.expand(n, R))  # distinct starts
    out = torch.empty((B, n, W), dtype=dtype, device=dev)
    arg = torch.empty((n, R), dtype=torch.int64, device=dev) if want_arg else None
    cur = A[0]
    for j in range(n):                               # running max: the slot that wins at j
        cur = torch.maximum(cur, A[j])
        P = S.gather(0, cur * R + ar)
        v = (P >> 16) & _M16
        if arg is not None:
            arg[j] = v
        out[:, j, :] = ((P >> 32) - (2 * j) * v + j * j).view(B, W)
    return out, arg, cur == 0


def _edt_torch(mask: torch.Tensor, nearest: bool, dtype: torch.dtype = torch.float32):
    """EDT ``(B, H, W)`` in ``dtype``, nearest ``(B, H, W, 2)`` (x, y) or None, empty ``(B,)``."""
    B, H, W = mask.shape
    if H > W:                                         # loop over the shorter side
        d, near, empty = _edt_torch(mask.transpose(1, 2), nearest, dtype)
        near = None if near is None else near.transpose(1, 2).flip(-1)
        return d.transpose(1, 2), near, empty
    if 5 * (H * H + W * W) + 64 >= (1 << 31):
        raise ShapeError(f"backend 'torch' handles images with H² + W² < {_MAX_SQ:.3g} "
                         f"(about {_MAX_SIDE} px a side), got {H}×{W}; use backend='opencv'")
    n, R = H, B * W
    big = 4 * (H * H + W * W) + 64
    d1, near1 = _first_pass(mask.permute(1, 0, 2), nearest)   # (H, B, W): along rows
    i = torch.arange(n + 1, dtype=torch.int64, device=mask.device).view(n + 1, 1)
    F = torch.full((n + 1, R), big, dtype=torch.int64, device=mask.device)
    F[:n] = torch.where(d1.reshape(n, R) < W, d1.reshape(n, R).to(torch.int64) ** 2, big)
    F += i * i
    F <<= 32
    F |= i << 16
    S, top = _lower_envelope(F.view(-1), n, R, big)
    d, arg, empty = _envelope_values(S, top, n, B, W, dtype, nearest)
    d.sqrt_()
    empty_img = empty.view(B, W)[:, 0]
    if not nearest:
        return d, None, empty_img
    ar = torch.arange(R, dtype=torch.int64, device=mask.device)
    col = near1.reshape(-1).gather(0, (arg * R + ar).reshape(-1)).view(n, B, W).to(torch.int64)
    near = torch.stack([col, arg.view(n, B, W)], -1).permute(1, 0, 2, 3)
    near = torch.where(empty_img.view(B, 1, 1, 1), -1, near)
    return d, near, empty_img


def _edt_opencv(mask: torch.Tensor) -> torch.Tensor:
    """``cv2.distanceTransform(DIST_L2, DIST_MASK_PRECISE)`` of each image, float32 ``(B, H, W)``."""
    bg = np.ascontiguousarray((~mask).cpu().numpy().astype(np.uint8))
    out = np.empty(bg.shape, np.float32)
    for b in range(bg.shape[0]):
        out[b] = cv2.distanceTransform(bg[b], cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return torch.from_numpy(out).to(mask.device)


def _out_dtype(mask, dtype):
    if dtype is not None:
        if not dtype.is_floating_point:
            raise ShapeError(f"dtype must be a floating point dtype, got {dtype}")
        return dtype
    if isinstance(mask, torch.Tensor) and mask.is_floating_point():
        return mask.dtype
    if isinstance(mask, np.ndarray) and mask.dtype == np.float64:
        return torch.float64
    return torch.float32


def distance_transform(mask, *, backend: str = "auto", dtype: torch.dtype | None = None
                       ) -> torch.Tensor:
    """Exact Euclidean distance (pixels) of every pixel to the nearest foreground pixel.

    The distance map ``D(x, y)`` of the thesis' distance-transform likelihood
    (Eq. 2.66); 0 on the foreground. Equals
    ``scipy.ndimage.distance_transform_edt(~mask)`` per image.

    Args:
        mask: ``(..., H, W)`` bool (or numeric, foreground where ``> 0.5``).
        backend: ``"torch"`` (the vectorised exact algorithm of the module
            docstring; any device, float64-exact), ``"opencv"`` (one
            ``cv2.distanceTransform(DIST_L2, DIST_MASK_PRECISE)`` per image on
            the CPU: also exact, float32 arithmetic) or ``"auto"`` (opencv for
            CPU tensors with a float32/16 result, torch otherwise; see
            ``BENCHMARKS.md`` for the speeds).
        dtype: result dtype; default the mask's floating dtype, else float32.

    Returns:
        ``(..., H, W)`` distances in pixels; ``H + W`` on every pixel of an image
        that has no foreground pixel (never inf/NaN).
    """
    if backend not in _BACKENDS:
        raise ShapeError(f"backend must be one of {_BACKENDS}, got {backend!r}")
    out_dtype = _out_dtype(mask, dtype)
    m = _as_mask(mask)
    H, W = m.shape[-2:]
    if m.numel() == 0:
        return torch.zeros(m.shape, dtype=out_dtype, device=m.device)
    flat = m.reshape(-1, H, W)
    if backend == "auto":
        cheap = out_dtype.itemsize <= 4 and m.device.type == "cpu"
        backend = "opencv" if cheap else "torch"
    if backend == "opencv":
        d = _edt_opencv(flat)
        empty = ~flat.reshape(flat.shape[0], -1).any(1)
    else:
        work = torch.float64 if out_dtype == torch.float64 else torch.float32
        d, _, empty = _edt_torch(flat, False, work)
    d = torch.where(empty.view(-1, 1, 1), float(H + W), d)
    return d.to(out_dtype).reshape(m.shape)


def distance_transform_with_indices(mask, *, dtype: torch.dtype | None = None
                                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact Euclidean distance transform and each pixel's nearest foreground pixel.

    For the bidirectional point likelihood (§2.4.1, after Eq. 2.66): the
    nearest image point of every pixel. Torch backend (any device).

    Args:
        mask: ``(..., H, W)`` bool (or numeric, foreground where ``> 0.5``).
        dtype: distance dtype; default the mask's floating dtype, else float32.

    Returns:
        ``dist (..., H, W)`` as :func:`distance_transform`, and
        ``nearest (..., H, W, 2)`` int64 pixel coordinates ``(x, y)`` of a nearest
        foreground pixel (ties broken arbitrarily; ``-1`` in images without
        foreground), so that ``dist == ‖nearest − (x, y)‖``.
    """
    out_dtype = _out_dtype(mask, dtype)
    m = _as_mask(mask)
    H, W = m.shape[-2:]
    if m.numel() == 0:
        return (torch.zeros(m.shape, dtype=out_dtype, device=m.device),
                torch.zeros((*m.shape, 2), dtype=torch.int64, device=m.device))
    work = torch.float64 if out_dtype == torch.float64 else torch.float32
    d, near, empty = _edt_torch(m.reshape(-1, H, W), True, work)
    d = torch.where(empty.view(-1, 1, 1), float(H + W), d)
    return d.to(out_dtype).reshape(m.shape), near.reshape(*m.shape, 2)


# --------------------------------------------------------------------------- background subtraction
def clean_mask(mask, kernel_size: int = 3, min_area: int = 0) -> torch.Tensor:
    """Morphological clean-up of foreground masks: open, close, drop small components.

    ``cv2.morphologyEx`` opening then closing with an elliptic
    ``kernel_size × kernel_size`` element (skipped for ``kernel_size ≤ 1``),
    then removal of 8-connected components of fewer than ``min_area`` pixels.

    Args:
        mask: ``(..., H, W)`` bool (or numeric, foreground where ``> 0.5``).
        kernel_size: structuring element size in pixels.
        min_area: smallest component kept, in pixels.

    Returns:
        ``(..., H, W)`` bool on the mask's device.
    """
    m = _as_mask(mask)
    if kernel_size < 0 or min_area < 0:
        raise ShapeError(f"kernel_size and min_area must be ≥ 0, got {kernel_size}, {min_area}")
    H, W = m.shape[-2:]
    imgs = np.ascontiguousarray(m.reshape(-1, H, W).cpu().numpy().astype(np.uint8))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_size, kernel_size))
    for i, img in enumerate(imgs):
        if kernel_size > 1:
            img = cv2.morphologyEx(img, cv2.MORPH_OPEN, kernel)
            img = cv2.morphologyEx(img, cv2.MORPH_CLOSE, kernel)
        if min_area > 1:
            count, labels, stats, _ = cv2.connectedComponentsWithStats(img, connectivity=8)
            keep = stats[:, cv2.CC_STAT_AREA] >= min_area
            keep[0] = False                            # label 0: the background
            img = keep[labels].astype(np.uint8)
        imgs[i] = img
    return torch.from_numpy(imgs.astype(bool)).reshape(m.shape).to(m.device)


class GaussianBackgroundModel:
    """Per-pixel Gaussian background model with diagonal colour covariance (§2.4.1, Eq. 2.62).

    ``fit`` learns the mean ``μ (H, W, 3)`` and variance ``σ² (H, W, 3)`` of each
    pixel from background frames; ``foreground`` marks pixels whose Mahalanobis
    distance ``d = (Σ_c (I_c − μ_c)² / σ_c²)^½`` exceeds ``threshold_sigma``
    (the thresholded subtraction ``S = |I − B| > ε`` of §2.4.1 in units of the
    pixel's own noise). Under the background hypothesis ``d²`` follows χ²(3), so
    3σ leaves ≈ 2.9 % isolated false positives, which the morphological
    clean-up (:func:`clean_mask`) removes.

    Shadow suppression (optional, after Horprasert et al. 1999): with the
    brightness ratio ``α = Σ I μ/σ² / Σ μ²/σ²`` (the scale of the background
    colour that best explains the pixel) and the chromaticity distortion
    ``CD = ‖(I − α μ) / σ‖``, a pixel is a shadow — and not foreground — when
    it is darker with the chromaticity kept: ``α ∈ [shadow_brightness]`` and
    ``CD ≤ shadow_chroma_sigma``. Foreground that is a darker version of the
    background colour (grey on grey) is then lost too.

    Frames are ``uint8`` (scaled to [0, 1]) or floats in [0, 1]; ``min_std`` is
    in those units (default 2/255, a floor that keeps σ of noise-free pixels
    positive).
    """

    def __init__(self, min_std: float = 2.0 / 255.0, kernel_size: int = 3, min_area: int = 50,
                 shadow_brightness: tuple[float, float] = (0.4, 0.95),
                 shadow_chroma_sigma: float = 3.0):
        if not min_std > 0:
            raise ShapeError(f"min_std must be > 0, got {min_std}")
        lo, hi = shadow_brightness
        if not 0 <= lo < hi:
            raise ShapeError(f"shadow_brightness must be (low, high), 0 ≤ low < high, got "
                             f"{shadow_brightness}")
        self.min_std = float(min_std)
        self.kernel_size = int(kernel_size)
        self.min_area = int(min_area)
        self.shadow_brightness = (float(lo), float(hi))
        self.shadow_chroma_sigma = float(shadow_chroma_sigma)
        self.mean: torch.Tensor | None = None
        self.var: torch.Tensor | None = None

    def fit(self, frames) -> GaussianBackgroundModel:
        """Learn ``mean``/``var`` ``(H, W, 3)`` from background ``frames (N, H, W, 3)``, N ≥ 2."""
        x = _as_frames(frames, "frames", (4,))
        if x.shape[0] < 2:
            raise ShapeError(f"fit needs at least 2 background frames, got {x.shape[0]}")
        self.mean = x.mean(0)
        self.var = x.var(0, unbiased=True).clamp_min(self.min_std ** 2)
        return self

    def _frames(self, frames) -> torch.Tensor:
        if self.mean is None:
            raise ShapeError("GaussianBackgroundModel.fit must be called first")
        x = _as_frames(frames, "frames", (3, 4))
        if x.shape[-3:] != self.mean.shape:
            raise ShapeError(f"frames must be (..., {', '.join(map(str, self.mean.shape))}) "
                             f"like the fitted background, got {tuple(x.shape)}")
        return x.to(self.mean.device, self.mean.dtype)

    def mahalanobis(self, frames) -> torch.Tensor:
        """Mahalanobis distance ``(…, H, W)`` (σ units) of ``frames (…, H, W, 3)``, … = () or (T,)."""
        x = self._frames(frames)
        return (((x - self.mean) ** 2) / self.var).sum(-1).sqrt()

    def shadow(self, frames) -> torch.Tensor:
        """Bool ``(…, H, W)``: pixels explained as darkened background (see the class docstring)."""
        x = self._frames(frames)
        w = self.mean / self.var
        alpha = (x * w).sum(-1) / (self.mean * w).sum(-1).clamp_min(1e-12)
        cd = ((((x - alpha[..., None] * self.mean) ** 2) / self.var).sum(-1)).sqrt()
        lo, hi = self.shadow_brightness
        return (alpha >= lo) & (alpha <= hi) & (cd <= self.shadow_chroma_sigma)

    def foreground(self, frames, threshold_sigma: float = 3.0, *, suppress_shadows: bool = False,
                   clean: bool = True) -> torch.Tensor:
        """Foreground masks ``(…, H, W)`` bool of ``frames (…, H, W, 3)`` (… = () or (T,)).

        Mahalanobis distance above ``threshold_sigma``, minus shadows when
        ``suppress_shadows``, then :func:`clean_mask` with the model's
        ``kernel_size`` and ``min_area`` when ``clean``.
        """
        fg = self.mahalanobis(frames) > threshold_sigma
        if suppress_shadows:
            fg &= ~self.shadow(frames)
        return clean_mask(fg, self.kernel_size, self.min_area) if clean else fg


def mog2_foreground(frames, *, history: int = 500, var_threshold: float = 16.0,
                    detect_shadows: bool = True, warmup=None, learning_rate: float = -1.0,
                    kernel_size: int = 3, min_area: int = 50) -> torch.Tensor:
    """Foreground masks from OpenCV's adaptive Gaussian-mixture subtractor (MOG2, §2.4.1).

    ``cv2.createBackgroundSubtractorMOG2(history, varThreshold, detectShadows)``
    is applied to ``warmup`` (background frames whose masks are discarded),
    then to ``frames`` in order. With ``detect_shadows`` the pixels MOG2 labels
    as shadow (value 127) count as background. The masks are cleaned by
    :func:`clean_mask`.

    Args:
        frames: ``(T, H, W, 3)`` uint8 or floats in [0, 1].
        warmup: optional ``(N, H, W, 3)`` background frames, same format.
        learning_rate: MOG2's learning rate (−1: automatic, 1/history).

    Returns:
        ``(T, H, W)`` bool on the frames' device.
    """
    imgs = _to_uint8_images(frames, "frames")
    device = frames.device if isinstance(frames, torch.Tensor) else torch.device("cpu")
    sub = cv2.createBackgroundSubtractorMOG2(history=int(history), varThreshold=float(var_threshold),
                                             detectShadows=bool(detect_shadows))
    if warmup is not None:
        warm = _to_uint8_images(warmup, "warmup")
        if warm.shape[1:] != imgs.shape[1:]:
            raise ShapeError(f"warmup frames {warm.shape[1:]} differ from frames {imgs.shape[1:]}")
        for img in warm:
            sub.apply(img, learningRate=learning_rate)
    masks = np.stack([sub.apply(img, learningRate=learning_rate) == 255 for img in imgs])
    return clean_mask(torch.from_numpy(masks), kernel_size, min_area).to(device)
