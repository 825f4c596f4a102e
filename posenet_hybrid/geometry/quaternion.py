"""Unit quaternions, **(w, x, y, z) order everywhere** (thesis §2.1.4, Eq. 2.43–2.47).

``q`` and ``-q`` are the same rotation; functions that return a quaternion
from a rotation (:func:`from_matrix`, :func:`from_axis_angle`) return the one
with ``w ≥ 0``. Compare rotations on the group (:mod:`.distances`), not by
component. All functions take any leading batch shape ``...``.

The ``*_components`` kernels take a quaternion as its ``(w, x, y, z)`` tuple of
component tensors (and vectors as ``(x, y, z)`` tuples, :data:`.vector.Vec`),
broadcasting; see :mod:`.vector` for why. The tensor functions of the same name
are the same arithmetic on ``(..., 4)`` tensors.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch

from ..errors import FormatError, PosenetWarning, ShapeError, check_last_dims
from .vector import Vec, cross_components, dot_components, eps_for, safe_norm

Quat = tuple
"""A quaternion as its ``(w, x, y, z)`` component tensors (broadcastable against each other)."""


def identity(*shape: int, dtype=None, device=None) -> torch.Tensor:
    """Identity quaternions ``(1, 0, 0, 0)`` of shape ``(*shape, 4)``."""
    q = torch.zeros(*shape, 4, dtype=dtype, device=device)
    q[..., 0] = 1
    return q


def multiply_components(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a ∘ b`` (Eq. 2.45) of (w, x, y, z) component tuples: ``4 × (...)``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def multiply(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 ∘ q2`` of ``(..., 4)`` (w, x, y, z) quaternions (broadcasting).

    ``to_matrix(multiply(q1, q2)) == to_matrix(q1) @ to_matrix(q2)``.
    """
    check_last_dims("q1", q1, (4,))
    check_last_dims("q2", q2, (4,))
    return torch.stack(multiply_components(q1.unbind(-1), q2.unbind(-1)), dim=-1)


def conjugate_components(a: Quat) -> Quat:
    """``(w, −x, −y, −z)`` of a (w, x, y, z) component tuple: the inverse rotation of a unit one."""
    return (a[0], -a[1], -a[2], -a[3])


def conjugate(q: torch.Tensor) -> torch.Tensor:
    """``(w, −x, −y, −z)``: the inverse rotation of a unit (w, x, y, z) quaternion."""
    check_last_dims("q", q, (4,))
    return q * torch.tensor([1, -1, -1, -1], dtype=q.dtype, device=q.device)


def normalize(q: torch.Tensor) -> torch.Tensor:
    """Scale ``(..., 4)`` quaternions to unit length; a zero quaternion becomes the identity.

    Gradients stay finite at zero. (User input is checked, with warnings and
    errors, by :func:`validate_unit`, not here.)
    """
    check_last_dims("q", q, (4,))
    n = safe_norm(q, keepdim=True)
    ok = n > eps_for(q)
    unit = q / torch.where(ok, n, torch.ones_like(n))
    return torch.where(ok, unit, identity(dtype=q.dtype, device=q.device).expand_as(q))


def normalize_components(a: Quat) -> Quat:
    """``a / ‖a‖`` of a (w, x, y, z) component tuple; where ``‖a‖²`` is below the dtype's
    smallest normal number ``a`` is returned unscaled (no division by 0, finite gradients).

    Unlike :func:`normalize`, a zero quaternion stays zero (the hot-path kernel of
    :meth:`~posenet_hybrid.tracking.manifold.ManifoldMap.g_inv`, whose inputs are unit up to
    rounding).
    """
    n2 = a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3]
    n = torch.sqrt(torch.where(n2 > torch.finfo(n2.dtype).tiny, n2, torch.ones_like(n2)))
    return tuple(c / n for c in a)


