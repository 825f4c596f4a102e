"""Closed-form inverse kinematics: Paden-Kahan subproblems and ball joints (thesis §5.4.2).

* :func:`subproblem1` — the angle about one axis that brings a point onto
  another (Eq. 5.26–5.29).
* :func:`subproblem2` — the two angles about two intersecting axes that bring
  a point onto another, both solutions (Eq. 5.16–5.25).
* :func:`solve_ball_joint` — the three angles of a ball joint
  ``exp(θ1 ω̂1) exp(θ2 ω̂2) exp(θ3 ω̂3) = R`` (Eq. 5.15): subproblem 2 on a
  point of the third axis, then subproblem 1 for θ3 (Eq. 5.30–5.32); both
  solutions.
* :func:`select` — pick the solution closest to a reference angle vector
  and/or inside the joint limits.

Axes are unit vectors through a common point (the joint), rotations act on
column vectors, angles are radians. Every function is batched over leading
dims ``...`` (broadcasting) and keeps values **and gradients** finite at the
singular inputs (a point on an axis, parallel axes, tangent circles γ² = 0,
gimbal lock): a free angle is returned as 0, square roots and ``atan2`` are
guarded. Validity flags say whether a solution exists; they never raise.

The arithmetic runs on separate x, y, z component tensors (the ``_``-prefixed
kernels, also used by :mod:`posenet_hybrid.tracking.manifold`, on the vector
kernels of :mod:`posenet_hybrid.geometry.vector` and :mod:`~posenet_hybrid.geometry.so3`):
on the CPU, reductions over a trailing dimension of size 3 and batched 3×3
products cost far more than plain element-wise operations on contiguous rows.
"""

from __future__ import annotations

import math

import torch

from ..errors import ShapeError, check_last_dims
from ..geometry import so3
from ..geometry.so3 import rotate_about_axis_components as rotate
from ..geometry.vector import Vec
from ..geometry.vector import cross_components as cross
from ..geometry.vector import dot_components as dot

__all__ = ["axis_rotation", "select", "solve_ball_joint", "subproblem1", "subproblem2", "wrap_to"]

_TWO_PI = 2 * math.pi


def _default_tol(dtype: torch.dtype, tol: float | None) -> float:
    """Relative tolerance of the validity tests: 1e-4 in float32, 1e-9 in float64."""
    if tol is not None:
        return float(tol)
    return 1e-9 if dtype == torch.float64 else 1e-4


# --------------------------------------------------------------------------- component algebra
def _split(t: torch.Tensor) -> Vec:
    return tuple(t.unbind(-1))


def _unit_t(v: torch.Tensor) -> torch.Tensor:
    n = v.norm(dim=-1, keepdim=True)
    return v / torch.where(n > 0, n, torch.ones_like(n))


def _atan2(y: torch.Tensor, x: torch.Tensor, scale2: torch.Tensor | None = None) -> torch.Tensor:
    """``atan2(y, x)`` that is 0 with a finite gradient where ``(x, y)`` is (numerically) 0.

    Zero means ``x² + y² ≤ (eps·scale2)²`` (``scale2`` broadcastable, default 1):
    there ``x`` is replaced by 1 and ``y`` by 0.
    """
    eps = torch.finfo(y.dtype).eps
    thr = eps * eps if scale2 is None else (eps * scale2) ** 2
    zero = (x * x + y * y) <= thr + torch.finfo(y.dtype).tiny
    return torch.atan2(torch.where(zero, torch.zeros_like(y), y),
                       torch.where(zero, torch.ones_like(x), x))


def _safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """``√max(x, 0)`` with a finite gradient (0) at and below 0."""
    pos = x > torch.finfo(x.dtype).eps ** 2
    return torch.where(pos, torch.sqrt(torch.where(pos, x, torch.ones_like(x))), torch.zeros_like(x))


