"""Pinhole cameras ``K[R|t]``: projection, its Jacobian, Plücker pixel rays, DLT calibration.

Thesis §3.1 (Eq. 3.4–3.11), the projection Jacobian of Eq. (2.77) and the
point-to-line residuals of §4.2 (Eq. 4.3–4.5).

Conventions (OpenCV's): ``R, t`` map **world to camera**, ``p_c = R p_w + t``
(the thesis' Eq. (3.9) writes the inverse, camera-to-world map); camera axes x
right, y down, z forward; pixels ``(u, v) = (K p_c)[:2] / z`` with
``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``. Metres for points, pixels for
``uv``. The camera centre in world coordinates is ``c = −Rᵀ t``.

Pure functions take ``K (..., 3, 3)``, ``R (..., 3, 3)``, ``t (..., 3)`` that
broadcast against the points' leading dims; :class:`PinholeCamera` (one camera)
and :class:`CameraRig` (``C`` cameras, one einsum for all) are thin
``nn.Module`` wrappers that hold them as buffers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import FormatError, ShapeError, check_last_dims
from . import so3
from .vector import eps_for, safe_norm

__all__ = [
    "PinholeCamera", "CameraRig", "stack_cameras", "project", "project_with_depth",
    "projection_jacobian", "camera_center", "pixel_rays", "point_to_line_residual",
    "calibrate_dlt", "rq_decomposition", "check_intrinsics", "check_rotation",
]


# --------------------------------------------------------------------------- validation
def check_intrinsics(K: torch.Tensor, name: str = "K") -> None:
    """Raise :class:`ShapeError` unless ``K (..., 3, 3)`` is a valid intrinsic matrix (Eq. 3.8).

    Valid: finite, upper triangular, ``K[2, 2] = 1``, focal lengths ``fx, fy > 0``
    (a skew ``K[0, 1]`` is allowed).
    """
    check_last_dims(name, K, (3, 3))
    if not bool(torch.isfinite(K).all()):
        raise ShapeError(f"{name} has non-finite entries")
    scale = max(1.0, float(K.abs().max()))
    lower = torch.stack([K[..., 1, 0], K[..., 2, 0], K[..., 2, 1]], -1).abs()
    if bool((lower > 1e-6 * scale).any()):
        raise ShapeError(f"{name} must be upper triangular, got K[1,0], K[2,0], K[2,1] = "
                         f"{lower.reshape(-1, 3)[0].tolist()}")
    if bool(((K[..., 2, 2] - 1).abs() > 1e-6).any()):
        raise ShapeError(f"{name}[2, 2] must be 1, got {K[..., 2, 2].reshape(-1)[0].item()}")
    if bool((K[..., 0, 0] <= 0).any()) or bool((K[..., 1, 1] <= 0).any()):
        raise ShapeError(f"{name} must have positive focal lengths K[0,0], K[1,1] (pixels)")


def check_rotation(R: torch.Tensor, name: str = "R", atol: float = 1e-4) -> None:
    """Raise :class:`ShapeError` unless ``R (..., 3, 3)`` is a rotation (``RᵀR = I``, det 1)."""
    check_last_dims(name, R, (3, 3))
    if not bool(torch.isfinite(R).all()):
        raise ShapeError(f"{name} has non-finite entries")
    if not bool(so3.is_rotation(R, atol=atol).all()):
        raise ShapeError(f"{name} must be a rotation matrix (orthonormal, det +1) within {atol}")


# --------------------------------------------------------------------------- pure functions
def _apply(M: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``M p`` for ``M (..., 3, 3)``, ``p (..., 3)``; one GEMM when ``M`` is a single matrix."""
    if M.dim() == 2:
        return p @ M.mT
    return (M @ p[..., None])[..., 0]


def _safe_depth(z: torch.Tensor) -> torch.Tensor:
    """``z`` with ``|z| ≥ eps`` (sign kept), so the perspective division stays finite."""
    return z.abs().clamp_min(eps_for(z)).copysign(z)


