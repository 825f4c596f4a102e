"""Rasterisation of the body mesh for data generation: silhouettes and shaded colour images.

Thesis §4.2 and §5.4.4 take binary silhouettes (and colour images) of the actor
from every camera; the synthetic benchmark renders them from the posed
:class:`~posenet_hybrid.body.mesh.BodyMesh` with the pinhole model of Eq. (3.4)–(3.8).

Rasterisation: every triangle is projected (one contraction with the stacked
``K[R|t]`` of all cameras, no loop), triangles with a vertex closer than
``near`` to a camera plane (behind it) are dropped, and a pixel belongs to a
triangle when its centre — at integer coordinates, as in OpenCV — lies inside
it or on its boundary (edge functions in float64, no anti-aliasing). The
candidate pixels of all triangles (their bounding boxes) are tested at once
with numpy. (OpenCV's ``fillPoly`` fills many polygons with the even-odd
rule, which punches holes where two triangles overlap; the union of
triangles needs a per-triangle fill, which this vectorised test gives
without a Python loop over triangles.)

Colour images use the painter's algorithm — faces sorted far→near by their
mean depth per camera, the nearest covering face wins each pixel — with
Lambertian shading from the face normals (``ambient + (1 − ambient)·max(0, n·l)``)
on top of a static textured background per camera.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..errors import ShapeError
from ..geometry.camera import CameraRig

__all__ = ["render_silhouettes", "render_colour", "make_background", "rasterize",
           "DEFAULT_LIGHT", "DEFAULT_AMBIENT"]

DEFAULT_LIGHT = (0.35, 0.25, 1.0)
"""Direction towards the light in the world frame (normalised when used): from above, front-left."""
DEFAULT_AMBIENT = 0.35
"""Share of the colour lit regardless of the face orientation."""
_CHUNK = 4_000_000  # candidate pixels per numpy batch


def _numpy(x, name: str, dtype=np.float64) -> np.ndarray:
    if torch.is_tensor(x):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"{name} must be an array of numbers: {e}") from None


def _check_inputs(vertices, faces, rig: CameraRig):
    v = _numpy(vertices, "vertices")
    if v.ndim < 2 or v.shape[-1] != 3 or v.shape[-2] == 0:
        raise ShapeError(f"vertices must have shape (V, 3) or (..., V, 3), got {v.shape}")
    if not np.isfinite(v).all():
        raise ShapeError("vertices must be finite")
    f = _numpy(faces, "faces", np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= v.shape[-2]:
        raise ShapeError(f"faces must be (F, 3) indices into {v.shape[-2]} vertices, got "
                         f"shape {f.shape}")
    if not isinstance(rig, CameraRig):
        raise ShapeError(f"rig must be a CameraRig, got {type(rig).__name__}")
    if len(set(rig.widths)) != 1 or len(set(rig.heights)) != 1:
        raise ShapeError("rendering needs all cameras of the rig to have the same image size, "
                         f"got {list(zip(rig.widths, rig.heights, strict=True))}")
    return v, f, rig.widths[0], rig.heights[0]


def _project(v: np.ndarray, rig: CameraRig) -> tuple[np.ndarray, np.ndarray]:
    """``v (N, V, 3)`` → ``uv (N, C, V, 2)``, ``z (N, C, V)`` in float64 (Eq. 3.4)."""
    P = rig.projection_matrices.detach().cpu().double().numpy()  # (C, 3, 4)
    h = v[:, None] @ P[:, :, :3].transpose(0, 2, 1)[None] + P[None, :, None, :, 3]
    z = h[..., 2]
    zs = np.where(np.abs(z) < 1e-12, 1e-12, z)
    return h[..., :2] / zs[..., None], z


def rasterize(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, width: int, height: int,
              near: float = 1e-2, cull_backfaces: bool = False, orientation: int = -1):
    """Pixels covered by the projected triangles of a batch of images.

    Args:
        uv: ``(M, V, 2)`` pixel coordinates of the vertices in ``M`` images.
        z: ``(M, V)`` their depths (metres); a face with a vertex at ``z < near`` is dropped.
        faces: ``(F, 3)`` vertex indices.
        width, height: image size.
        cull_backfaces: drop faces whose projection winds against ``orientation``
            (for a closed mesh with outward normals the remaining front faces
            cover exactly the same pixels).
        orientation: sign of the projected signed area ``cross(b − a, c − a)``
            (image axes x right, y down) of a front face. A face whose outward
            normal (right-hand rule on its vertex order, as in trimesh) points
            towards the camera has a negative area in these axes: ``−1``.

    Returns:
        ``(image (K,), pixel (K,), face (K,))`` int64 arrays, one row per covered
        (image, pixel, face) triple; ``pixel = y·width + x``. A pixel is covered
        when its centre ``(x, y)`` is inside the triangle or on its boundary.
    """
    F = faces.shape[0]
    u, v = np.ascontiguousarray(uv[..., 0]), np.ascontiguousarray(uv[..., 1])
    f0, f1, f2 = faces[:, 0], faces[:, 1], faces[:, 2]
    # np.take keeps C order (u[:, f] would be column-major and ravel() would copy it)
    ua, ub, uc = (np.take(u, f, axis=1).ravel() for f in (f0, f1, f2))
    va, vb, vc = (np.take(v, f, axis=1).ravel() for f in (f0, f1, f2))
    zn = z > near
    keep = (np.take(zn, f0, axis=1) & np.take(zn, f1, axis=1) & np.take(zn, f2, axis=1)).ravel()
    area = (ub - ua) * (vc - va) - (vb - va) * (uc - ua)
    keep &= np.abs(area) > 1e-12
    if cull_backfaces:
        keep &= area * orientation > 0
    x0 = np.maximum(np.ceil(np.minimum(np.minimum(ua, ub), uc) - 1e-9), 0)
    x1 = np.minimum(np.floor(np.maximum(np.maximum(ua, ub), uc) + 1e-9), width - 1)
    y0 = np.maximum(np.ceil(np.minimum(np.minimum(va, vb), vc) - 1e-9), 0)
    y1 = np.minimum(np.floor(np.maximum(np.maximum(va, vb), vc) + 1e-9), height - 1)
    keep &= (x1 >= x0) & (y1 >= y0)
    sel = np.flatnonzero(keep)
    tri = np.stack([ua[sel], va[sel], ub[sel], vb[sel], uc[sel], vc[sel]], -1).reshape(-1, 3, 2)
    area = area[sel]
    lo = np.stack([x0[sel], y0[sel]], -1).astype(np.int64)
    span = np.stack([x1[sel], y1[sel]], -1).astype(np.int64) - lo + 1
    counts = span[:, 0] * span[:, 1]
    cum = np.cumsum(counts)
    out_i, out_p, out_f = [], [], []
    start = 0
    while start < len(sel):  # batches of about _CHUNK candidate pixels
        done = int(cum[start - 1]) if start else 0
        stop = max(int(np.searchsorted(cum, done + _CHUNK, side="right")), start + 1)
        cc = counts[start:stop]
        rep = np.repeat(np.arange(start, stop), cc)
        k = np.arange(len(rep)) - np.repeat(cum[start:stop] - cc - done, cc)
        nx = span[rep, 0]
        px = lo[rep, 0] + k % nx
        py = lo[rep, 1] + k // nx
        T = tri[rep]  # (K, 3, 2)
        sgn = np.sign(area[rep])
        inside = np.ones(len(rep), dtype=bool)
        for e in range(3):
            p0, p1 = T[:, e], T[:, (e + 1) % 3]
            ef = (p1[:, 0] - p0[:, 0]) * (py - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (px - p0[:, 0])
            inside &= sgn * ef >= 0
        g = sel[rep[inside]]
        out_i.append(g // F)
        out_f.append(g % F)
        out_p.append((py * width + px)[inside])
        start = stop
    if not out_i:
        e = np.zeros(0, dtype=np.int64)
        return e, e.copy(), e.copy()
    return np.concatenate(out_i), np.concatenate(out_p), np.concatenate(out_f)


def _lead(v: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    return v.reshape(-1, *v.shape[-2:]), tuple(v.shape[:-2])


def render_silhouettes(vertices, faces, rig: CameraRig, near: float = 1e-2,
                       cull_backfaces: bool = False, batch: int = 16) -> torch.Tensor:
    """Binary silhouettes of a triangle mesh in every camera (§4.2, §5.4.4; Eq. 3.4).

    Args:
        vertices: ``(V, 3)`` or ``(..., V, 3)`` world points (metres), tensor or array.
        faces: ``(F, 3)`` vertex indices.
        rig: the cameras (all of one image size ``W×H``).
        near: faces with a vertex closer than this to a camera plane, or behind
            it, are dropped (metres).
        cull_backfaces: skip faces turned away from the camera; exact for closed
            meshes with outward normals (counter-clockwise winding), about twice as fast.
        batch: poses rasterised per numpy batch (memory bound).

    Returns:
        ``(..., C, H, W)`` bool tensor, True where a pixel centre lies inside a
        projected triangle (no anti-aliasing).
    """
    v, f, W, H = _check_inputs(vertices, faces, rig)
    vb, lead = _lead(v)
    C = len(rig)
    out = np.zeros((vb.shape[0], C, H * W), dtype=bool)
    for s in range(0, vb.shape[0], batch):
        uv, z = _project(vb[s:s + batch], rig)
        n = uv.shape[0]
        i, p, _ = rasterize(uv.reshape(n * C, -1, 2), z.reshape(n * C, -1), f, W, H, near,
                            cull_backfaces)
        out[s:s + n].reshape(n * C, H * W)[i, p] = True
    return torch.from_numpy(out.reshape(*lead, C, H, W))


def render_colour(vertices, faces, face_colors, rig: CameraRig, background=None,
                  light_dir=DEFAULT_LIGHT, ambient: float = DEFAULT_AMBIENT, near: float = 1e-2,
                  cull_backfaces: bool = False, batch: int = 8) -> np.ndarray:
    """Shaded colour images of the mesh on a background (painter's algorithm, Lambertian).

    Per camera the faces are ordered far→near by their mean depth and painted
    in that order: each pixel shows the nearest face (by mean depth) whose
    triangle covers its centre. A face's colour is ``face_colors[f] · (ambient
    + (1 − ambient)·max(0, n_f·l))`` with ``n_f`` the outward unit normal of the
    posed triangle (right-hand rule on its vertex order) and ``l`` the unit
    ``light_dir`` (world frame, towards the light). Uncovered pixels show the background.

    Args:
        vertices: ``(V, 3)`` or ``(..., V, 3)`` world points (metres).
        faces: ``(F, 3)`` vertex indices.
        face_colors: ``(F, 3)`` uint8 RGB per face (e.g. ``BodyMesh.part_colors()[face_bone]``).
        rig: cameras of one image size ``W×H``.
        background: ``(C, H, W, 3)`` uint8 RGB (or ``(H, W, 3)`` for all cameras);
            ``None``: mid grey.
        light_dir: ``(3,)`` world direction towards the light.
        ambient: in ``[0, 1]``.
        near, cull_backfaces: see :func:`render_silhouettes`.
        batch: poses per numpy batch.

    Returns:
        ``(..., C, H, W, 3)`` uint8 RGB numpy array.
    """
    v, f, W, H = _check_inputs(vertices, faces, rig)
    C = len(rig)
    col = _numpy(face_colors, "face_colors")
    if col.shape != (len(f), 3):
        raise ShapeError(f"face_colors must have shape ({len(f)}, 3), got {col.shape}")
    if background is None:
        bg = np.full((C, H, W, 3), 128, dtype=np.uint8)
    else:
        bg = np.asarray(background)
        if bg.shape == (H, W, 3):
            bg = np.broadcast_to(bg, (C, H, W, 3))
        if bg.shape != (C, H, W, 3) or bg.dtype != np.uint8:
            raise ShapeError(f"background must be uint8 ({C}, {H}, {W}, 3), got {bg.dtype} "
                             f"{bg.shape}")
    light = _numpy(light_dir, "light_dir")
    if light.shape != (3,) or not np.isfinite(light).all() or np.linalg.norm(light) == 0:
        raise ShapeError(f"light_dir must be a non-zero 3-vector, got {light.tolist()}")
    light = light / np.linalg.norm(light)
    if not 0 <= ambient <= 1:
        raise ShapeError(f"ambient must be in [0, 1], got {ambient}")
    vb, lead = _lead(v)
    out = np.empty((vb.shape[0], C, H * W, 3), dtype=np.uint8)
    out[:] = bg.reshape(1, C, H * W, 3)
    for s in range(0, vb.shape[0], batch):
        chunk = vb[s:s + batch]
        n = chunk.shape[0]
        tri = chunk[:, f]  # (n, F, 3, 3)
        nrm = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-300)
        shade = ambient + (1 - ambient) * np.clip(nrm @ light, 0, None)  # (n, F)
        rgb = np.clip(np.round(col[None] * shade[..., None]), 0, 255).astype(np.uint8)
        uv, z = _project(chunk, rig)
        depth = z[:, :, f].mean(-1)  # (n, C, F) painter's key
        i, p, fi = rasterize(uv.reshape(n * C, -1, 2), z.reshape(n * C, -1), f, W, H, near,
                             cull_backfaces)
        key = i * (H * W) + p
        order = np.lexsort((depth.reshape(n * C, -1)[i, fi], key))  # near first per pixel
        ks = key[order]
        first = np.ones(len(ks), dtype=bool)
        first[1:] = ks[1:] != ks[:-1]
        sel = order[first]
        img = out[s:s + n].reshape(n * C, H * W, 3)
        img[i[sel], p[sel]] = rgb[i[sel] // C, fi[sel]]
    return out.reshape(*lead, C, H, W, 3)


def make_background(size=(320, 240), seed: int = 0, n_cameras: int = 1) -> np.ndarray:
    """Static textured backgrounds, one per camera: ``(n_cameras, H, W, 3)`` uint8 RGB.

    A floor (lower part, greyish) and a wall (upper part) split at a random
    horizon row, each with a random muted base colour modulated by smooth
    multi-scale value noise, plus a few muted random rectangles (furniture,
    posters). Deterministic from ``seed``; camera ``k`` uses its own stream.
    No background pixel is needed to differ from the body: the benchmark's
    silhouettes come from the renderer, not from background subtraction.

    Args:
        size: ``(width, height)`` pixels.
        seed: random seed.
        n_cameras: number of backgrounds.
    """
    try:
        W, H = (int(s) for s in size)
    except (TypeError, ValueError):
        raise ShapeError(f"size must be (width, height), got {size!r}") from None
    if W <= 0 or H <= 0 or int(n_cameras) <= 0:
        raise ShapeError(f"size and n_cameras must be positive, got {size!r}, {n_cameras!r}")
    out = np.empty((int(n_cameras), H, W, 3), dtype=np.uint8)
    for k, ss in enumerate(np.random.SeedSequence(seed).spawn(int(n_cameras))):
        rng = np.random.default_rng(ss)
        noise = np.zeros((H, W), np.float32)
        for octave in range(4):
            g = 2 ** (octave + 2)
            small = rng.standard_normal((g * H // W + 2, g + 2)).astype(np.float32)
            noise += cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC) * 0.5 ** octave
        noise /= max(float(np.abs(noise).max()), 1e-6)
        horizon = int(rng.uniform(0.35, 0.6) * H)
        wall = rng.uniform(90, 200, 3)
        floor = rng.uniform(70, 140) + rng.uniform(-15, 15, 3)
        img = np.empty((H, W, 3), np.float32)
        img[:horizon] = wall
        img[horizon:] = floor
        img *= (1 + 0.25 * noise)[..., None]
        for _ in range(int(rng.integers(3, 8))):
            x0, y0 = int(rng.integers(0, W)), int(rng.integers(0, max(horizon, 1)))
            w, h = int(rng.integers(W // 20, W // 4)), int(rng.integers(H // 20, H // 3))
            base = wall if y0 < horizon else floor
            img[y0:y0 + h, x0:x0 + w] = (0.5 * base + 0.5 * rng.uniform(40, 230, 3)) * (
                1 + 0.1 * noise[y0:y0 + h, x0:x0 + w, None])
        out[k] = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return out