# --------------------------------------------------------------------------- kernels
def _sp1(p: Vec, q: Vec, w: Vec, tol: float, need_valid: bool = True):
    """Subproblem 1 on components (unit ``w``): θ with ``exp(θ ω̂) p = q`` and its validity.

    Uses ``ωᵀ(p' × q') = ωᵀ(p × q)`` and ``p'·q' = p·q − (ωᵀp)(ωᵀq)`` (Eq. 5.27–5.28
    without forming the projections).
    """
    wp, wq = dot(w, p), dot(w, q)
    s = dot(w, cross(p, q))                              # Eq. (5.28)
    c = dot(p, q) - wp * wq
    pp, qq = dot(p, p), dot(q, q)
    scale2 = torch.maximum(pp, qq)
    theta = _atan2(s, c, scale2)                           # Eq. (5.29)
    if not need_valid:
        return theta, None
    with torch.no_grad():
        nu = (pp - wp * wp).clamp_min(0).sqrt()            # ‖p'‖, ‖q'‖ (Eq. 5.27)
        nv = (qq - wq * wq).clamp_min(0).sqrt()
        t = tol * scale2.sqrt()
        valid = (nu > t) & ((nu - nv).abs() <= t) & ((wp - wq).abs() <= t)
    return theta, valid


def _sp2(p: Vec, q: Vec, w1: Vec, w2: Vec, tol: float):
    """Subproblem 2 on components (unit axes): ``[(θ1, θ2) for +γ, for −γ]`` and validity.

    The two subproblem-1 steps of Eq. (5.25) are evaluated for both signs of γ at
    once: with ``c = b ± γx`` (``b = αω1 + βω2``, ``x = ω1 × ω2``) and the
    projections ``ω2ᵀc = ω2ᵀp``, ``ω1ᵀc = ω1ᵀq`` that hold by construction
    (Eq. 5.21), Eq. (5.28) is linear in ``±γ``.
    """
    w12 = dot(w1, w2)
    x = cross(w1, w2)
    n2 = dot(x, x)                                        # ‖ω1 × ω2‖² = 1 − (ω1ᵀω2)²
    parallel = n2 <= tol
    den = torch.where(parallel, torch.ones_like(n2), n2)
    w1q, w2p = dot(w1, q), dot(w2, p)
    alpha = (w1q - w12 * w2p) / den                        # Eq. (5.22)
    beta = (w2p - w12 * w1q) / den
    pp, qq = dot(p, p), dot(q, q)
    g2n = pp - alpha * alpha - beta * beta - 2 * alpha * beta * w12   # γ²‖ω1 × ω2‖², Eq. (5.23)
    gamma = _safe_sqrt(g2n / den)                          # Eq. (5.24), clamped at 0
    b = tuple(alpha * w1[i] + beta * w2[i] for i in range(3))          # Eq. (5.20) without γ
    # exp(θ2 ω̂2) p = c:  sin ∝ ω2ᵀ(p × c),  cos ∝ p·c − (ω2ᵀp)²
    s2b, s2x = dot(w2, cross(p, b)), dot(w2, cross(p, x))
    c2b, c2x = dot(p, b) - w2p * w2p, dot(p, x)
    # exp(θ1 ω̂1) c = q:  sin ∝ ω1ᵀ(c × q),  cos ∝ c·q − (ω1ᵀq)²
    s1b, s1x = dot(w1, cross(b, q)), dot(w1, cross(x, q))
    c1b, c1x = dot(b, q) - w1q * w1q, dot(x, q)
    scale2 = torch.maximum(pp, qq)
    out = []
    for g in (gamma, -gamma):
        t2 = _atan2(s2b + g * s2x, c2b + g * c2x, scale2)   # Eq. (5.29)
        t1 = _atan2(s1b + g * s1x, c1b + g * c1x, scale2)
        out.append((t1, t2))
    valid = (~parallel & (scale2 > 0) & (g2n >= -tol * scale2)
             & ((pp - qq).abs() <= tol * scale2))
    return out, valid


def _ball(q3: Vec, u: Vec, a1: Vec, a2: Vec, a3: Vec, p3: Vec, tol: float):
    """Ball joint on components: ``q3 = R ω3``, ``u = R p3`` with ``p3 ⊥ ω3`` a unit vector.

    Returns two ``(θ1, θ2, θ3)`` solutions and the validity of subproblem 2.
    """
    pairs, valid = _sp2(a3, q3, a1, a2, tol)               # Eq. (5.16)
    n3 = cross(a3, p3)
    out = []
    for t1, t2 in pairs:
        # v = R' p3 = exp(−θ2 ω̂2) exp(−θ1 ω̂1) R p3 = exp(θ3 ω̂3) p3      (Eq. 5.30)
        v = rotate(-torch.sin(t1), torch.cos(t1), a1, u)
        v = rotate(-torch.sin(t2), torch.cos(t2), a2, v)
        # subproblem 1 for θ3 (Eq. 5.31–5.32): ω3ᵀ(p3 × v) = (ω3 × p3)·v, p3·v (p3 ⊥ ω3)
        out.append((t1, t2, _atan2(dot(n3, v), dot(p3, v))))
    return out, valid


