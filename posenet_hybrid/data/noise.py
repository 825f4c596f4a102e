"""Outdoor segmentation noise and illumination changes of the synthetic benchmark.

The thesis' outdoor sequences (§5.5, Fig. 5.11–5.12) have "illumination
changes, shadows, reflections and background clutter": silhouettes from
background subtraction are eroded or bloated, holed, cluttered by background
blobs and shadows, and now and then fail in one camera. ``../shared/BENCHMARK.md``
fixes the outdoor suite's corruption per frame and camera:

* erosion or dilation of 1–3 px (elliptic structuring element);
* holes covering ~5 % of the body (random elliptic holes until 5 % is removed);
* 2–5 clutter blobs of 100–800 px each, touching the body or within 8 px of it;
* a shadow blob at the feet (the projection of a ground ellipse, see
  :func:`shadow_polygon`, or an ellipse under the lowest body pixels);
* in 2 % of the frames one camera's mask is badly broken (cut in half,
  merged with a huge blob, or mostly missing);

and colour images get a global illumination change of ±25 % over time
(:func:`illumination_gains`). All of it is deterministic from a seed: frame
``t``, camera ``c`` draws from its own :class:`numpy.random.Generator` spawned
from ``numpy.random.SeedSequence(seed)``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import torch

from ..errors import ShapeError

__all__ = ["SilhouetteNoise", "NoiseReport", "corrupt_mask", "break_mask", "corrupt_silhouettes",
           "shadow_polygon", "illumination_gains", "apply_illumination"]


@dataclass(frozen=True)
class SilhouetteNoise:
    """Settings of the outdoor silhouette corruption (defaults: BENCHMARK.md, version 1).

    Attributes:
        morph_px: range of the erosion/dilation radius in pixels (inclusive).
        hole_fraction: share of the body's pixels removed by holes.
        clutter_count: range of the number of clutter blobs (inclusive).
        clutter_area: range of a blob's area in pixels.
        clutter_gap_px: largest gap between a blob and the body (0 = touching).
        shadow: add a shadow blob at the feet.
        broken_fraction: share of frames in which one camera's mask is badly broken.
    """

    morph_px: tuple[int, int] = (1, 3)
    hole_fraction: float = 0.05
    clutter_count: tuple[int, int] = (2, 5)
    clutter_area: tuple[float, float] = (100.0, 800.0)
    clutter_gap_px: float = 8.0
    shadow: bool = True
    broken_fraction: float = 0.02

    def to_dict(self) -> dict:
        """JSON-ready settings."""
        return asdict(self)


@dataclass
class NoiseReport:
    """What :func:`corrupt_silhouettes` did, per frame ``t`` and camera ``c``.

    Attributes:
        morph: ``(T, C)`` int, signed radius: ``+r`` dilation, ``−r`` erosion, 0 none.
        hole_fraction: ``(T, C)`` share of the (morphed) body removed by holes.
        clutter_areas: ``[t][c]`` list of blob areas (pixels).
        clutter_gaps: ``[t][c]`` list of blob gaps to the body (pixels, 0 = touching).
        shadow_area: ``(T, C)`` shadow pixels added outside the body.
        broken: ``(t, c, mode)`` of the badly broken masks.
    """

    morph: np.ndarray
    hole_fraction: np.ndarray
    clutter_areas: list = field(default_factory=list)
    clutter_gaps: list = field(default_factory=list)
    shadow_area: np.ndarray | None = None
    broken: list = field(default_factory=list)

    def summary(self) -> dict:
        """JSON-ready summary (for ``meta.json``): broken masks and mean statistics."""
        n_blobs = [len(a) for row in self.clutter_areas for a in row]
        return {"broken": [[int(t), int(c), m] for t, c, m in self.broken],
                "mean_hole_fraction": float(np.mean(self.hole_fraction)) if self.hole_fraction.size
                else 0.0,
                "mean_clutter_blobs": float(np.mean(n_blobs)) if n_blobs else 0.0,
                "dilated_share": float(np.mean(self.morph > 0)) if self.morph.size else 0.0}


_MIN_ASPECT = 0.35  # smallest minor/major axis ratio of a clutter blob


def _as_mask(mask, name="mask") -> np.ndarray:
    m = mask.detach().cpu().numpy() if torch.is_tensor(mask) else np.asarray(mask)
    if m.dtype != bool:
        raise ShapeError(f"{name} must be boolean, got {m.dtype}")
    return m


def _ellipse_patch(shape, centre, axes, angle_deg) -> tuple[tuple[slice, slice], np.ndarray]:
    """Filled ellipse (centre ``(x, y)``, semi-axes ``(a, b)`` px) clipped to an image of ``shape``.

    Returns the image window ``(rows, cols)`` slices and the bool patch inside it
    (drawn by OpenCV with 4 bits of sub-pixel precision).
    """
    H, W = shape
    r = max(axes) + 2
    x0, x1 = max(int(math.floor(centre[0] - r)), 0), min(int(math.ceil(centre[0] + r)) + 1, W)
    y0, y1 = max(int(math.floor(centre[1] - r)), 0), min(int(math.ceil(centre[1] + r)) + 1, H)
    win = (slice(y0, max(y1, y0)), slice(x0, max(x1, x0)))
    if x1 <= x0 or y1 <= y0:
        return win, np.zeros((max(y1 - y0, 0), max(x1 - x0, 0)), dtype=bool)
    img = np.zeros((y1 - y0, x1 - x0), np.uint8)
    s = 16
    cv2.ellipse(img, (int(round((centre[0] - x0) * s)), int(round((centre[1] - y0) * s))),
                (max(int(round(axes[0] * s)), 1), max(int(round(axes[1] * s)), 1)),
                float(angle_deg), 0, 360, 1, -1, cv2.LINE_8, 4)
    return win, img.astype(bool)


def _ellipse(shape, centre, axes, angle_deg) -> np.ndarray:
    """Boolean filled ellipse in a full image of ``shape`` (see :func:`_ellipse_patch`)."""
    out = np.zeros(shape, dtype=bool)
    win, patch = _ellipse_patch(shape, centre, axes, angle_deg)
    out[win] = patch
    return out


def _distance_to(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (px) of every pixel to the nearest True pixel of ``mask``."""
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def _morph(m: np.ndarray, rng, cfg: SilhouetteNoise) -> tuple[np.ndarray, int]:
    r = int(rng.integers(cfg.morph_px[0], cfg.morph_px[1] + 1))
    if r <= 0:
        return m, 0
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    if rng.random() < 0.5:
        return cv2.erode(m.astype(np.uint8), k).astype(bool), -r
    return cv2.dilate(m.astype(np.uint8), k).astype(bool), r


