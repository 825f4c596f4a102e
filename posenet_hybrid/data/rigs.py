"""Camera rigs of the synthetic benchmark (``../shared/BENCHMARK.md``; thesis §3.1, §4.5, §5.5).

Two presets, fixed by the benchmark protocol:

* :func:`indoor_rig` (MPI08-like, ch. 4): 8 cameras on a ring of radius 4 m
  around the actor, at heights spread over 1.2–2.6 m, all aimed at the body's
  mid-height, focal length ≈ 330 px for 320×240 images.
* :func:`outdoor_rig` (ch. 5): 4 cameras placed irregularly, 3–7 m from the
  actor, 0.8–3 m high, azimuths not evenly spread, focal lengths 280–380 px.

Outdoors the tracker gets a perturbed calibration (:func:`perturb_calibration`:
0.3° rotation, 1.5 cm translation per camera, random directions).

Conventions: world frame of ``thesis31`` (x forward, y left, z up, metres);
cameras as in :mod:`posenet_hybrid.geometry.camera` (OpenCV: ``p_c = R p_w + t``,
x right, y down, z forward; the centre of pixel ``(u, v)`` is at the integer
coordinates ``(u, v)``, so the image centre is ``((W − 1)/2, (H − 1)/2)``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from ..errors import ShapeError
from ..geometry import so3
from ..geometry.camera import CameraRig

__all__ = ["INDOOR", "OUTDOOR", "look_at", "intrinsics", "indoor_rig", "outdoor_rig",
           "perturb_calibration", "body_box_points"]

INDOOR = {"n_cameras": 8, "radius": 4.0, "heights": (1.2, 2.6), "focal": 330.0,
          "focal_jitter": 0.01, "image_size": (320, 240)}
"""BENCHMARK.md indoor camera settings (focal length for 320 px wide images, ±1 % per camera)."""
OUTDOOR = {"n_cameras": 4, "distances": (3.0, 7.0), "heights": (0.8, 3.0),
           "focal": (280.0, 380.0), "image_size": (320, 240), "min_gap_deg": 35.0,
           "max_gap_deg": 170.0, "min_gap_spread_deg": 30.0, "aim_jitter": 0.1}
"""BENCHMARK.md outdoor camera settings (azimuth gaps: each ≥ 35°, ≤ 170°, and the largest
at least 30° above the smallest, so they are never evenly spread; aim jitter in metres)."""


def _vec3(x, name: str) -> np.ndarray:
    a = np.asarray(x.detach().cpu().numpy() if torch.is_tensor(x) else x, dtype=np.float64)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ShapeError(f"{name} must be 3 finite numbers (metres), got {np.asarray(x).tolist()}")
    return a


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> tuple[torch.Tensor, torch.Tensor]:
    """World→camera ``R (3, 3)``, ``t (3,)`` of a camera at ``eye`` looking at ``target``.

    OpenCV axes (Eq. 3.9 inverted): the optical axis ``z = (target − eye)/|·|``,
    ``x = z × up`` (image right), ``y = z × x`` (image down); the rows of ``R``
    are ``x, y, z`` and ``t = −R·eye``, so ``p_c = R p_w + t`` and the target
    projects onto the principal point. No roll: the world ``up`` appears as
    image "up" (−y).

    Args:
        eye, target: ``(3,)`` world points (metres), distinct.
        up: ``(3,)`` world up direction, not parallel to the viewing direction.

    Returns:
        ``R (3, 3)`` and ``t (3,)``, float64 tensors.
    """
    e, g, u = _vec3(eye, "eye"), _vec3(target, "target"), _vec3(up, "up")
    f = g - e
    if np.linalg.norm(f) < 1e-9:
        raise ShapeError("look_at: eye and target coincide")
    f = f / np.linalg.norm(f)
    r = np.cross(f, u)
    if np.linalg.norm(r) < 1e-9 * max(np.linalg.norm(u), 1e-300):
        raise ShapeError("look_at: the viewing direction is parallel to up")
    r = r / np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f])
    return torch.from_numpy(R), torch.from_numpy(-R @ e)


def intrinsics(focal: float, image_size: Sequence[int]) -> torch.Tensor:
    """``K (3, 3)`` float64 with square pixels, no skew, principal point at the image centre.

    Eq. (3.8) with ``fx = fy = focal`` (pixels) and ``(cx, cy) = ((W − 1)/2, (H − 1)/2)``.
    """
    W, H = _size(image_size)
    return torch.tensor([[focal, 0.0, (W - 1) / 2], [0.0, focal, (H - 1) / 2], [0.0, 0.0, 1.0]],
                        dtype=torch.float64)


def _size(image_size) -> tuple[int, int]:
    try:
        W, H = (int(v) for v in image_size)
        ok = W > 0 and H > 0 and all(float(v) == int(v) for v in image_size)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ShapeError(f"image_size must be (width, height) in pixels, got {image_size!r}")
    return W, H


def _ground(centre) -> np.ndarray:
    c = np.asarray(centre, dtype=np.float64).reshape(-1)
    if c.shape not in ((2,), (3,)) or not np.isfinite(c).all():
        raise ShapeError(f"centre must be (x, y) or (x, y, ground z) in metres, got {centre!r}")
    return np.append(c, 0.0) if c.shape == (2,) else c


def body_box_points(centre=(0.0, 0.0), body_height: float = 1.75, half_width: float = 0.3
                    ) -> torch.Tensor:
    """``(8, 3)`` float64 corners of an upright box around a standing body (metres).

    ``|x − cx|, |y − cy| ≤ half_width``, ``z`` from the ground ``centre[2]`` (0 if
    not given) to ``ground + body_height``. Used to check that a camera sees the whole body.
    """
    g = _ground(centre)
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (0, 1)], dtype=np.float64)
    return torch.from_numpy(g + s * np.array([half_width, half_width, body_height]))


def _rig(Ks, Rs, ts, image_size) -> CameraRig:
    W, H = _size(image_size)
    dt = torch.get_default_dtype()
    return CameraRig(torch.stack(Ks).to(dt), torch.stack(Rs).to(dt), torch.stack(ts).to(dt), W, H)


def indoor_rig(image_size=(320, 240), seed: int = 0, centre=(0.0, 0.0),
               aim_height: float = 0.875) -> CameraRig:
    """BENCHMARK.md indoor rig: 8 cameras on a ring of radius 4 m (MPI08-like, §4.5).

    Azimuths are evenly spaced (45°) after a random rotation of the whole ring;
    the heights are ``linspace(1.2, 2.6, 8)`` m above the ground, assigned to
    the cameras in random order; every camera looks at ``(cx, cy, ground +
    aim_height)`` (the body's mid-height) with no roll. Focal length ``330 px``
    for 320 px wide images (scaled with the width), with a random ±1 % per
    camera; square pixels, principal point at the image centre (Eq. 3.8).

    Args:
        image_size: ``(width, height)`` pixels (benchmark: 320×240).
        seed: seeds a :func:`numpy.random.default_rng`; the same seed gives the same rig.
        centre: ``(x, y)`` or ``(x, y, ground z)`` of the ring's centre (the
            motion's mean ground position), metres.
        aim_height: height of the aim point above the ground (metres): half the
            body height.

    Returns:
        A :class:`CameraRig` (default float dtype), cameras in azimuth order.
    """
    W, _ = _size(image_size)
    g = _ground(centre)
    rng = np.random.default_rng(seed)
    n = INDOOR["n_cameras"]
    az = rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.arange(n) / n
    heights = rng.permutation(np.linspace(*INDOOR["heights"], n))
    focal = INDOOR["focal"] * W / 320 * (1 + rng.uniform(-1, 1, n) * INDOOR["focal_jitter"])
    target = g + np.array([0.0, 0.0, aim_height])
    Ks, Rs, ts = [], [], []
    for a, h, f in zip(az, heights, focal, strict=True):
        eye = g + np.array([INDOOR["radius"] * math.cos(a), INDOOR["radius"] * math.sin(a), h])
        R, t = look_at(eye, target)
        Ks.append(intrinsics(f, image_size))
        Rs.append(R)
        ts.append(t)
    return _rig(Ks, Rs, ts, image_size)


def _azimuths(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` irregular azimuths (rad): circular gaps in [min, max] and not all alike."""
    lo, hi = math.radians(OUTDOOR["min_gap_deg"]), math.radians(OUTDOOR["max_gap_deg"])
    spread = math.radians(OUTDOOR["min_gap_spread_deg"])
    for _ in range(10000):
        a = np.sort(rng.uniform(0, 2 * math.pi, n))
        gaps = np.diff(np.append(a, a[0] + 2 * math.pi))
        if gaps.min() >= lo and gaps.max() <= hi and gaps.max() - gaps.min() >= spread:
            return rng.permutation(a)
    raise RuntimeError("could not draw outdoor azimuths")  # pragma: no cover


def outdoor_rig(seed: int = 0, image_size=(320, 240), centre=(0.0, 0.0),
                aim_height: float = 0.875, body_height: float | None = None,
                margin_px: float = 4.0) -> CameraRig:
    """BENCHMARK.md outdoor rig: 4 irregular cameras (thesis ch. 5 outdoor recordings, §5.5).

    Per camera: horizontal distance to the centre ``U(3, 7)`` m, height above the
    ground ``U(0.8, 3)`` m, focal length ``U(280, 380)`` px (for 320 px wide
    images, scaled with the width); azimuths are drawn until the circular gaps
    are each within 35°–170° and differ by at least 30° (never evenly spread).
    Each camera aims at the body's mid-height ``(cx, cy, ground + aim_height)``
    moved by up to ±0.1 m per axis (hand-placed tripods), no roll. A camera is
    redrawn until an upright box around the standing body (:func:`body_box_points`,
    half width 0.3 m, height ``body_height``) projects inside its image with
    ``margin_px`` pixels to spare, so every camera sees the whole body.

    Args:
        seed: seeds a :func:`numpy.random.default_rng`.
        image_size: ``(width, height)`` pixels.
        centre: ``(x, y)`` or ``(x, y, ground z)``, metres (the motion's mean ground position).
        aim_height: aim height above the ground (metres), half the body height.
        body_height: standing height used for the visibility check (default ``2·aim_height``).
        margin_px: border the body box must keep to the image edge.

    Returns:
        A :class:`CameraRig` (default float dtype).
    """
    W, H = _size(image_size)
    g = _ground(centre)
    body_height = 2 * aim_height if body_height is None else float(body_height)
    box = body_box_points(g, body_height)
    rng = np.random.default_rng(seed)
    n = OUTDOOR["n_cameras"]
    az = _azimuths(rng, n)
    Ks, Rs, ts = [], [], []
    for a in az:
        for _ in range(1000):
            d = rng.uniform(*OUTDOOR["distances"])
            h = rng.uniform(*OUTDOOR["heights"])
            f = rng.uniform(*OUTDOOR["focal"]) * W / 320
            jit = rng.uniform(-1, 1, 3) * OUTDOOR["aim_jitter"]
            eye = g + np.array([d * math.cos(a), d * math.sin(a), h])
            R, t = look_at(eye, g + np.array([0.0, 0.0, aim_height]) + jit)
            K = intrinsics(f, image_size)
            pc = box @ R.T + t
            uv = (pc @ K.T)[:, :2] / pc[:, 2:]
            if (pc[:, 2] > 0).all() and (uv[:, 0] >= margin_px).all() and (
                    uv[:, 0] <= W - 1 - margin_px).all() and (uv[:, 1] >= margin_px).all() and (
                    uv[:, 1] <= H - 1 - margin_px).all():
                break
        else:  # pragma: no cover - the ranges always admit a view
            raise RuntimeError("could not place an outdoor camera that sees the body")
        Ks.append(K)
        Rs.append(R)
        ts.append(t)
    return _rig(Ks, Rs, ts, image_size)


def perturb_calibration(rig: CameraRig, rot_deg: float = 0.3, trans_m: float = 0.015,
                        generator: torch.Generator | int | None = None) -> CameraRig:
    """The calibration given to the tracker outdoors: each camera rotated and moved a little.

    Per camera, a random unit axis ``a`` and a random unit direction ``d``
    (independent, uniform on the sphere): the camera-to-world rotation becomes
    ``exp(θ â) Rᵀ`` with ``θ = rot_deg`` (so the geodesic distance of ``R`` to
    the new ``R' = R exp(θ â)ᵀ`` is exactly ``rot_deg``), and the camera centre
    ``c = −Rᵀt`` becomes ``c + trans_m·d``; ``t' = −R' c'`` (Eq. 3.9). ``K`` and
    the image sizes are unchanged.

    Args:
        rig: the true rig.
        rot_deg: rotation error, degrees (BENCHMARK.md: 0.3).
        trans_m: camera-centre error, metres (BENCHMARK.md: 0.015).
        generator: a :class:`torch.Generator` or an int seed (``None``: seed 0).

    Returns:
        A new :class:`CameraRig` in the rig's dtype.
    """
    if not (math.isfinite(rot_deg) and math.isfinite(trans_m) and rot_deg >= 0 and trans_m >= 0):
        raise ShapeError(f"rot_deg and trans_m must be finite and >= 0, got {rot_deg}, {trans_m}")
    if not isinstance(generator, torch.Generator):
        generator = torch.Generator().manual_seed(0 if generator is None else int(generator))
    C = len(rig)
    dirs = torch.randn(C, 2, 3, generator=generator, dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    R = rig.R.detach().double()
    t = rig.t.detach().double()
    c = -(R.mT @ t[..., None])[..., 0]
    dR = so3.exp(dirs[:, 0] * math.radians(rot_deg))
    R2 = R @ dR.mT
    c2 = c + trans_m * dirs[:, 1]
    t2 = -(R2 @ c2[..., None])[..., 0]
    dt = rig.K.dtype
    return CameraRig(rig.K.detach().clone(), R2.to(dt), t2.to(dt), rig.widths, rig.heights)