def _perpendicular(axes: torch.Tensor) -> torch.Tensor:
    """A unit vector ⊥ ω3 for ``axes (..., 3, 3)``: ω1 (or ω2, the less parallel one) minus its ω3 part."""
    a1, a2, a3 = axes[..., 0, :], axes[..., 1, :], axes[..., 2, :]
    d1, d2 = (a1 * a3).sum(-1, keepdim=True), (a2 * a3).sum(-1, keepdim=True)
    use1 = d1.abs() <= d2.abs()
    a, d = torch.where(use1, a1, a2), torch.where(use1, d1, d2)
    return _unit_t(a - d * a3)


def _select(sols: list, ref: list | None, lo: list | None, hi: list | None,
            center: list | None = None):
    """Component form of :func:`select`: ``sols`` = K lists of A angle tensors → (A angles, index).

    ``center`` optionally gives the precomputed :func:`_center` of the limits.
    """
    if ref is None and lo is not None and center is None:
        center = [_center(a, b) for a, b in zip(lo, hi, strict=True)]
    best, best_score, best_idx = None, None, None
    for k, sol in enumerate(sols):
        if ref is not None:
            sol = [wrap_to(t, r) for t, r in zip(sol, ref, strict=True)]
        elif lo is not None:
            sol = [wrap_to(t, m) for t, m in zip(sol, center, strict=True)]
        r = ref if ref is not None else [0.0] * len(sol)
        score = sum((t - ri) ** 2 for t, ri in zip(sol, r, strict=True))
        if lo is not None:
            viol = sum((a - t).clamp_min(0) + (t - b).clamp_min(0)
                       for t, a, b in zip(sol, lo, hi, strict=True))
            score = score + 1e4 * (viol > 1e-9).to(score.dtype)
        if best is None:
            best, best_score = sol, score
            best_idx = torch.zeros(score.shape, dtype=torch.long, device=score.device)
        else:
            better = score < best_score
            best = [torch.where(better, t, b) for t, b in zip(sol, best, strict=True)]
            best_score = torch.where(better, score, best_score)
            best_idx = torch.where(better, torch.full_like(best_idx, k), best_idx)
    return best, best_idx


def _center(lo, hi):
    """Centre of the limits used to 2π-shift angles (``lo + π`` / ``hi − π`` / 0 if open)."""
    lo, hi = torch.as_tensor(lo), torch.as_tensor(hi)
    fl, fu = torch.isfinite(lo), torch.isfinite(hi)
    zl, zu = torch.where(fl, lo, 0.0), torch.where(fu, hi, 0.0)
    return torch.where(fl & fu, 0.5 * (zl + zu),
                       torch.where(fl, zl + math.pi, torch.where(fu, zu - math.pi, 0.0)))