def _holes(m: np.ndarray, rng, fraction: float) -> tuple[np.ndarray, float]:
    """Carve elliptic holes centred on body pixels until ``fraction`` of the body is gone."""
    area = int(m.sum())
    target = fraction * area
    if area == 0 or target < 1:
        return m, 0.0
    out = m.copy()
    ys, xs = np.nonzero(m)
    removed = 0
    for _ in range(200):
        remaining = target - removed
        if remaining < 1.5:
            break
        a_h = min(remaining, max(0.3 * target, 4.0)) * rng.uniform(0.5, 1.0)
        asp = rng.uniform(0.5, 1.0)
        a = math.sqrt(max(a_h, 1.0) / (math.pi * asp))
        i = int(rng.integers(len(xs)))
        win, patch = _ellipse_patch(m.shape, (xs[i], ys[i]), (a, a * asp), rng.uniform(0, 180))
        hole = patch & out[win]
        n = int(hole.sum())
        if removed + n > target * 1.1 + 1:
            continue
        out[win] &= ~hole
        removed += n
    return out, removed / area


def _clutter(m: np.ndarray, body: np.ndarray, rng, cfg: SilhouetteNoise):
    """Add 2–5 blobs of 100–800 px within ``clutter_gap_px`` of ``body``; returns areas, gaps."""
    H, W = m.shape
    out = m.copy()
    if not body.any():
        return out, [], []
    dist = _distance_to(body)
    edge = body & ~cv2.erode(body.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    ey, ex = np.nonzero(edge)
    n = int(rng.integers(cfg.clutter_count[0], cfg.clutter_count[1] + 1))
    areas, gaps = [], []
    for _ in range(n):
        for _try in range(60):
            target = rng.uniform(*cfg.clutter_area)
            asp = rng.uniform(_MIN_ASPECT, 1.0)
            a = math.sqrt(target / (math.pi * asp))
            i = int(rng.integers(len(ex)))
            ang = rng.uniform(0, 2 * math.pi)
            reach = rng.uniform(0.5 * a * asp, a + cfg.clutter_gap_px)
            c = (ex[i] + reach * math.cos(ang), ey[i] + reach * math.sin(ang))
            win, blob = _ellipse_patch((H, W), c, (a, a * asp), rng.uniform(0, 180))
            size = int(blob.sum())
            if not cfg.clutter_area[0] <= size <= cfg.clutter_area[1]:
                continue
            gap = float(dist[win][blob].min())
            if gap > cfg.clutter_gap_px or (blob & body[win]).sum() > 0.5 * size:
                continue
            out[win] |= blob
            areas.append(size)
            gaps.append(gap)
            break
    return out, areas, gaps


def _fallback_shadow(body: np.ndarray, rng) -> np.ndarray:
    """An ellipse under the lowest body pixels (when no ground polygon is given)."""
    ys, xs = np.nonzero(body)
    if len(ys) == 0:
        return np.zeros_like(body)
    top, bottom = ys.min(), ys.max()
    low = ys >= bottom - max(2, int(0.05 * (bottom - top + 1)))
    x0, x1 = xs[low].min(), xs[low].max()
    half = 0.5 * (x1 - x0 + 1) + 0.15 * (bottom - top + 1) * rng.uniform(0.6, 1.2)
    return _ellipse(body.shape, (0.5 * (x0 + x1) + rng.uniform(-0.3, 0.3) * half, bottom),
                    (half, max(2.0, 0.035 * (bottom - top + 1))), 0.0)


def corrupt_mask(mask, rng: np.random.Generator, cfg: SilhouetteNoise | None = None,
                 shadow=None) -> tuple[np.ndarray, dict]:
    """One camera's silhouette with the regular outdoor noise (BENCHMARK.md; §5.5).

    In order: erosion or dilation by ``r ∈ [1, 3]`` px (equal odds), holes
    removing ``hole_fraction`` of the body, 2–5 clutter blobs of 100–800 px
    whose nearest pixel is at most ``clutter_gap_px`` from the body (at most
    half of a blob inside it), and the shadow (the polygon ``shadow`` filled,
    else :func:`_fallback_shadow`).

    Args:
        mask: ``(H, W)`` bool clean silhouette.
        rng: the frame's random generator.
        cfg: settings (default :class:`SilhouetteNoise`).
        shadow: ``(K, 2)`` pixel polygon of the shadow, or None.

    Returns:
        The noisy ``(H, W)`` bool mask and ``{"morph", "hole_fraction",
        "clutter_areas", "clutter_gaps", "shadow_area"}``.
    """
    cfg = cfg or SilhouetteNoise()
    m = _as_mask(mask)
    if m.ndim != 2:
        raise ShapeError(f"mask must be (H, W), got {m.shape}")
    body, r = _morph(m, rng, cfg)
    # holes and clutter stay within a window around the body (faster, same result): blobs
    # reach at most 2·(largest semi-axis) + gap beyond the body
    x, y, w, h = cv2.boundingRect(body.astype(np.uint8))
    reach = int(math.ceil(2 * math.sqrt(cfg.clutter_area[1] / (math.pi * _MIN_ASPECT))
                          + cfg.clutter_gap_px)) + 4
    win = (slice(max(y - reach, 0), y + h + reach), slice(max(x - reach, 0), x + w + reach))
    out = body.copy()
    out[win], frac = _holes(body[win], rng, cfg.hole_fraction)
    out[win], areas, gaps = _clutter(out[win], body[win], rng, cfg)
    shadow_area = 0
    if cfg.shadow and body.any():
        if shadow is not None:
            poly = np.asarray(shadow, dtype=np.float64)
            if poly.ndim != 2 or poly.shape[1] != 2 or not np.isfinite(poly).all():
                raise ShapeError(f"shadow must be a finite (K, 2) polygon, got {poly.shape}")
            sh = np.zeros(m.shape, np.uint8)
            cv2.fillPoly(sh, [np.round(poly * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
            sh = sh.astype(bool)
        else:
            sh = _fallback_shadow(body, rng)
        shadow_area = int((sh & ~out).sum())
        out |= sh
    return out, {"morph": r, "hole_fraction": frac, "clutter_areas": areas,
                 "clutter_gaps": gaps, "shadow_area": shadow_area}


BROKEN_MODES = ("cut", "merge", "missing")
"""How a badly broken mask fails: half of the body cut away along a line, merged with a
blob larger than the body, or mostly missing (a segmentation failure)."""


def break_mask(mask, rng: np.random.Generator) -> tuple[np.ndarray, str]:
    """A badly broken version of ``mask (H, W)`` bool; returns it and the mode used.

    ``cut``: the body pixels on one side of a random line are removed (40–70 %
    of them); ``merge``: a blob of 1–2× the body's area is joined to the body,
    at least 70 % of it outside; ``missing``: only 2–10 % of the body survives,
    in fragments. Each leaves the IoU with the input at most 0.6.
    """
    m = _as_mask(mask).copy()
    mode = BROKEN_MODES[int(rng.integers(len(BROKEN_MODES)))]
    ys, xs = np.nonzero(m)
    A = len(ys)
    H, W = m.shape
    if A == 0:
        return m, mode
    if mode == "cut":
        ang = rng.uniform(0, 2 * math.pi)
        proj = xs * math.cos(ang) + ys * math.sin(ang)
        k = int(round(rng.uniform(0.4, 0.7) * A))
        drop = np.argsort(proj, kind="stable")[:k]
        m[ys[drop], xs[drop]] = False
    elif mode == "merge":
        dist = _distance_to(m)
        cy, cx = ys.mean(), xs.mean()
        for _ in range(200):
            target = rng.uniform(1.0, 2.0) * A
            asp = rng.uniform(0.5, 1.0)
            a = math.sqrt(target / (math.pi * asp))
            ang = rng.uniform(0, 2 * math.pi)
            c = (cx + a * math.cos(ang), cy + a * math.sin(ang))
            blob = _ellipse((H, W), c, (a, a * asp), rng.uniform(0, 180))
            outside = (blob & ~m).sum()
            if outside >= 0.7 * A and dist[blob].min() <= 1.0:
                m |= blob
                break
        else:
            mode = "missing"
    if mode == "missing":
        keep_share = rng.uniform(0.02, 0.10)
        frag = np.zeros_like(m)
        order = rng.permutation(A)
        i = 0
        kept = 0
        while kept < keep_share * A and i < A:
            y, x = ys[order[i]], xs[order[i]]
            win, patch = _ellipse_patch((H, W), (x, y), (rng.uniform(1, 4), rng.uniform(1, 4)),
                                        0.0)
            kept += int((patch & m[win] & ~frag[win]).sum())
            frag[win] |= patch
            i += 1
        m &= frag
    return m, mode


def corrupt_silhouettes(masks, seed: int = 0, cfg: SilhouetteNoise | None = None,
                        shadows=None) -> tuple[torch.Tensor, NoiseReport]:
    """The outdoor suite's noisy silhouettes of a whole sequence (BENCHMARK.md; §5.5).

    Every frame and camera gets :func:`corrupt_mask`; then
    ``⌊broken_fraction · T + ½⌋`` distinct frames (4 of 200 for 2 %) have one
    random camera's mask replaced by :func:`break_mask` of its noisy version.

    Args:
        masks: ``(T, C, H, W)`` bool clean silhouettes (tensor or array).
        seed: all randomness derives from it.
        cfg: settings (default :class:`SilhouetteNoise`).
        shadows: optional ``(T, C, K, 2)`` pixel polygons of the shadow (NaN
            rows for a camera that does not see it), see :func:`shadow_polygon`.

    Returns:
        ``(T, C, H, W)`` bool tensor and a :class:`NoiseReport`.
    """
    cfg = cfg or SilhouetteNoise()
    m = _as_mask(masks, "masks")
    if m.ndim != 4:
        raise ShapeError(f"masks must be (T, C, H, W), got {m.shape}")
    T, C = m.shape[:2]
    if shadows is not None:
        shadows = np.asarray(shadows, dtype=np.float64)
        if shadows.ndim != 4 or shadows.shape[:2] != (T, C) or shadows.shape[3] != 2:
            raise ShapeError(f"shadows must be ({T}, {C}, K, 2), got {shadows.shape}")
    root = np.random.SeedSequence(seed)
    frame_seeds, broken_seed = root.spawn(2)
    gens = frame_seeds.spawn(T * C)
    out = np.empty_like(m)
    rep = NoiseReport(np.zeros((T, C), np.int64), np.zeros((T, C)),
                      [[None] * C for _ in range(T)], [[None] * C for _ in range(T)],
                      np.zeros((T, C), np.int64), [])
    for t in range(T):
        for c in range(C):
            rng = np.random.default_rng(gens[t * C + c])
            sh = None
            if shadows is not None and np.isfinite(shadows[t, c]).all():
                sh = shadows[t, c]
            out[t, c], info = corrupt_mask(m[t, c], rng, cfg, sh)
            rep.morph[t, c] = info["morph"]
            rep.hole_fraction[t, c] = info["hole_fraction"]
            rep.clutter_areas[t][c] = info["clutter_areas"]
            rep.clutter_gaps[t][c] = info["clutter_gaps"]
            rep.shadow_area[t, c] = info["shadow_area"]
    rng = np.random.default_rng(broken_seed)
    n_broken = int(math.floor(cfg.broken_fraction * T + 0.5))
    for t in sorted(rng.choice(T, size=min(n_broken, T), replace=False).tolist()):
        c = int(rng.integers(C))
        out[t, c], mode = break_mask(out[t, c], rng)
        rep.broken.append((t, c, mode))
    return torch.from_numpy(out), rep


def shadow_polygon(feet, rig, sun_azimuth: float, length: float = 0.5, width: float = 0.25,
                   ground: float = 0.0, n: int = 24) -> np.ndarray:
    """Pixel polygons of a shadow on the ground at the feet, in every camera.

    The shadow is an ellipse on the plane ``z = ground``: semi-axes ``length/2``
    along the shadow direction ``(cos ψ, sin ψ)`` (ψ = ``sun_azimuth`` + π) and
    ``width/2`` across, its near end at the feet, sampled at ``n`` points and
    projected with Eq. (3.4). Cameras that see part of it behind them get NaN.

    Args:
        feet: ``(T, 3)`` ground position under the feet per frame (metres).
        rig: :class:`~posenet_hybrid.geometry.camera.CameraRig`.
        sun_azimuth: azimuth of the sun (radians).
        length, width: shadow size (metres).
        ground: ground height (metres).

    Returns:
        ``(T, C, n, 2)`` float64 pixel polygons.
    """
    f = np.asarray(feet.detach().cpu().numpy() if torch.is_tensor(feet) else feet, np.float64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ShapeError(f"feet must be (T, 3), got {f.shape}")
    d = np.array([math.cos(sun_azimuth + math.pi), math.sin(sun_azimuth + math.pi), 0.0])
    e = np.array([-d[1], d[0], 0.0])
    s = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = (0.5 * length * np.cos(s))[:, None] * d + (0.5 * width * np.sin(s))[:, None] * e
    pts = f[:, None, :] + 0.5 * length * d + ring  # (T, n, 3)
    pts[..., 2] = ground
    P = rig.projection_matrices.detach().cpu().double().numpy()
    h = np.einsum("cij,tnj->tcni", P[:, :, :3], pts) + P[None, :, None, :, 3]
    z = h[..., 2:]
    uv = h[..., :2] / np.where(np.abs(z) < 1e-9, 1e-9, z)
    return np.where((z > 1e-2).all(-2, keepdims=True), uv, np.nan)


def illumination_gains(T: int, fps: float, seed: int = 0, amplitude: float = 0.25,
                       periods_s: tuple[float, float] = (3.0, 15.0)) -> np.ndarray:
    """Global illumination factor per frame, ``(T,)`` float64 in ``[1 − amplitude, 1 + amplitude]``.

    A sum of three sinusoids with random periods in ``periods_s`` (seconds),
    phases and weights (clouds passing), shifted to zero mean and scaled so
    its largest deviation is exactly ``amplitude`` (BENCHMARK.md: ±25 %).
    ``T = 1`` gives ``[1]``.
    """
    if int(T) < 1 or not fps > 0 or not 0 <= amplitude < 1:
        raise ShapeError(f"need T >= 1, fps > 0 and 0 <= amplitude < 1, got {T}, {fps}, "
                         f"{amplitude}")
    rng = np.random.default_rng(seed)
    t = np.arange(int(T)) / fps
    s = np.zeros(int(T))
    for _ in range(3):
        s += rng.uniform(0.3, 1.0) * np.sin(2 * math.pi * t / rng.uniform(*periods_s)
                                            + rng.uniform(0, 2 * math.pi))
    s -= s.mean()
    peak = np.abs(s).max()
    return 1.0 + (amplitude * s / peak if peak > 1e-12 else s * 0)


def apply_illumination(images: np.ndarray, gains) -> np.ndarray:
    """``images (T, ..., 3)`` uint8 scaled by ``gains (T,)``, rounded and clipped to [0, 255]."""
    im = np.asarray(images)
    g = np.asarray(gains, dtype=np.float64)
    if im.dtype != np.uint8 or g.shape != im.shape[:1]:
        raise ShapeError(f"images must be uint8 (T, ...) and gains (T,), got {im.dtype} "
                         f"{im.shape}, {g.shape}")
    out = np.empty_like(im)
    for t in range(len(im)):  # frame by frame: a float copy of the whole stack is large
        out[t] = np.clip(np.round(im[t] * g[t]), 0, 255).astype(np.uint8)
    return out