def rotate_components(q: Quat, v: Vec) -> Vec:
    """Rotate the vector ``v`` (3 × ``(...)``) by the unit (w, x, y, z) quaternion ``q`` (4 × ``(...)``).

    ``v + w t + u × t`` with ``u = (x, y, z)`` and ``t = 2 u × v``.
    """
    u = q[1:]
    t = tuple(2 * c for c in cross_components(u, v))
    ut = cross_components(u, t)
    return tuple(v[i] + q[0] * t[i] + ut[i] for i in range(3))


def rotate(q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Rotate ``(..., 3)`` points by ``(..., 4)`` (w, x, y, z) unit quaternions (broadcasting).

    The formula of :func:`rotate_components` (which rounds differently in the last bit).
    """
    check_last_dims("q", q, (4,))
    check_last_dims("p", p, (3,))
    q, p = torch.broadcast_tensors(q, torch.cat([torch.zeros_like(p[..., :1]), p], -1))
    w, u, p = q[..., :1], q[..., 1:], p[..., 1:]
    t = 2 * torch.cross(u, p, dim=-1)
    return p + w * t + torch.cross(u, t, dim=-1)


def about_axis_components(theta: torch.Tensor, axis: Vec) -> Quat:
    """``exp(θ ω̂)`` as the (w, x, y, z) components ``(cos θ/2, sin θ/2 · ω)`` (Eq. 2.43).

    Args:
        theta: ``(...)`` angles (radians).
        axis: unit axis ``ω``, 3 × ``(...)`` (broadcasting with ``theta``).
    """
    s, c = torch.sin(0.5 * theta), torch.cos(0.5 * theta)
    return (c, s * axis[0], s * axis[1], s * axis[2])


def to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` (w, x, y, z) quaternions → ``(..., 3, 3)`` rotation matrices.

    The quaternion is normalised first, so any non-zero input gives a rotation.
    """
    check_last_dims("q", q, (4,))
    w, x, y, z = normalize(q).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def from_matrix(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotation matrices → ``(..., 4)`` (w, x, y, z) unit quaternions, ``w ≥ 0``.

    Largest-pivot method (Shepperd): of the four candidates ``4w², 4x², 4y²,
    4z²`` the largest (≥ 1) is taken as the pivot, so no division by a small
    number occurs; arguments of the square roots are clamped so gradients of
    the unused candidates stay finite.
    """
    check_last_dims("R", R, (3, 3))
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    pivots = torch.stack(
        [1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22],
        dim=-1,
    )
    # Each row k is 4·q_k·q: the candidate quaternion scaled by its own pivot component.
    cand = torch.stack(
        [
            torch.stack([pivots[..., 0], r21 - r12, r02 - r20, r10 - r01], -1),
            torch.stack([r21 - r12, pivots[..., 1], r01 + r10, r02 + r20], -1),
            torch.stack([r02 - r20, r01 + r10, pivots[..., 2], r12 + r21], -1),
            torch.stack([r10 - r01, r02 + r20, r12 + r21, pivots[..., 3]], -1),
        ],
        dim=-2,
    )
    denom = 2 * torch.sqrt(pivots.clamp_min(0.1))  # pivot = 4 q_k², so 4 q_k = 2 √pivot
    cand = cand / denom[..., None]
    best = pivots.argmax(-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = normalize(q)
    return torch.where(q[..., :1] < 0, -q, q)


def from_axis_angle(w: torch.Tensor) -> torch.Tensor:
    """Rotation vectors ``θω`` ``(..., 3)`` → (w, x, y, z) quaternions ``(cos θ/2, sin θ/2 · ω)``.

    Exact at θ = 0 (Taylor series of ``sin(θ/2)/θ``); ``w ≥ 0`` for θ ≤ π.
    """
    check_last_dims("w", w, (3,))
    theta2 = (w * w).sum(-1, keepdim=True)
    small = theta2 < (1e-6 if w.dtype == torch.float64 else 1e-3)
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = torch.sqrt(t2)
    half_sinc = torch.where(small, 0.5 - theta2 / 48 + theta2**2 / 3840, torch.sin(0.5 * t) / t)
    cos_half = torch.where(small, 1 - theta2 / 8 + theta2**2 / 384, torch.cos(0.5 * t))
    return torch.cat([cos_half, half_sinc * w], dim=-1)


def to_axis_angle_components(q: Quat) -> Vec:
    """Rotation vector (3 × ``(...)``) of a unit (w, x, y, z) component tuple, angle in ``[0, π]``.

    ``θ = 2·atan2(|q_xyz|, |q_w|)`` with the sign of ``q`` flipped where ``w < 0``;
    a series near the identity keeps values and gradients finite. The input is
    not normalised (see :func:`to_axis_angle`).
    """
    sign = torch.where(q[0] < 0, -torch.ones_like(q[0]), torch.ones_like(q[0]))
    w, v = q[0] * sign, tuple(c * sign for c in q[1:])
    n2 = dot_components(v, v)
    small = n2 < (1e-8 if w.dtype == torch.float64 else 1e-4)
    n = torch.sqrt(torch.where(small, torch.ones_like(n2), n2))
    ws = torch.where(small, w, torch.ones_like(w))  # w ≈ 1 where the series is used
    factor = torch.where(small, 2 / ws - (2.0 / 3.0) * n2 / ws**3, 2 * torch.atan2(n, w) / n)
    return tuple(factor * c for c in v)


def to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """(w, x, y, z) quaternions ``(..., 4)`` → rotation vectors ``(..., 3)``, angle in ``[0, π]``.

    ``θ = 2·atan2(|q_xyz|, |q_w|)``: accurate near 0 and near π, gradients
    finite at the identity. The quaternion is normalised first.
    (:func:`to_axis_angle_components` is the same formula on components; the two
    round differently in the last bit.)
    """
    check_last_dims("q", q, (4,))
    q = normalize(q)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    n2 = (v * v).sum(-1, keepdim=True)
    small = n2 < (1e-8 if q.dtype == torch.float64 else 1e-4)
    n = torch.sqrt(torch.where(small, torch.ones_like(n2), n2))
    ws = torch.where(small, w, torch.ones_like(w))  # w ≈ 1 where the series is used
    factor = torch.where(small, 2 / ws - (2.0 / 3.0) * n2 / ws**3, 2 * torch.atan2(n, w) / n)
    return factor * v


def slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical linear interpolation along the shorter arc between (w, x, y, z) quaternions.

    Args:
        q0, q1: ``(..., 4)`` unit quaternions.
        t: interpolation parameter in ``[0, 1]``, a float or a tensor broadcastable to ``(...)``.

    Returns:
        ``(..., 4)`` unit quaternions; ``t = 0`` gives ``q0``, ``t = 1`` gives ``±q1``.
    """
    check_last_dims("q0", q0, (4,))
    check_last_dims("q1", q1, (4,))
    q0, q1 = normalize(q0), normalize(q1)
    q1 = torch.where((q0 * q1).sum(-1, keepdim=True) < 0, -q1, q1)
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)
    t = t[..., None] if t.dim() > 0 else t
    # half angle between q0 and q1 without acos: Ω/2 = atan2(|q1 − q0|, |q1 + q0|)
    omega = 2 * torch.atan2(safe_norm(q1 - q0, keepdim=True), safe_norm(q1 + q0, keepdim=True))
    small = omega < (1e-6 if q0.dtype == torch.float64 else 1e-3)
    s = torch.sin(torch.where(small, torch.ones_like(omega), omega))
    a = torch.where(small, 1 - t, torch.sin((1 - t) * omega) / s)
    b = torch.where(small, t, torch.sin(t * omega) / s)
    return normalize(a * q0 + b * q1)


def validate_unit(q, *, name: str, tol: float = 1e-3, allow_nan_rows: bool = False,
                  path: str | Path | None = None, dims: tuple[str, ...] | None = None,
                  labels=None, stacklevel: int = 2) -> torch.Tensor:
    """Check and normalise (w, x, y, z) quaternions that come from a user (files, sensors, arguments).

    * A zero-length row (norm ≤ 1e-6) or one with a non-finite component is an
      error naming ``name`` and the first bad row — except, with
      ``allow_nan_rows=True``, rows whose four components are all NaN, which are
      kept as NaN ("sample missing", the :class:`~posenet_hybrid.sensors.imu.IMUData`
      dropout contract). A partly NaN row is always an error.
    * Every other row is divided by its norm; if some norm differs from 1 by more
      than ``tol`` a :class:`~posenet_hybrid.errors.PosenetWarning` says by how much.
      Rows already unit to within 4 ulps are returned bit-identical, so validating
      twice changes nothing.

    Args:
        q: ``(..., 4)`` floating-point tensor or array-like (converted with ``torch.as_tensor``).
        name: the field or argument, used in messages (e.g. ``"quats"``).
        tol: allowed ``|‖q‖ − 1|`` before the warning.
        allow_nan_rows: accept all-NaN rows as missing samples.
        path: the file ``q`` was read from; errors are then :class:`FormatError` naming it
            (else :class:`ShapeError`).
        dims: optional names of the leading axes for the messages, e.g. ``("frame", "sensor")``.
        labels: optional names of the entries of the last leading axis (e.g. sensor names),
            used with ``dims``.
        stacklevel: passed to :func:`warnings.warn` (2: the caller's line).

    Returns:
        ``(..., 4)`` tensor of ``q``'s dtype: unit rows, NaN rows kept.

    Raises:
        ShapeError / FormatError: wrong shape or dtype, zero-length, infinite or partly NaN rows.
    """
    def fail(msg: str):
        return FormatError(path, msg) if path is not None else ShapeError(msg)

    t = torch.as_tensor(q)
    if t.dim() < 1 or t.shape[-1] != 4 or not t.is_floating_point():
        raise fail(f"{name} must be floating-point (..., 4) (w, x, y, z) quaternions, got "
                   f"{t.dtype} {tuple(t.shape)}")
    nan_row = torch.isnan(t).all(-1) if allow_nan_rows else torch.zeros(t.shape[:-1], dtype=torch.bool)
    clean = torch.where(nan_row[..., None], torch.ones_like(t), t)
    finite = torch.isfinite(clean).all(-1)
    clean = torch.where(finite[..., None], clean, torch.zeros_like(clean))
    scale = clean.abs().amax(-1, keepdim=True)  # scaled norm: no overflow for huge components
    norm = scale[..., 0] * torch.linalg.vector_norm(
        clean / torch.where(scale > 0, scale, torch.ones_like(scale)), dim=-1)
    bad = ~finite | (norm <= 1e-6)
    if bool(bad.any()):
        idx = tuple(int(i) for i in torch.nonzero(bad)[0])
        if dims is not None and len(dims) == len(idx):
            parts = [f"{d} {i}" for d, i in zip(dims, idx, strict=True)]
            if labels is not None:
                parts[-1] = f"{dims[-1]} {labels[idx[-1]]!r}"
            where = ", ".join(parts)
        else:
            where = f"index {idx}" if idx else "the only row"
        what = "zero-length" if bool(finite[idx]) else "non-finite"
        hint = " (only whole NaN rows mark missing samples)" if allow_nan_rows else ""
        raise fail(f"{name}: {what} quaternion {t[idx].tolist()} at {where}{hint}")
    norm = torch.where(nan_row, torch.ones_like(norm), norm)
    off = (norm - 1).abs()
    worst = float(off.max()) if off.numel() else 0.0
    if worst > tol:
        src = f"{path}: " if path is not None else ""
        warnings.warn(PosenetWarning(f"{src}{name}: quaternion norms off by up to {worst:.3g} "
                                     f"(> {tol:g}); renormalised"), stacklevel=stacklevel)
    keep = off <= 4 * torch.finfo(t.dtype).eps
    return torch.where(keep[..., None], t, t / norm[..., None])
