"""The rotation group SO(3): hat/vee, exponential and logarithm (thesis §2.1.3–2.1.4).

Rotation matrices act on column vectors (``p_s = R p_b``). Rotation vectors
``w = θ ω`` are axis times angle in radians. All functions take any leading
batch shape ``...`` and keep values and gradients finite at ``θ = 0`` and
near ``θ = π``.

The ``*_components`` kernels take vectors as ``(x, y, z)`` tuples of
broadcastable tensors (:data:`.vector.Vec`, see :mod:`.vector` for why).
"""

from __future__ import annotations

import torch

from ..errors import check_last_dims
from .vector import Vec, cross_components, dot_components, eps_for


def hat(w: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix ``ŵ`` with ``ŵ p = w × p`` (Eq. 2.11).

    Args:
        w: ``(..., 3)`` vectors.

    Returns:
        ``(..., 3, 3)`` skew-symmetric matrices.
    """
    check_last_dims("w", w, (3,))
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*w.shape[:-1], 3, 3)


def vee(W: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`hat`: ``(..., 3, 3) -> (..., 3)``.

    The skew part ``(W - Wᵀ)/2`` is used, so a matrix that is only nearly
    skew-symmetric still gives the closest vector.
    """
    check_last_dims("W", W, (3, 3))
    return 0.5 * torch.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
        dim=-1,
    )


def rotate_about_axis_components(s: torch.Tensor, c: torch.Tensor, w: Vec, v: Vec) -> Vec:
    """Rodrigues on a vector (Eq. 2.16): ``exp(θ ω̂) v = v cos θ + (ω × v) sin θ + ω (ωᵀv)(1 − cos θ)``.

    Args:
        s, c: ``sin θ`` and ``cos θ``, ``(...)``.
        w: unit axis ``ω``, 3 × ``(...)``.
        v: the vector, 3 × ``(...)``.

    Returns:
        3 × ``(...)`` components of the rotated vector.
    """
    k = cross_components(w, v)
    d = dot_components(w, v) * (1 - c)
    return tuple(v[i] * c + k[i] * s + w[i] * d for i in range(3))


def theta_coefficients(theta2: torch.Tensor):
    """``A = sin θ/θ``, ``B = (1 − cos θ)/θ²``, ``C = (θ − sin θ)/θ³`` from ``θ²`` (any shape).

    The coefficients of :func:`exp` (``I + A ŵ + B ŵ²``) and :func:`left_jacobian`
    (``I + B ŵ + C ŵ²``). Taylor series below a dtype-dependent threshold; the
    unused branch of each ``torch.where`` sees a clamped argument so its
    gradient stays finite.
    """
    small = theta2 < (1e-6 if theta2.dtype == torch.float64 else 1e-3)
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = torch.sqrt(t2)
    s, c = torch.sin(t), torch.cos(t)
    A = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, s / t)
    B = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - c) / t2)
    C = torch.where(small, 1 / 6 - theta2 / 120 + theta2**2 / 5040, (t - s) / (t2 * t))
    return A, B, C