# --------------------------------------------------------------------------- public API
def axis_rotation(theta: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """``exp(θ ω̂)`` by Rodrigues' formula (Eq. 2.16) for unit axes: ``(...), (..., 3) -> (..., 3, 3)``."""
    K = so3.hat(axis)
    s, c = torch.sin(theta)[..., None, None], torch.cos(theta)[..., None, None]
    eye = torch.eye(3, dtype=K.dtype, device=K.device)
    return eye + s * K + (1 - c) * (K @ K)


def wrap_to(theta: torch.Tensor, center: torch.Tensor | float) -> torch.Tensor:
    """``θ + 2πk`` with the integer ``k`` that brings it nearest ``center`` (radians, broadcasting)."""
    return theta + _TWO_PI * torch.round((center - theta) / _TWO_PI)


def subproblem1(p: torch.Tensor, q: torch.Tensor, axis: torch.Tensor,
                point: torch.Tensor | None = None, tol: float | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Paden-Kahan subproblem 1 (Eq. 5.26–5.29): θ with ``exp(θ ω̂) p = q``.

    With ``p' = p − ω ωᵀp`` and ``q' = q − ω ωᵀq`` the projections onto the
    plane ⊥ ω (Eq. 5.27), ``θ = atan2(ωᵀ(p' × q'), p'·q')`` (Eq. 5.28–5.29),
    in ``(−π, π]``. When no exact solution exists the angle still minimises
    ``‖exp(θ ω̂) p − q‖``.

    Args:
        p, q: ``(..., 3)`` points (metres or any unit), broadcasting.
        axis: ``(..., 3)`` rotation axis ω (normalised here).
        point: optional ``(..., 3)`` point on the axis; ``p`` and ``q`` are
            taken relative to it (default: the axis passes through the origin).
        tol: relative tolerance of the validity test (default 1e-4 in float32,
            1e-9 in float64), scaled by ``max(‖p‖, ‖q‖)``.

    Returns:
        ``theta (...)`` radians and ``valid (...)`` bool: a unique solution
        exists, i.e. ``ωᵀp = ωᵀq`` and ``‖p'‖ = ‖q'‖ > 0`` within tolerance.
        Where ``p`` lies on the axis (``p' = 0``) every angle — or none — solves
        it: θ = 0 is returned (finite gradient) and ``valid`` is False.
    """
    for name, t in (("p", p), ("q", q), ("axis", axis)):
        check_last_dims(name, t, (3,))
    if point is not None:
        check_last_dims("point", point, (3,))
        p, q = p - point, q - point
    p, q, w = torch.broadcast_tensors(p, q, _unit_t(axis))
    return _sp1(_split(p), _split(q), _split(w), _default_tol(p.dtype, tol))


def subproblem2(p: torch.Tensor, q: torch.Tensor, axis1: torch.Tensor, axis2: torch.Tensor,
                point: torch.Tensor | None = None, tol: float | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Paden-Kahan subproblem 2 (Eq. 5.16–5.25): ``exp(θ1 ω̂1) exp(θ2 ω̂2) p = q``, both solutions.

    The intersection ``c = αω1 + βω2 + γ(ω1 × ω2)`` of the circle of ``p``
    about ω2 and the circle of ``q`` about ω1 (Eq. 5.20) has α, β from
    Eq. (5.22) and ``γ = ±√γ²`` from Eq. (5.24); then ``θ2`` solves
    ``exp(θ2 ω̂2) p = c`` and ``θ1`` solves ``exp(θ1 ω̂1) c = q`` (subproblem 1,
    Eq. 5.25–5.26). Where no solution exists (``γ² < 0``) γ is clamped to 0
    and the angles bring ``p`` as close to ``q`` as the construction allows.

    Args:
        p, q: ``(..., 3)`` points relative to the axes' intersection (or to ``point``).
        axis1, axis2: ``(..., 3)`` axes ω1, ω2 (normalised here), not parallel.
        point: optional ``(..., 3)`` intersection point of the two axes.
        tol: relative tolerance (default 1e-4 float32 / 1e-9 float64).

    Returns:
        ``theta (..., 2, 2)``: ``theta[..., k, :] = (θ1, θ2)`` of solution
        ``k`` (k = 0: ``+γ``, k = 1: ``−γ``; equal when the circles touch),
        radians in ``(−π, π]``; and ``valid (...)`` bool: a solution exists
        (``γ² ≥ 0``, ``‖p‖ = ‖q‖ > 0`` within tolerance, axes not parallel).
        Values and gradients are finite everywhere (also for parallel axes,
        ``γ² = 0`` and points on an axis, where a free angle is returned as 0).
    """
    for name, t in (("p", p), ("q", q), ("axis1", axis1), ("axis2", axis2)):
        check_last_dims(name, t, (3,))
    if point is not None:
        check_last_dims("point", point, (3,))
        p, q = p - point, q - point
    p, q, w1, w2 = torch.broadcast_tensors(p, q, _unit_t(axis1), _unit_t(axis2))
    pairs, valid = _sp2(_split(p), _split(q), _split(w1), _split(w2), _default_tol(p.dtype, tol))
    theta = torch.stack([torch.stack(pair, -1) for pair in pairs], -2)
    return theta, valid


def solve_ball_joint(R: torch.Tensor, axes: torch.Tensor, tol: float | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Angles of ``exp(θ1 ω̂1) exp(θ2 ω̂2) exp(θ3 ω̂3) = R`` (Eq. 5.14–5.15, 5.30–5.32), both solutions.

    A point on the third axis, ``p = ω3``, is unmoved by θ3, so
    ``exp(θ1 ω̂1) exp(θ2 ω̂2) p = R p`` (Eq. 5.16) gives (θ1, θ2) by
    :func:`subproblem2`; then ``exp(θ3 ω̂3) = exp(θ2 ω̂2)ᵀ exp(θ1 ω̂1)ᵀ R = R'``
    (Eq. 5.30) and θ3 is the angle of ``R'`` about ω3 (Eq. 5.31–5.32), found as
    subproblem 1 on a unit point ``p3 ⊥ ω3``: ``exp(θ3 ω̂3) p3 = R' p3``.
    Because θ3 comes from the remainder, the angles recompose ``R`` also at
    gimbal lock, where θ1 is free (0 is returned).

    For mutually orthogonal axes (the ball joints of :mod:`posenet_hybrid.body.skeleton`)
    a solution always exists (§5.4.2); the two solutions are then
    ``(θ1, θ2, θ3)`` and ``(θ1 + π, π − θ2, θ3 + π)`` up to signs and 2π.

    Args:
        R: ``(..., 3, 3)`` rotation matrices (the joint's relative rotation ``R_j``, Eq. 5.13).
        axes: ``(3, 3)`` or ``(..., 3, 3)``, rows ω1, ω2, ω3 (normalised here;
            ω1 ∦ ω2 and ω3 ∦ ω2 for a unique pair of solutions).
        tol: relative tolerance of the validity test (see :func:`subproblem2`).

    Returns:
        ``theta (..., 2, 3)`` radians in ``(−π, π]``, ``theta[..., k, :]`` =
        solution ``k``; ``valid (...)`` bool (subproblem 2 has a solution).
    """
    check_last_dims("R", R, (3, 3))
    check_last_dims("axes", axes, (3, 3))
    axes = _unit_t(axes)
    p3 = _perpendicular(axes)
    lead = torch.broadcast_shapes(R.shape[:-2], axes.shape[:-2])
    q3 = (R @ axes[..., 2, :, None])[..., 0].expand(*lead, 3)
    u = (R @ p3[..., None])[..., 0].expand(*lead, 3)
    a = [_split(axes[..., k, :].expand(*lead, 3)) for k in range(3)]
    sols, valid = _ball(_split(q3), _split(u), *a, _split(p3.expand(*lead, 3)),
                        _default_tol(R.dtype, tol))
    return torch.stack([torch.stack(s, -1) for s in sols], -2), valid


def select(solutions: torch.Tensor, reference: torch.Tensor | None = None,
           lower: torch.Tensor | None = None, upper: torch.Tensor | None = None,
           return_index: bool = False):
    """Pick one of several IK solutions: inside the joint limits first, then closest to a reference.

    Each solution is first shifted by multiples of 2π per angle: nearest the
    ``reference`` if given, else nearest the centre of the limits (so that a
    solution is reported inside the limits whenever one of its 2π-shifts is),
    else left in ``(−π, π]``. Then the solution with the smallest score
    ``1e4·[outside the limits] + ‖θ − reference‖²`` is taken (reference = 0,
    the rest pose, when none is given); ties go to the first. Used to choose
    the ball-joint branch of Eq. (5.14) per particle (§5.4.1).

    Args:
        solutions: ``(..., K, A)`` candidate angle vectors (radians), e.g.
            ``(..., 2, 3)`` from :func:`solve_ball_joint`.
        reference: optional ``(..., A)`` previous / reference angles (broadcasting).
        lower, upper: optional ``(A,)`` (or broadcastable ``(..., A)``) joint
            limits in radians (``±inf`` for none); give both or neither.
        return_index: also return the chosen index ``(...)``.

    Returns:
        ``(..., A)`` the chosen angles (2π-shifted as described), and the
        index if ``return_index``.
    """
    if solutions.dim() < 2:
        raise ShapeError(f"solutions must be (..., K, A), got {tuple(solutions.shape)}")
    if (lower is None) != (upper is None):
        raise ShapeError("give both lower and upper limits or neither")
    A = solutions.shape[-1]
    dt, dev = solutions.dtype, solutions.device

    def comps(t, name):
        t = torch.as_tensor(t, dtype=dt, device=dev)
        if t.shape[-1:] != (A,):
            raise ShapeError(f"{name} must be (..., {A}), got {tuple(t.shape)}")
        return list(t.unbind(-1))

    ref = None if reference is None else comps(reference, "reference")
    lo = None if lower is None else comps(lower, "lower")
    hi = None if upper is None else comps(upper, "upper")
    sols = [list(s.unbind(-1)) for s in solutions.unbind(-2)]
    out, idx = _select(sols, ref, lo, hi)
    out = torch.stack(torch.broadcast_tensors(*out), -1)
    return (out, idx) if return_index else out