def to_camera(R: torch.Tensor, t: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """World ``(..., 3)`` points → camera coordinates ``p_c = R p_w + t`` (metres; Eq. 3.9 inverted)."""
    check_last_dims("points", points, (3,))
    return _apply(R, points) + t


def project_with_depth(K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, points: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels ``(..., 2)`` and depths ``z (...)`` of world points ``(..., 3)`` (Eq. 3.4–3.8).

    ``(u, v) = (K p_c)[:2] / z`` with ``p_c = R p_w + t``. Points behind the
    camera (``z < 0``) are projected as OpenCV does (mirrored); use the depth to
    mask them. ``|z|`` is clamped to a dtype epsilon, so values and gradients
    are finite at ``z = 0``.
    """
    pc = to_camera(R, t, points)
    z = pc[..., 2]
    xy = pc[..., :2] / _safe_depth(z)[..., None]
    uv = _apply(K[..., :2, :2], xy) + K[..., :2, 2]
    return uv, z


def project(K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, points: torch.Tensor
            ) -> torch.Tensor:
    """Pixels ``(..., 2)`` of world points ``(..., 3)`` (Eq. 3.4), see :func:`project_with_depth`.
    """
    return project_with_depth(K, R, t, points)[0]


def projection_jacobian(K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, points: torch.Tensor
                        ) -> torch.Tensor:
    """``∂(u, v)/∂p_w`` of the projection, ``(..., 3) -> (..., 2, 3)`` (Eq. 2.77).

    The chain rule of Eq. (2.77) without the pose Jacobian: ``J = K₂ J_gp R`` with
    ``J_gp = [[1/z, 0, −x/z²], [0, 1/z, −y/z²]]`` the perspective division at the
    camera-frame point ``(x, y, z)`` and ``K₂ = K[:2, :2]`` (focal lengths and
    skew). Multiply on the right by the pose Jacobian ``J_p`` (Eq. 2.58) to get
    the residual Jacobian ``J_t`` of Eq. (2.77).
    """
    pc = to_camera(R, t, points)
    inv_z = 1 / _safe_depth(pc[..., 2])
    zero = torch.zeros_like(inv_z)
    x_z2, y_z2 = pc[..., 0] * inv_z**2, pc[..., 1] * inv_z**2
    Jgp = torch.stack([inv_z, zero, -x_z2, zero, inv_z, -y_z2], -1).reshape(*inv_z.shape, 2, 3)
    return K[..., :2, :2] @ Jgp @ R


def camera_center(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Camera centre in world coordinates ``c = −Rᵀ t``, ``(..., 3)`` (cf. Eq. 3.9)."""
    return -_apply(R.mT, t)


def pixel_rays(K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, uv: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Plücker lines ``L = (n, m)`` of the projection rays of pixels ``uv (..., 2)`` (§4.2).

    ``n`` is the unit world direction of ``Rᵀ K⁻¹ (u, v, 1)`` (pointing forward,
    into the scene) and ``m = c × n`` the moment, with ``c`` the camera centre;
    a world point ``p`` is on the ray iff ``p × n − m = 0`` (Eq. 4.3).

    Returns:
        ``n (..., 3)`` and ``m (..., 3)``, world coordinates.
    """
    check_last_dims("uv", uv, (2,))
    fx, s, cx = K[..., 0, 0], K[..., 0, 1], K[..., 0, 2]
    fy, cy = K[..., 1, 1], K[..., 1, 2]
    y = (uv[..., 1] - cy) / fy  # K⁻¹ by back substitution (K is upper triangular)
    x = (uv[..., 0] - cx - s * y) / fx
    d = torch.stack([x, y, torch.ones_like(x)], -1)
    d = _apply(R.mT, d)
    n = d / safe_norm(d, keepdim=True)  # |d| ≥ 1: the third camera coordinate is 1
    c = camera_center(R, t)
    m = torch.cross(c.expand_as(n), n, dim=-1)
    return n, m


def point_to_line_residual(points: torch.Tensor, n: torch.Tensor, m: torch.Tensor
                           ) -> torch.Tensor:
    """Point-to-line residual ``p × n − m``, ``(..., 3)`` (Eq. 4.3–4.5; broadcasting).

    For a unit direction ``n`` its norm is the Euclidean distance of ``p`` to the
    line ``(n, m)``; ``E_video`` of Eq. (4.5) is the sum of its squared norms.
    """
    check_last_dims("points", points, (3,))
    check_last_dims("n", n, (3,))
    check_last_dims("m", m, (3,))
    p, n = torch.broadcast_tensors(points, n)
    return torch.cross(p, n, dim=-1) - m


# --------------------------------------------------------------------------- DLT calibration
def rq_decomposition(M: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``M = K R`` with ``K`` upper triangular with positive diagonal, ``R`` orthogonal.

    For ``det M > 0``, ``R`` is a proper rotation. Args: ``M (..., 3, 3)``.
    Returns ``K (..., 3, 3)`` and ``R (..., 3, 3)``.
    """
    check_last_dims("M", M, (3, 3))
    J = torch.eye(3, dtype=M.dtype, device=M.device).flip(0)
    Q, U = torch.linalg.qr((J @ M).mT)  # (J M)ᵀ = Q U  =>  M = (J Uᵀ J)(J Qᵀ)
    K = J @ U.mT @ J
    R = J @ Q.mT
    d = torch.diagonal(K, dim1=-2, dim2=-1)
    sign = torch.where(d < 0, -torch.ones_like(d), torch.ones_like(d))
    return torch.triu(K * sign[..., None, :]), sign[..., :, None] * R


def _normalisation(x: torch.Tensor) -> torch.Tensor:
    """Hartley's similarity ``T (d+1, d+1)`` taking ``x (N, d)`` to centroid 0, mean norm √d."""
    d = x.shape[-1]
    c = x.mean(0)
    mean_dist = (x - c).norm(dim=-1).mean()
    s = math.sqrt(d) / mean_dist
    T = torch.eye(d + 1, dtype=x.dtype, device=x.device)
    T[:d, :d] *= s
    T[:d, d] = -s * c
    return T


def calibrate_dlt(points3d: torch.Tensor, points2d: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Camera ``K, R, t`` from ``N ≥ 6`` 3D–2D correspondences by the DLT (Eq. 3.10–3.11).

    Each correspondence gives the two rows ``(m₁ᵀ − u m₃ᵀ) p̄ = 0``,
    ``(m₂ᵀ − v m₃ᵀ) p̄ = 0`` of a homogeneous system in the rows ``mᵢ`` of
    ``M = K[R|t]``; it is solved by SVD after Hartley normalisation of both point
    sets, then ``M[:, :3]`` is split by RQ decomposition into ``K`` (positive
    diagonal, ``K[2,2] = 1``, skew free) and a proper rotation ``R``, and
    ``t = K⁻¹ M[:, 3]`` (scale and sign fixed). Computed in float64.

    Args:
        points3d: ``(N, 3)`` world points (metres), not all on one plane.
        points2d: ``(N, 2)`` their pixels.

    Returns:
        ``K (3, 3)``, ``R (3, 3)``, ``t (3,)`` (world→camera) in ``points3d``'s dtype.

    Raises:
        ShapeError: bad shapes, ``N < 6``, non-finite values, or degenerate input
            (coplanar/collinear world points, a rank-deficient system).
    """
    P3 = torch.as_tensor(points3d)
    P2 = torch.as_tensor(points2d)
    if P3.dim() != 2 or P3.shape[1] != 3:
        raise ShapeError(f"points3d must have shape (N, 3), got {tuple(P3.shape)}")
    if P2.dim() != 2 or P2.shape[1] != 2:
        raise ShapeError(f"points2d must have shape (N, 2), got {tuple(P2.shape)}")
    if P3.shape[0] != P2.shape[0]:
        raise ShapeError(f"points3d and points2d must have the same N, got {P3.shape[0]} "
                         f"and {P2.shape[0]}")
    if P3.shape[0] < 6:
        raise ShapeError(f"the DLT needs at least 6 correspondences, got {P3.shape[0]}")
    out_dtype = P3.dtype if P3.is_floating_point() else torch.get_default_dtype()
    X, x = P3.double(), P2.double()
    if not (bool(torch.isfinite(X).all()) and bool(torch.isfinite(x).all())):
        raise ShapeError("points3d and points2d must be finite")
    sv = torch.linalg.svdvals(X - X.mean(0))
    if float(sv[2]) <= 1e-6 * float(sv[0]):
        raise ShapeError("degenerate DLT input: the 3D points are coplanar or collinear; "
                         "the DLT needs a non-planar calibration object")
    if float(torch.linalg.svdvals(x - x.mean(0))[1]) <= 1e-9 * max(1.0, float(x.abs().max())):
        raise ShapeError("degenerate DLT input: the 2D points are collinear")
    T3, T2 = _normalisation(X), _normalisation(x)
    Xh = torch.cat([X, torch.ones_like(X[:, :1])], 1) @ T3.T
    xn = (torch.cat([x, torch.ones_like(x[:, :1])], 1) @ T2.T)[:, :2]
    zero = torch.zeros_like(Xh)
    rows_u = torch.cat([Xh, zero, -xn[:, :1] * Xh], 1)  # Eq. (3.10)
    rows_v = torch.cat([zero, Xh, -xn[:, 1:] * Xh], 1)  # Eq. (3.11)
    A = torch.cat([rows_u, rows_v], 0)
    _, S, Vh = torch.linalg.svd(A, full_matrices=False)
    if float(S[-2]) <= 1e-9 * float(S[0]):
        raise ShapeError("degenerate DLT input: the correspondences do not determine a unique "
                         "camera (rank-deficient system)")
    P = torch.linalg.solve(T2, Vh[-1].reshape(3, 4)) @ T3
    if float(torch.det(P[:, :3])) < 0:
        P = -P
    Ks, R = rq_decomposition(P[:, :3])
    t = torch.linalg.solve_triangular(Ks, P[:, 3:], upper=True)[:, 0]
    K = Ks / Ks[2, 2]
    K[2, 2] = 1.0
    return K.to(out_dtype), R.to(out_dtype), t.to(out_dtype)


# --------------------------------------------------------------------------- modules
def _as_float_tensor(x, dtype=None, device=None) -> torch.Tensor:
    """A floating tensor: tensors keep their dtype (unless ``dtype``), the rest get the default."""
    if not isinstance(x, torch.Tensor):
        try:
            x = torch.as_tensor(np.asarray(x, dtype=np.float64),
                                dtype=dtype or torch.get_default_dtype())
        except (TypeError, ValueError) as e:
            raise ShapeError(f"expected an array of numbers, got {x!r}") from e
    x = x.to(device=device) if device is not None else x
    if dtype is not None:
        return x.to(dtype)
    return x if x.is_floating_point() else x.to(torch.get_default_dtype())


def _check_size(name: str, value) -> int:
    try:
        ok = not isinstance(value, bool) and float(value).is_integer() and float(value) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ShapeError(f"{name} must be a positive integer (pixels), got {value!r}")
    return int(value)


class PinholeCamera(nn.Module):
    """One pinhole camera ``K[R|t]`` (thesis §3.1); ``K``, ``R``, ``t`` are buffers.

    Args:
        K: ``(3, 3)`` intrinsics (pixels), upper triangular, positive focal lengths.
        R: ``(3, 3)`` world→camera rotation.
        t: ``(3,)`` world→camera translation (metres): ``p_c = R p_w + t``.
        width, height: image size in pixels.

    Raises:
        ShapeError: invalid ``K``, ``R``, ``t`` or size.
    """

    def __init__(self, K, R, t, width: int, height: int):
        super().__init__()
        K = _as_float_tensor(K)
        R = _as_float_tensor(R, K.dtype, K.device)
        t = _as_float_tensor(t, K.dtype, K.device)
        if t.shape in ((3, 1), (1, 3)):
            t = t.reshape(3)
        if K.shape != (3, 3):
            raise ShapeError(f"K must have shape (3, 3), got {tuple(K.shape)}")
        if R.shape != (3, 3):
            raise ShapeError(f"R must have shape (3, 3), got {tuple(R.shape)}")
        if t.shape != (3,):
            raise ShapeError(f"t must have shape (3,), got {tuple(t.shape)}")
        check_intrinsics(K)
        check_rotation(R)
        if not bool(torch.isfinite(t).all()):
            raise ShapeError("t has non-finite entries")
        self.width = _check_size("width", width)
        self.height = _check_size("height", height)
        self.register_buffer("K", K)
        self.register_buffer("R", R)
        self.register_buffer("t", t)

    def extra_repr(self) -> str:
        return f"width={self.width}, height={self.height}"

    @property
    def center(self) -> torch.Tensor:
        """Camera centre in world coordinates ``−Rᵀ t``, ``(3,)`` metres."""
        return camera_center(self.R, self.t)

    @property
    def projection_matrix(self) -> torch.Tensor:
        """``M = K[R|t]``, ``(3, 4)`` (Eq. 3.4–3.5)."""
        return self.K @ torch.cat([self.R, self.t[:, None]], 1)

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """Pixels ``(..., 2)`` of world points ``(..., 3)``; see :func:`project_with_depth`."""
        return project(self.K, self.R, self.t, points)

    forward = project

    def depth(self, points: torch.Tensor) -> torch.Tensor:
        """Depth ``z`` of world points along the optical axis, ``(..., 3) -> (...)`` (metres)."""
        check_last_dims("points", points, (3,))
        return points @ self.R[2] + self.t[2]

    def project_with_depth(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(uv (..., 2), z (...))`` of world points ``(..., 3)`` (Eq. 3.4–3.8)."""
        return project_with_depth(self.K, self.R, self.t, points)

    def projection_jacobian(self, points: torch.Tensor) -> torch.Tensor:
        """``∂(u, v)/∂p_w``, ``(..., 3) -> (..., 2, 3)`` (Eq. 2.77)."""
        return projection_jacobian(self.K, self.R, self.t, points)

    def in_image(self, uv: torch.Tensor) -> torch.Tensor:
        """Boolean ``(...)``: pixel ``uv (..., 2)`` inside ``[0, width) × [0, height)``."""
        check_last_dims("uv", uv, (2,))
        return ((uv[..., 0] >= 0) & (uv[..., 0] < self.width)
                & (uv[..., 1] >= 0) & (uv[..., 1] < self.height))

    def visible(self, points: torch.Tensor) -> torch.Tensor:
        """Boolean ``(...)``: world points ``(..., 3)`` in front of the camera and in the image."""
        uv, z = self.project_with_depth(points)
        return (z > 0) & self.in_image(uv)

    def pixel_rays(self, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Plücker lines ``(n, m)``, each ``(..., 3)``, of pixels ``uv (..., 2)`` (§4.2)."""
        return pixel_rays(self.K, self.R, self.t, uv)

    @staticmethod
    def point_to_line_residual(points: torch.Tensor, n: torch.Tensor, m: torch.Tensor
                               ) -> torch.Tensor:
        """``p × n − m``, ``(..., 3)`` (Eq. 4.3); see :func:`point_to_line_residual`."""
        return point_to_line_residual(points, n, m)

    def to_dict(self) -> dict:
        """``{"K", "R", "t", "width", "height"}`` with nested lists (a ``cameras.json`` entry)."""
        return {"K": self.K.tolist(), "R": self.R.tolist(), "t": self.t.tolist(),
                "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: Mapping, path: str | Path | None = None, dtype=torch.float32
                  ) -> PinholeCamera:
        """Inverse of :meth:`to_dict`.

        Raises:
            FormatError: (naming ``path``) on missing keys or invalid values.
        """
        if not isinstance(d, Mapping):
            raise FormatError(path, f"a camera must be an object, got {type(d).__name__}")
        missing = [k for k in ("K", "R", "t", "width", "height") if k not in d]
        if missing:
            raise FormatError(path, f"camera is missing {', '.join(map(repr, missing))}")
        try:
            arrays = [np.asarray(d[k], dtype=np.float64) for k in ("K", "R", "t")]
            return cls(*(torch.as_tensor(a, dtype=dtype) for a in arrays),
                       width=d["width"], height=d["height"])
        except (ShapeError, ValueError, TypeError) as e:
            raise FormatError(path, f"invalid camera: {e}") from e

    @classmethod
    def from_opencv(cls, camera_matrix, rvec, tvec, size: Sequence[int], dtype=torch.float32
                    ) -> PinholeCamera:
        """From OpenCV's ``cameraMatrix``, Rodrigues ``rvec``, ``tvec`` and ``(width, height)``."""
        w = torch.as_tensor(np.asarray(rvec, dtype=np.float64).reshape(-1))
        if w.shape != (3,):
            raise ShapeError(f"rvec must have 3 entries, got {tuple(w.shape)}")
        t = np.asarray(tvec, dtype=np.float64).reshape(-1)
        K = torch.as_tensor(np.asarray(camera_matrix, dtype=np.float64), dtype=dtype)
        return cls(K, so3.exp(w).to(dtype), torch.as_tensor(t, dtype=dtype), size[0], size[1])

    def to_opencv(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
        """``(cameraMatrix (3, 3), rvec (3,), tvec (3,), (width, height))`` as float64 arrays."""
        rvec = so3.log(self.R.detach().double()).cpu().numpy()
        return (self.K.detach().double().cpu().numpy(), rvec,
                self.t.detach().double().cpu().numpy(), (self.width, self.height))


class CameraRig(nn.Module):
    """``C`` pinhole cameras projected together; ``K (C,3,3)``, ``R (C,3,3)``, ``t (C,3)`` buffers.

    Args:
        K, R, t: stacked intrinsics, world→camera rotations and translations.
        widths, heights: ``C`` image sizes (pixels), or one int for all.
    """

    def __init__(self, K, R, t, widths: int | Sequence[int], heights: int | Sequence[int]):
        super().__init__()
        K = _as_float_tensor(K)
        R = _as_float_tensor(R, K.dtype, K.device)
        t = _as_float_tensor(t, K.dtype, K.device)
        if K.dim() != 3 or K.shape[1:] != (3, 3):
            raise ShapeError(f"K must have shape (C, 3, 3), got {tuple(K.shape)}")
        C = K.shape[0]
        if R.shape != (C, 3, 3):
            raise ShapeError(f"R must have shape ({C}, 3, 3), got {tuple(R.shape)}")
        if t.shape != (C, 3):
            raise ShapeError(f"t must have shape ({C}, 3), got {tuple(t.shape)}")
        check_intrinsics(K)
        check_rotation(R)
        if not bool(torch.isfinite(t).all()):
            raise ShapeError("t has non-finite entries")
        ws = [widths] * C if isinstance(widths, (int, np.integer)) else list(widths)
        hs = [heights] * C if isinstance(heights, (int, np.integer)) else list(heights)
        if len(ws) != C or len(hs) != C:
            raise ShapeError(f"need {C} widths and heights, got {len(ws)} and {len(hs)}")
        self.widths = tuple(_check_size("width", w) for w in ws)
        self.heights = tuple(_check_size("height", h) for h in hs)
        self.register_buffer("K", K)
        self.register_buffer("R", R)
        self.register_buffer("t", t)

    @classmethod
    def from_cameras(cls, cameras: Sequence[PinholeCamera]) -> CameraRig:
        """Stack single cameras (same dtype/device) into a rig."""
        if len(cameras) == 0:
            raise ShapeError("a camera rig needs at least one camera")
        return cls(torch.stack([c.K for c in cameras]), torch.stack([c.R for c in cameras]),
                   torch.stack([c.t for c in cameras]), [c.width for c in cameras],
                   [c.height for c in cameras])

    def __len__(self) -> int:
        return self.K.shape[0]

    def __getitem__(self, i: int) -> PinholeCamera:
        return PinholeCamera(self.K[i], self.R[i], self.t[i], self.widths[i], self.heights[i])

    def cameras(self) -> list[PinholeCamera]:
        """The rig as a list of :class:`PinholeCamera`."""
        return [self[i] for i in range(len(self))]

    def extra_repr(self) -> str:
        return f"cameras={len(self)}, sizes={list(zip(self.widths, self.heights, strict=True))}"

    @property
    def centers(self) -> torch.Tensor:
        """Camera centres ``−Rᵀ t`` in world coordinates, ``(C, 3)``."""
        return camera_center(self.R, self.t)

    @property
    def projection_matrices(self) -> torch.Tensor:
        """``K[R|t]`` of every camera, ``(C, 3, 4)``."""
        return self.K @ torch.cat([self.R, self.t[..., None]], -1)

    def project_with_depth(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``points (..., N, 3)`` → ``uv (..., C, N, 2)`` and depths ``z (..., C, N)`` (Eq. 3.4).

        ``(u, v, 1) z = K (R p + t)`` for every camera, as one contraction of the
        points with the stacked ``K[R|t]`` (no loop over cameras); ``|z|`` is
        clamped to a dtype epsilon as in :func:`project_with_depth`.
        """
        check_last_dims("points", points, (3,))
        if points.dim() < 2:
            raise ShapeError(f"points must have shape (..., N, 3), got {tuple(points.shape)}")
        P = self.projection_matrices
        # numerator and depth apart: less memory traffic than slicing a (..., C, N, 3) tensor
        num = torch.einsum("cij,...nj->...cni", P[:, :2, :3], points) + P[:, None, :2, 3]
        z = torch.einsum("cj,...nj->...cn", P[:, 2, :3], points) + P[:, 2, 3, None]
        return num / _safe_depth(z)[..., None], z

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """Pixels ``(..., C, N, 2)`` of world points ``(..., N, 3)`` in all ``C`` cameras."""
        return self.project_with_depth(points)[0]

    forward = project

    def depth(self, points: torch.Tensor) -> torch.Tensor:
        """Depths ``(..., C, N)`` of world points ``(..., N, 3)`` (metres)."""
        check_last_dims("points", points, (3,))
        return torch.einsum("cj,...nj->...cn", self.R[:, 2], points) + self.t[:, 2, None]

    def projection_jacobian(self, points: torch.Tensor) -> torch.Tensor:
        """``∂(u, v)/∂p_w`` for every camera, ``(..., N, 3) -> (..., C, N, 2, 3)`` (Eq. 2.77)."""
        check_last_dims("points", points, (3,))
        return projection_jacobian(self.K[:, None], self.R[:, None], self.t[:, None],
                                   points.unsqueeze(-3))

    def in_image(self, uv: torch.Tensor) -> torch.Tensor:
        """Boolean ``(..., C, N)``: pixels ``uv (..., C, N, 2)`` inside each camera's image."""
        check_last_dims("uv", uv, (2,))
        w = torch.tensor(self.widths, dtype=uv.dtype, device=uv.device)[:, None]
        h = torch.tensor(self.heights, dtype=uv.dtype, device=uv.device)[:, None]
        return (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)

    def visible(self, points: torch.Tensor) -> torch.Tensor:
        """Boolean ``(..., C, N)``: points ``(..., N, 3)`` in front of and inside each camera."""
        uv, z = self.project_with_depth(points)
        return (z > 0) & self.in_image(uv)

    def pixel_rays(self, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Plücker lines ``(n, m)``, each ``(..., C, N, 3)``, of pixels ``uv (..., C, N, 2)``."""
        return pixel_rays(self.K[:, None], self.R[:, None], self.t[:, None], uv)

    def to_list(self) -> list[dict]:
        """One :meth:`PinholeCamera.to_dict` per camera (the ``cameras.json`` layout)."""
        return [c.to_dict() for c in self.cameras()]

    @classmethod
    def from_list(cls, entries: Sequence[Mapping], path: str | Path | None = None,
                  dtype=torch.float32) -> CameraRig:
        """Inverse of :meth:`to_list`; raises :class:`FormatError` naming ``path``."""
        if isinstance(entries, (str, bytes)) or not isinstance(entries, Sequence) or not entries:
            raise FormatError(path, "cameras must be a non-empty list of camera objects")
        return cls.from_cameras([PinholeCamera.from_dict(e, path, dtype) for e in entries])


def stack_cameras(cameras: Sequence[PinholeCamera]) -> CameraRig:
    """A :class:`CameraRig` of the given cameras (see :meth:`CameraRig.from_cameras`)."""
    return CameraRig.from_cameras(cameras)