def exp(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula ``exp(ŵ) = I + A ŵ + B ŵ²`` (Eq. 2.16).

    Args:
        w: ``(..., 3)`` rotation vectors ``θ ω`` (radians).

    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    check_last_dims("w", w, (3,))
    W = hat(w)
    A, B, _ = theta_coefficients((w * w).sum(-1))
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return eye + A[..., None, None] * W + B[..., None, None] * (W @ W)


def left_jacobian(w: torch.Tensor) -> torch.Tensor:
    """Left Jacobian ``V = I + B ŵ + C ŵ²`` of SO(3), the ``t = V v`` factor of Eq. (2.19).

    Args:
        w: ``(..., 3)`` rotation vectors.

    Returns:
        ``(..., 3, 3)``.
    """
    W = hat(w)
    _, B, C = theta_coefficients((w * w).sum(-1))
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return eye + B[..., None, None] * W + C[..., None, None] * (W @ W)


def _left_jacobian_inverse_coefficient(theta2: torch.Tensor) -> torch.Tensor:
    """``D = (1 − A/(2B))/θ² = (1 − (θ/2) cot(θ/2))/θ²`` of :func:`left_jacobian_inverse` from ``θ²``.

    Taylor series below a dtype-dependent threshold (finite values and gradients at 0).
    """
    small = theta2 < (1e-6 if theta2.dtype == torch.float64 else 1e-3)
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    half = 0.5 * torch.sqrt(t2)
    # 1 - A/(2B) = 1 - θ sin θ / (2 (1 - cos θ)) = 1 - (θ/2) cot(θ/2)
    return torch.where(small, 1 / 12 + theta2 / 720 + theta2**2 / 30240,
                       (1 - half * torch.cos(half) / torch.sin(half)) / t2)


def left_jacobian_inverse(w: torch.Tensor) -> torch.Tensor:
    """``V⁻¹ = I − ŵ/2 + D ŵ²`` with ``D = (1 − A/(2B))/θ²`` (Eq. 2.22–2.23), valid for θ ≤ π.

    Args:
        w: ``(..., 3)`` rotation vectors with ``|w| ≤ π``.

    Returns:
        ``(..., 3, 3)``.
    """
    W = hat(w)
    D = _left_jacobian_inverse_coefficient((w * w).sum(-1))
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return eye - 0.5 * W + D[..., None, None] * (W @ W)


def left_jacobian_inverse_components(w: Vec, t: Vec) -> Vec:
    """``V⁻¹(ω) t = t − ½ ω × t + D ω × (ω × t)`` on components (Eq. 2.22–2.23), ``|ω| ≤ π``.

    The same map as ``left_jacobian_inverse(w) @ t`` without forming the matrix.

    Args:
        w: rotation vector, 3 × ``(...)``.
        t: the vector it is applied to, 3 × ``(...)``.

    Returns:
        3 × ``(...)`` components.
    """
    D = _left_jacobian_inverse_coefficient(dot_components(w, w))
    wt = cross_components(w, t)
    wwt = cross_components(w, wt)
    return tuple(t[i] - 0.5 * wt[i] + D * wwt[i] for i in range(3))


def log(R: torch.Tensor) -> torch.Tensor:
    """Rotation vector of a rotation matrix, ``(..., 3, 3) -> (..., 3)``, angle in ``[0, π]``.

    Goes through the largest-pivot quaternion and ``2·atan2(|q_xyz|, q_w)``
    (instead of the ``acos`` of the trace of Eq. 2.21), so it is exact near 0
    and keeps the axis (no sign flips) near π.
    """
    from . import quaternion  # local import: quaternion imports so3

    check_last_dims("R", R, (3, 3))
    return quaternion.to_axis_angle(quaternion.from_matrix(R))


def project_to_so3(M: torch.Tensor) -> torch.Tensor:
    """Closest rotation (Frobenius norm) to each ``(..., 3, 3)`` matrix, via SVD."""
    U, _, Vh = torch.linalg.svd(M)
    d = torch.det(U @ Vh)
    S = torch.ones_like(M[..., 0])
    S = torch.cat([S[..., :2], d[..., None]], dim=-1)
    return U @ torch.diag_embed(S) @ Vh


def is_rotation(R: torch.Tensor, atol: float | None = None) -> torch.Tensor:
    """Boolean ``(...)``: ``RᵀR ≈ I`` and ``det R ≈ 1``."""
    atol = atol if atol is not None else 1e3 * eps_for(R)
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    orth = (R.transpose(-1, -2) @ R - eye).abs().amax((-1, -2)) < atol
    return orth & ((torch.det(R) - 1).abs() < atol)


def _atan2_safe(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``atan2`` whose gradient is 0 (not NaN) where ``x = y = 0``."""
    zero = (x == 0) & (y == 0)
    safe_x = torch.where(zero, torch.ones_like(x), x)
    return torch.where(zero, torch.zeros_like(x), torch.atan2(y, safe_x))


def euler_angles(R: torch.Tensor, axes: torch.Tensor) -> torch.Tensor:
    """Angles of ``R = exp(θ1 â1) exp(θ2 â2) exp(θ3 â3)`` for three orthonormal axes.

    The product of three revolute joints about fixed (rest-frame) axes — the
    ball-joint parametrisation of thesis §2.1.9 (a generalised Tait–Bryan
    decomposition). The middle angle is in ``[−π/2, π/2]``; at gimbal lock
    (``|θ2| = π/2``) ``θ3 = 0`` (up to rounding) is chosen. Gradients stay finite there.
    See :func:`posenet_hybrid.tracking.ik.solve_ball_joint` for the Paden–Kahan
    solver that returns both solutions.

    Args:
        R: ``(..., 3, 3)`` rotations.
        axes: ``(3, 3)`` or ``(..., 3, 3)``, rows ``a1, a2, a3``: mutually
            orthogonal unit vectors (either handedness).

    Returns:
        ``(..., 3)`` angles in radians.
    """
    check_last_dims("R", R, (3, 3))
    check_last_dims("axes", axes, (3, 3))
    a1, a2, a3 = axes[..., 0, :], axes[..., 1, :], axes[..., 2, :]
    c3 = torch.cross(a1, a2, dim=-1)
    s = (c3 * a3).sum(-1)  # +1 if a3 = a1 × a2, −1 if a3 = −(a1 × a2)
    M = torch.stack([a1, a2, c3], dim=-1)  # columns: a proper rotation
    Rp = M.transpose(-1, -2) @ R @ M  # R expressed in the axes' frame: Rx(θ1) Ry(θ2) Rz(θ3')
    cb = torch.sqrt(Rp[..., 0, 0] ** 2 + Rp[..., 0, 1] ** 2 + torch.finfo(R.dtype).tiny)
    t2 = torch.atan2(Rp[..., 0, 2], cb)
    lock = cb < (1e-9 if R.dtype == torch.float64 else 1e-5)
    t1 = torch.where(lock, _atan2_safe(Rp[..., 2, 1], Rp[..., 1, 1]),
                     _atan2_safe(-Rp[..., 1, 2], Rp[..., 2, 2]))
    # θ3 from the remainder Rx(θ1)ᵀ Rp = Ry(θ2) Rz(θ3) (its row 1 is (sin θ3, cos θ3, 0)), so an
    # ill-conditioned θ1 near gimbal lock is compensated and the angles recompose R exactly;
    # at lock this gives θ3 = 0 up to rounding.
    c1, s1 = torch.cos(t1), torch.sin(t1)
    t3 = _atan2_safe(c1 * Rp[..., 1, 0] + s1 * Rp[..., 2, 0],
                     c1 * Rp[..., 1, 1] + s1 * Rp[..., 2, 1])
    return torch.stack([t1, t2, s * t3], dim=-1)
