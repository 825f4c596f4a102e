"""The von Mises-Fisher distribution on S^(p−1) and quaternion orientation noise (§5.4.3).

Density on the unit sphere S^(p−1) ⊂ R^p (Eq. 5.33)::

    f_p(x; μ, κ) = C_p(κ) exp(κ μᵀx),   C_p(κ) = κ^(p/2−1) / ((2π)^(p/2) I_(p/2−1)(κ))

with I_ν the modified Bessel function of the first kind. For p = 4 the points
are unit quaternions (w, x, y, z); with μ = (1, 0, 0, 0) (the identity) the
inner product μᵀq is cos(θ/2), θ the rotation angle of q, which gives the
density as a function of the angle, Eq. (5.35). The thesis perturbs each
sensor orientation by such a sample, ``q̃ = q ∘ q_w`` (Eq. 5.34).

Densities, normalisers, mean resultant lengths and entropies are computed in
float64 (float32 in, float32 out) and stay accurate for 1e-3 ≤ κ ≤ 1e5 and
beyond: they use the exponentially scaled Bessel function
``ive(ν, κ) = I_ν(κ) e^(−κ)``. The sampler (Wood 1994, the thesis' ref. [142])
works with ``1 − w`` instead of ``w`` and forms its per-distribution constants
in float64 without cancellation; its per-sample arithmetic then runs in float64
for float64 and in float32 for float32 samples, which is enough for those
(the tests check the distribution at κ = 1e5 in float32). Randomness comes only
from an explicit ``torch.Generator``.

For one κ and one μ with p ≤ 4 on the CPU (the IMU-noise case), sampling and
:func:`perturb_quaternions` run as compiled C++ ops (``posenet_hybrid/_ext/vmf.cpp``:
the same algorithm in float64, vectorised blocks, a counter-based stream seeded from
the generator, so the draws differ from the eager path's but not their law); the eager
torch path stays the reference and runs for everything else and where no compiler is
there (tests/sensors/test_vmf.py runs the distribution tests on both).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from fractions import Fraction

import torch

from .. import _ext
from ..errors import ShapeError, check_last_dims
from ..geometry import quaternion
from ..geometry.vector import safe_norm

__all__ = [
    "VonMisesFisher",
    "angle_of_quaternion_noise",
    "log_ive",
    "log_normalizer",
    "mean_resultant_length",
    "perturb_quaternions",
    "sample_rotation_noise",
]

_LOG_2PI = math.log(2 * math.pi)
_UNIT_TOL = 1e-4            # |‖μ‖ − 1| (and |‖x‖ − 1|) above this is an error
_DEBYE_MIN = 50.0           # use the uniform asymptotic expansion when √(ν² + x²) ≥ this
_DEBYE_TERMS = 7            # u_0 … u_6: truncation error < 3e-12 at the threshold
_SERIES_TERMS = 128         # power-series terms below the threshold (terms fall below e^-150)
_MAX_ROUNDS = 40            # rejection rounds after the first (each rejects ≤ 35 %): never hit


# --------------------------------------------------------------------------- Bessel functions
def _debye_coefficients(n_terms: int) -> list[list[float]]:
    """Coefficients of ``u_k(t) / t^k`` (powers 0, 1, …, 2k) of Debye's expansion.

    ``u_0 = 1``, ``u_(k+1)(t) = ½ t²(1 − t²) u_k'(t) + ⅛ ∫_0^t (1 − 5s²) u_k(s) ds``
    (Abramowitz & Stegun 9.3.9–9.3.10), computed exactly with fractions. ``u_k``
    only has the powers ``t^k … t^(3k)``, so ``u_k(t)/ν^k = (u_k(t)/t^k) / r^k``
    with ``r = √(ν² + x²)``: no division by ν, valid at ν = 0.
    """
    polys = [{0: Fraction(1)}]
    for _ in range(n_terms - 1):
        u = polys[-1]
        nxt: dict[int, Fraction] = {}
        for power, c in u.items():  # ½ t²(1 − t²) d/dt
            if power:
                for p2, s in ((power + 1, 1), (power + 3, -1)):
                    nxt[p2] = nxt.get(p2, Fraction(0)) + s * Fraction(power, 2) * c
            for p2, s in ((power + 1, 1), (power + 3, -5)):  # ⅛ ∫ (1 − 5s²)
                nxt[p2] = nxt.get(p2, Fraction(0)) + s * c / (8 * p2)
        polys.append(nxt)
    out = []
    for k, u in enumerate(polys):
        out.append([float(u.get(k + j, Fraction(0))) for j in range(2 * k + 1)])
    return out


_DEBYE = _debye_coefficients(_DEBYE_TERMS)


def _polyval(coeffs: Sequence[float], t: torch.Tensor) -> torch.Tensor:
    """Horner evaluation of ``Σ_j coeffs[j] t^j``."""
    acc = torch.full_like(t, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * t + c
    return acc


def log_ive(nu: float, x: torch.Tensor) -> torch.Tensor:
    """``log(I_ν(x) e^(−x))`` for order ``ν ≥ 0`` and ``x > 0``, elementwise, stable.

    Used for the normaliser ``C_p(κ)`` of Eq. (5.33) with ``ν = p/2 − 1``.
    Below ``√(ν² + x²) = 50`` it sums the power series
    ``I_ν(x) = Σ_k (x/2)^(2k+ν) / (k! Γ(k+ν+1))`` in log space (all terms
    positive, no cancellation); above, Debye's uniform asymptotic expansion
    (A&S 9.7.7) with seven terms. Accurate to ~1e-12 in float64 (checked
    against ``scipy.special.ive`` for 1e-3 ≤ x ≤ 1e5, 0 ≤ ν ≤ 80); finite
    values and gradients.

    Args:
        nu: the order ν (a Python float ≥ 0).
        x: ``(...)`` positive arguments (float64 recommended).

    Returns:
        ``(...)`` tensor of ``log ive(ν, x)``, dtype of ``x``.
    """
    nu = float(nu)
    if not nu >= 0:
        raise ShapeError(f"log_ive needs an order nu >= 0, got {nu}")
    return _log_ive_over_power(nu, x) + nu * torch.log(x)


def _log_ive_over_power(nu: float, x: torch.Tensor) -> torch.Tensor:
    """``log(I_ν(x) e^(−x) / x^ν)``: :func:`log_ive` without its ``ν log x`` term.

    Kept apart so that ``log C_p(κ)`` (whose ``κ^(p/2−1)`` cancels it) has an
    accurate κ-gradient at small κ as well.
    """
    use_debye = torch.hypot(torch.full_like(x, nu), x) >= _DEBYE_MIN
    # Debye branch, fed only with safe arguments where it is not used.
    xd = torch.where(use_debye, x, torch.full_like(x, _DEBYE_MIN))
    r = torch.hypot(torch.full_like(xd, nu), xd)
    t, inv_r = nu / r, 1.0 / r
    total = torch.zeros_like(xd)
    for coeffs in reversed(_DEBYE):  # Horner in 1/r over the terms u_k(t)/ν^k
        total = total * inv_r + _polyval(coeffs, t)
    debye = nu * nu / (r + xd) - 0.5 * torch.log(2 * math.pi * r) + torch.log(total)
    if nu > 0:
        debye = debye - nu * torch.log(nu + r)           # ν log(x/(ν + r)) − ν log x
    # Power series branch, fed only with safe arguments where it is not used.
    xs = torch.where(use_debye, torch.ones_like(x), x)
    k = torch.arange(_SERIES_TERMS, dtype=x.dtype, device=x.device)
    log_terms = (2 * k * torch.log(0.5 * xs).unsqueeze(-1)
                 - torch.lgamma(k + 1) - torch.lgamma(k + nu + 1))
    series = torch.logsumexp(log_terms, dim=-1) - xs - nu * math.log(2)
    return torch.where(use_debye, debye, series)


def _log_normalizer_scaled(p: int, kappa: torch.Tensor) -> torch.Tensor:
    """``log C_p(κ) + κ`` (Eq. 5.33), an O(log κ) number even for κ = 1e5."""
    if p == 2:
        return -_LOG_2PI - torch.log(torch.special.i0e(kappa))
    if p == 3:  # C_3 = κ / (4π sinh κ)
        return torch.log(kappa) - _LOG_2PI - torch.log(-torch.expm1(-2 * kappa))
    if p == 4:
        return torch.log(kappa) - 2 * _LOG_2PI - torch.log(torch.special.i1e(kappa))
    return -0.5 * p * _LOG_2PI - _log_ive_over_power(0.5 * p - 1, kappa)


def log_normalizer(p: int, kappa: torch.Tensor | float) -> torch.Tensor:
    """``log C_p(κ)`` of Eq. (5.33), elementwise over ``κ (...)``; dtype of κ (float64 inside).

    p = 3 uses ``log κ − log 2π − κ − log(1 − e^(−2κ))``; p = 2, 4 use
    ``torch.special.i0e``/``i1e``; any other p uses :func:`log_ive`.
    """
    p = _check_p(p)
    k, dtype = _as_kappa(kappa)
    return (_log_normalizer_scaled(p, k) - k).to(dtype)


def _log_mean_resultant_length(p: int, kappa: torch.Tensor) -> torch.Tensor:
    """``log A_p(κ)`` with ``A_p = I_(p/2)(κ) / I_(p/2−1)(κ)`` (float64 κ)."""
    if p == 2:
        return torch.log(torch.special.i1e(kappa)) - torch.log(torch.special.i0e(kappa))
    return log_ive(0.5 * p, kappa) - log_ive(0.5 * p - 1, kappa)


def mean_resultant_length(p: int, kappa: torch.Tensor | float) -> torch.Tensor:
    """``A_p(κ) = I_(p/2)(κ) / I_(p/2−1)(κ) = E[μᵀx]`` for the distribution of Eq. (5.33).

    Unitless, in (0, 1); ≈ κ/p for small κ, ≈ 1 − (p−1)/(2κ) for large κ.
    Elementwise over ``κ (...)``, dtype of κ (float64 inside).
    """
    p = _check_p(p)
    k, dtype = _as_kappa(kappa)
    return torch.exp(_log_mean_resultant_length(p, k)).to(dtype)


# --------------------------------------------------------------------------- validation
def _check_p(p) -> int:
    if isinstance(p, bool) or not isinstance(p, int) or p < 2:
        raise ShapeError(f"the von Mises-Fisher dimension p must be an int >= 2, got {p!r}")
    return p


def _as_kappa(kappa) -> tuple[torch.Tensor, torch.dtype]:
    """κ as a float64 tensor after checking it is finite and > 0; also its original dtype."""
    if isinstance(kappa, torch.Tensor):
        if not kappa.is_floating_point():
            raise ShapeError(f"kappa must be a floating-point tensor, got dtype {kappa.dtype}")
        dtype = kappa.dtype
    else:
        try:
            kappa = torch.as_tensor(kappa, dtype=torch.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"kappa must be a positive number or tensor, got {kappa!r}") from exc
        dtype = torch.get_default_dtype()
    k = kappa.to(torch.float64)
    if not bool(torch.all(torch.isfinite(k) & (k > 0))):
        raise ShapeError(f"kappa must be finite and > 0, got {kappa}")
    return k, dtype


# --------------------------------------------------------------------------- sampling helpers
def _uniform(shape: tuple[int, ...], dtype: torch.dtype, generator, device) -> torch.Tensor:
    """Uniforms on the open interval (0, 1), ``shape``, float32 or float64.

    Two per 64-bit word of ``generator`` (the random numbers dominate the
    sampler's run time; this halves their cost): 32 random bits each in
    float64, 24 (all a float32 mantissa holds) in float32.
    """
    count = math.prod(shape)
    words = torch.empty((count + 1) // 2, dtype=torch.int64, device=device)
    words.random_(-(2**63), None, generator=generator)          # all 64 bits random
    halves = words.view(torch.int32)[:count]                    # uniform on [−2³¹, 2³¹)
    if dtype == torch.float64:
        u = halves.to(torch.float64).add_(2.0**31 + 0.5).mul_(2.0**-32)
    else:
        u = (halves >> 8).to(dtype).add_(2.0**23 + 0.5).mul_(2.0**-24)
    return u.reshape(shape)


def _propose(shape: tuple[int, ...], p: int, dtype, generator, device):
    """Wood's proposals ``z ~ Beta((p−1)/2, (p−1)/2)`` and the uniforms of his acceptance test.

    ``z = (1 + t)/2`` with ``t`` the first coordinate of a uniform point on
    S^(p−1): for p = 2 ``t = cos 2πa``, for p = 3 ``t = 2a − 1`` (Archimedes), for
    p = 4 ``t = √(1−a) sin 2πb`` (Shoemake's uniform quaternion), otherwise
    ``t = g₁/‖g‖`` with ``g`` standard normal in R^p. Returns ``(z, 1 − z, log u)``.
    """
    if p not in (2, 3, 4):
        g = torch.randn((p, *shape), generator=generator, dtype=dtype, device=device)
        t = g[0] / torch.linalg.vector_norm(g, dim=0)
        log_u = torch.log(_uniform(shape, dtype, generator, device))
        return torch.mul(t, 0.5).add_(0.5), torch.mul(t, -0.5).add_(0.5), log_u
    u = _uniform((min(p, 3), *shape), dtype, generator, device)
    log_u = torch.log(u[0])
    if p == 2:  # z = (1 + cos 2πa)/2 = cos²(πa)
        half_angle = u[1].mul_(math.pi)
        return torch.cos(half_angle).square_(), torch.sin(half_angle).square_(), log_u
    if p == 3:
        return u[1], 1 - u[1], log_u
    t = torch.sin(u[2].mul_(2 * math.pi)).mul_(torch.sqrt(1 - u[1]))
    return torch.mul(t, 0.5).add_(0.5), t.mul_(-0.5).add_(0.5), log_u


def _tangent_rows(rows: torch.Tensor, scale: torch.Tensor, generator) -> None:
    """Fill ``rows (p−1, n)`` with ``scale (n,) ·`` directions uniform on S^(p−2), components first.

    p − 1 = 1: a random sign; 2: (cos 2πa, sin 2πa); 3: Archimedes' cylinder
    (√(1−c²) cos 2πa, √(1−c²) sin 2πa, c) with c = 2b − 1; otherwise normalised
    normals.
    """
    q, n = rows.shape
    dtype, device = rows.dtype, rows.device
    if q > 3:
        g = torch.randn(q, n, generator=generator, dtype=dtype, device=device)
        torch.mul(g, scale / torch.linalg.vector_norm(g, dim=0), out=rows)
        return
    u = _uniform((q, n), dtype, generator, device)
    if q == 1:
        torch.where(u[0] < 0.5, scale, -scale, out=rows[0])
        return
    angle = u[0].mul_(2 * math.pi)
    if q == 3:
        c = u[1].mul_(2).sub_(1)
        torch.mul(c, scale, out=rows[2])
        scale = torch.addcmul(torch.ones_like(c), c, c, value=-1).sqrt_().mul_(scale)
    torch.mul(torch.cos(angle), scale, out=rows[0])
    torch.mul(torch.sin(angle), scale, out=rows[1])


def _wood_constants(kappa: torch.Tensor, p: int) -> tuple[torch.Tensor, ...]:
    """Per-distribution constants of Wood's sampler, in float64, without cancellation.

    ``b = (p−1)/(2κ + √(4κ² + (p−1)²))`` (the stable form of Wood's
    ``(−2κ + √(4κ² + (p−1)²))/(p−1)``), ``1 − b`` from the same identity,
    ``x0 = (1 − b)/(1 + b)``. Returns ``(2b, b, −κ, k0, c1)`` with
    ``k0 = κ(1 − x0) − (p−1) log(1 + x0)`` and ``c1 = x0/(1 − x0) = (1 − b)/(2b)``
    such that Wood's test ``κw + (p−1) log(1 − x0 w) − c ≥ log u`` reads
    ``log u ≤ k0 − κ(1 − w) + (p−1) log1p(c1 (1 − w))``.
    """
    pm1 = float(p - 1)
    root = torch.hypot(2 * kappa, torch.full_like(kappa, pm1))    # √(4κ² + (p−1)²)
    den = 2 * kappa + root
    b = pm1 / den
    one_minus_b = (2 * kappa + 4 * kappa * kappa / (root + pm1)) / den
    x0 = one_minus_b / (1 + b)
    k0 = kappa * (2 * b / (1 + b)) - pm1 * torch.log1p(x0)
    return 2 * b, b, -kappa, k0, one_minus_b / (2 * b)


def _wood_round(consts, shape: tuple[int, ...], p: int, dtype, generator, device):
    """Propose ``shape`` candidates and run Wood's acceptance test (his step 2).

    ``1 − w = 2bz/((1 − z) + bz)``: the sampler never forms w itself, so w ≈ 1
    (κ up to 1e5 and beyond) loses no digits. Returns ``(1 − w, accepted)``.
    """
    two_b, b, neg_kappa, k0, c1 = consts
    z, omz, log_u = _propose(shape, p, dtype, generator, device)
    den = torch.addcmul(omz, z, b)
    omw = z.mul_(two_b).div_(den)
    log_ratio = torch.mul(omw, neg_kappa).add_(k0)
    log_ratio.add_(torch.mul(omw, c1).log1p_(), alpha=p - 1)
    return omw, log_u <= log_ratio


def _sample_w(kappa: torch.Tensor, n: int, p: int, dtype, generator, device) -> torch.Tensor:
    """``1 − w`` of ``n`` samples ``w = e1ᵀx`` of the vMF with mean e1 (Wood 1994), ``(n,)``.

    ``kappa``: float64, one value ``(1,)`` or ``(n,)`` values. Vectorised
    rejection, at most ``_MAX_ROUNDS`` rounds after the first (Wood's acceptance
    rate is ≥ 65 % for every p and κ, so two or three rounds are the rule):

    - one κ for all: the samples are exchangeable, so round 1 proposes n
      candidates, later rounds the missing number over the observed acceptance
      rate (+10 %), and the first n accepted are kept;
    - one κ per sample: every sample gets one proposal; the rejected ones get
      new ones, and once fewer than 1024 remain each draws 8 candidates at once
      and keeps the first accepted.
    """
    consts = tuple(c.to(dtype) for c in _wood_constants(kappa, p))
    omw, ok = _wood_round(consts, (n,), p, dtype, generator, device)
    if kappa.numel() == 1:
        parts = [omw[ok]]
        have = parts[0].numel()
        rate = max(have / max(n, 1), 0.5)
        for _ in range(_MAX_ROUNDS):
            if have >= n:
                return torch.cat(parts)[:n] if len(parts) > 1 else parts[0][:n]
            count = int((n - have) / rate * 1.1) + 16
            new_omw, new_ok = _wood_round(consts, (count,), p, dtype, generator, device)
            parts.append(new_omw[new_ok])
            have += parts[-1].numel()
        raise RuntimeError("von Mises-Fisher rejection sampler did not converge")
    pending = torch.nonzero(~ok).squeeze(-1)
    for _ in range(_MAX_ROUNDS):
        count = pending.numel()
        if count == 0:
            return omw
        m = 1 if count > 1024 else 8
        sub = tuple(c if c.numel() == 1 else c[pending] for c in consts)
        if m > 1:
            sub = tuple(c.unsqueeze(-1) for c in sub)
        new_omw, new_ok = _wood_round(sub, (count, m) if m > 1 else (count,), p, dtype,
                                      generator, device)
        if m > 1:  # the first accepted candidate of each row
            first = new_ok.to(torch.uint8).argmax(-1, keepdim=True)
            new_omw = new_omw.gather(-1, first).squeeze(-1)
            new_ok = new_ok.any(-1)
        sel = torch.nonzero(new_ok).squeeze(-1)
        omw.index_copy_(0, pending[sel], new_omw[sel])
        pending = pending[~new_ok]
    raise RuntimeError("von Mises-Fisher rejection sampler did not converge")


@functools.lru_cache(maxsize=16)
def _eye64(p: int, device) -> torch.Tensor:
    """``torch.eye(p)`` in float64 on ``device``, made once (never written to)."""
    return torch.eye(p, dtype=torch.float64, device=device)


def _kappa_float(kappa) -> float:
    """One κ (a number or a one-element tensor) as a checked Python float (:func:`_as_kappa`'s
    rule; a plain finite number > 0 skips its tensor round trip)."""
    if isinstance(kappa, (int, float)) and not isinstance(kappa, bool) and math.isfinite(kappa) \
            and kappa > 0:
        return float(kappa)
    k64, _ = _as_kappa(kappa.reshape(()) if isinstance(kappa, torch.Tensor) else kappa)
    return float(k64)


@functools.lru_cache(maxsize=64)
def _wood_constants_float(kappa: float, p: int) -> tuple[float, ...]:
    """:func:`_wood_constants` of one κ as Python floats (for the compiled sampler)."""
    return tuple(float(c) for c in _wood_constants(torch.tensor([kappa], dtype=torch.float64), p))


def _seed(generator, device) -> int:
    """A 63-bit seed for the compiled sampler, drawn from ``generator`` (None: torch's default)."""
    return int(torch.empty((), dtype=torch.int64, device=device).random_(generator=generator))


def _native_sampler(device):
    """The compiled vMF ops (posenet_hybrid/_ext/vmf.cpp) for CPU samples, else ``None``."""
    if device is not None and torch.device(device).type != "cpu":
        return None
    return _ext.load("vmf")


# --------------------------------------------------------------------------- distribution
class VonMisesFisher:
    """A batch of von Mises-Fisher distributions on S^(p−1), Eq. (5.33).

    Args:
        mu: ``(..., p)`` mean directions, p ≥ 2 (p = 4: unit quaternions
            (w, x, y, z)). Must be unit vectors up to 1e-4 (they are then
            renormalised); zero, non-unit or non-finite μ raises ShapeError.
        kappa: concentration κ > 0, a float or a tensor broadcastable to
            ``mu.shape[:-1]``; unitless (larger = tighter; for p = 4 the mean
            rotation angle is ≈ 4·√(2/(πκ)) rad for large κ).

    Attributes:
        mu: ``(*batch_shape, p)`` unit mean directions, ``kappa``: ``(*batch_shape)``,
        p, batch_shape, dtype (of ``mu``; float32 or float64), device.
    """

    def __init__(self, mu: torch.Tensor, kappa: torch.Tensor | float):
        if not isinstance(mu, torch.Tensor):
            mu = torch.as_tensor(mu, dtype=torch.get_default_dtype())
        if not mu.is_floating_point():
            raise ShapeError(f"mu must be a floating-point tensor, got dtype {mu.dtype}")
        if mu.ndim < 1 or mu.shape[-1] < 2:
            raise ShapeError(f"mu must have shape (..., p) with p >= 2, got {tuple(mu.shape)}")
        k64, _ = _as_kappa(kappa)
        dtype = mu.dtype
        if isinstance(kappa, torch.Tensor):
            dtype = torch.promote_types(dtype, kappa.dtype)
        mu64 = mu.to(torch.float64)
        norm = torch.linalg.vector_norm(mu64, dim=-1, keepdim=True)
        if not bool(torch.all((norm - 1).abs() <= _UNIT_TOL)):
            bad = norm[~((norm - 1).abs() <= _UNIT_TOL)].flatten()[0].item()
            raise ShapeError(f"mu must be unit vectors (|‖mu‖ − 1| <= {_UNIT_TOL}); "
                             f"found norm {bad}")
        try:
            batch = torch.broadcast_shapes(mu.shape[:-1], k64.shape)
        except RuntimeError as exc:
            raise ShapeError(f"kappa of shape {tuple(k64.shape)} does not broadcast with mu of "
                             f"shape {tuple(mu.shape)} (batch {tuple(mu.shape[:-1])})") from exc
        self.p = int(mu.shape[-1])
        self.batch_shape = torch.Size(batch)
        self.dtype = dtype
        self.device = mu.device
        self._mu64 = (mu64 / norm).expand(*batch, self.p)
        self._kappa64 = k64.to(mu.device).expand(batch)
        self._kappa_single = k64.to(mu.device).reshape(1) if k64.numel() == 1 else None
        self.mu = self._mu64.to(dtype)
        self.kappa = self._kappa64.to(dtype)
        self._lcs64_cache = None   # log C_p(κ) + κ, formed on first use (see _lcs64)
        # Householder reflection H = I − v vᵀ/h, v = e1 − μ, h = ‖v‖²/2: H e1 = μ (H = I at μ = e1)
        v = -self._mu64.detach().clone()
        v[..., 0] += 1
        h = 0.5 * (v * v).sum(-1)
        self._reflect_v, self._reflect_h = v, torch.where(h > 0, h, torch.ones_like(h))
        eye = _eye64(self.p, mu.device)
        self._householder = eye - (v.unsqueeze(-1) * v.unsqueeze(-2)) / self._reflect_h[..., None,
                                                                                     None]
        # float32 arithmetic is enough for float32 samples: the constants that need
        # care are formed in float64 (see _wood_constants) and 1 − w is kept apart
        self._work_dtype = torch.float64 if dtype == torch.float64 else torch.float32

    @property
    def _lcs64(self) -> torch.Tensor:
        """``log C_p(κ) + κ`` (float64), kept after the first use unless κ needs a gradient
        (then formed on each use, so that it follows the grad mode of the caller)."""
        if self._lcs64_cache is not None:
            return self._lcs64_cache
        lcs = _log_normalizer_scaled(self.p, self._kappa64)
        if not self._kappa64.requires_grad:
            self._lcs64_cache = lcs
        return lcs

    def __repr__(self) -> str:
        return (f"VonMisesFisher(p={self.p}, batch_shape={tuple(self.batch_shape)}, "
                f"dtype={self.dtype})")

    def sample(self, shape: int | Sequence[int] = (), generator: torch.Generator | None = None
               ) -> torch.Tensor:
        """Draw samples by Wood's (1994) algorithm, fully vectorised (thesis ref. [142]).

        Args:
            shape: sample shape (int or tuple), prepended to the batch shape.
            generator: ``torch.Generator`` on ``self.device`` (None: torch's default).

        Returns:
            ``(*shape, *batch_shape, p)`` unit vectors, dtype ``self.dtype``; not
            differentiable.
        """
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        if not all(isinstance(s, int) and s >= 0 for s in shape):
            raise ShapeError(f"sample shape must be non-negative ints, got {shape}")
        full = (*shape, *self.batch_shape)
        n = math.prod(full)
        # one κ for all samples lets the sampler pool its candidates (see _sample_w)
        kappa = self._kappa_single if self._kappa_single is not None else \
            self._kappa64.expand(full)
        p, work = self.p, self._work_dtype
        if (self._kappa_single is not None and self.batch_shape.numel() == 1 and p <= 4
                and n > 0):
            ops = _native_sampler(self.device)
            if ops is not None:   # the compiled sampler: same algorithm, one pass per sample
                consts = _wood_constants_float(float(self._kappa_single), p)
                x = ops.sample(n, p, *consts, _seed(generator, self.device),
                               self._householder.reshape(p, p), self.dtype == torch.float32)
                return x.reshape(*full, p).to(self.dtype)
        with torch.no_grad():
            omw = _sample_w(kappa.reshape(-1), n, p, work, generator, self.device)
            rows = torch.empty(p, n, dtype=work, device=self.device)   # about e1, components first
            torch.sub(1, omw, out=rows[0])                            # w
            _tangent_rows(rows[1:], omw.mul_(torch.sub(2, omw)).sqrt_(), generator)  # √(1−w²)·v
            if self.batch_shape.numel() == 1:
                # x = H x₀ for all samples at once; the product also interleaves the components
                out = torch.empty(n, p, dtype=work, device=self.device)
                torch.mm(rows.T, self._householder.to(work).T, out=out)
                return out.reshape(*full, p).to(self.dtype)
            v, h = self._reflect_v.to(work), self._reflect_h.to(work)
            rows = rows.reshape(p, *full)
            coef = sum(rows[i] * v[..., i] for i in range(p)) / h     # vᵀx₀ / h
            x = torch.stack([rows[i] - coef * v[..., i] for i in range(p)], -1)
            return x.to(self.dtype)

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``log f_p(x; μ, κ)`` of Eq. (5.33) for unit ``x (..., p)`` broadcast with the batch.

        Computed as ``κ(μᵀx − 1) + (log C_p(κ) + κ)`` in float64: no large
        cancelling terms even at κ = 1e5. Returns ``(...)`` in the promoted dtype
        of ``x`` and the distribution; differentiable in x, μ and κ.
        """
        if not isinstance(x, torch.Tensor):
            raise ShapeError(f"x must be a tensor, got {type(x).__name__}")
        check_last_dims("x", x, (self.p,))
        try:
            torch.broadcast_shapes(x.shape[:-1], self.batch_shape)
        except RuntimeError as exc:
            raise ShapeError(f"x of shape {tuple(x.shape)} does not broadcast with the batch "
                             f"shape {tuple(self.batch_shape)}") from exc
        x64 = x.to(torch.float64)
        if not bool(torch.all((torch.linalg.vector_norm(x64.detach(), dim=-1) - 1).abs()
                              <= _UNIT_TOL)):
            raise ShapeError(f"x must be unit vectors (|‖x‖ − 1| <= {_UNIT_TOL})")
        dot = (x64 * self._mu64).sum(-1)
        out = self._kappa64 * (dot - 1) + self._lcs64
        return out.to(torch.promote_types(x.dtype, self.dtype))

    @property
    def mean_resultant_length(self) -> torch.Tensor:
        """``A_p(κ) = I_(p/2)(κ)/I_(p/2−1)(κ) = E[μᵀx]``, ``(*batch_shape)``."""
        return torch.exp(_log_mean_resultant_length(self.p, self._kappa64)).to(self.dtype)

    @property
    def mean(self) -> torch.Tensor:
        """``E[x] = A_p(κ) μ``, ``(*batch_shape, p)`` (not a unit vector)."""
        a = torch.exp(_log_mean_resultant_length(self.p, self._kappa64))
        return (a.unsqueeze(-1) * self._mu64).to(self.dtype)

    def entropy(self) -> torch.Tensor:
        """Differential entropy ``−log C_p(κ) − κ A_p(κ)`` in nats, ``(*batch_shape)``.

        Written ``−(log C_p + κ) − κ·expm1(log A_p)`` so that κ = 1e5 loses nothing.
        """
        log_a = _log_mean_resultant_length(self.p, self._kappa64)
        h = -self._lcs64 - self._kappa64 * torch.expm1(log_a)
        return h.to(self.dtype)


# --------------------------------------------------------------------------- quaternion noise
def sample_rotation_noise(n: int, kappa: float, generator: torch.Generator | None = None,
                          dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
    """``n`` rotation-noise quaternions ``q_w`` (§5.4.3): vMF on S³ about the identity.

    Draws from Eq. (5.33) with p = 4, μ = (1, 0, 0, 0) and returns them
    canonicalised to ``w ≥ 0`` (``q`` and ``−q`` are the same rotation, so the
    distribution of rotations is unchanged). The rotation axis is uniform; the
    rotation angle θ satisfies ``cos(θ/2) = w`` (see
    :func:`angle_of_quaternion_noise`). κ = 10,000 gives a mean θ ≈ 1.83°,
    κ = 1,000 ≈ 5.78° (the benchmark's IMU noise).

    Args:
        n: number of samples.
        kappa: concentration κ > 0 (a float or 0-d tensor).
        generator: ``torch.Generator`` on ``device``.
        dtype, device: of the result.

    Returns:
        ``(n, 4)`` unit quaternions (w, x, y, z), ``w ≥ 0``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ShapeError(f"n must be a non-negative int, got {n!r}")
    if isinstance(kappa, torch.Tensor) and kappa.numel() != 1:
        raise ShapeError(f"kappa must be a single value, got shape {tuple(kappa.shape)}")
    mu = quaternion.identity(dtype=dtype, device=device)
    kappa = kappa.reshape(()).to(dtype) if isinstance(kappa, torch.Tensor) else kappa
    q = VonMisesFisher(mu, kappa).sample((n,), generator=generator).to(dtype)
    return torch.where(q[..., :1] < 0, -q, q)


def angle_of_quaternion_noise(q: torch.Tensor) -> torch.Tensor:
    """Rotation angle θ ∈ [0, π] in radians of ``(..., 4)`` (w, x, y, z) quaternions.

    The relation used by Eq. (5.35): ``cos(θ/2) = |w|`` (``= w`` for noise from
    :func:`sample_rotation_noise`), i.e. ``μᵀq = cos(θ/2)`` for μ the identity.
    Evaluated as ``2·atan2(‖(x, y, z)‖, |w|)``: accurate near θ = 0, finite gradient.
    """
    check_last_dims("q", q, (4,))
    return 2 * torch.atan2(safe_norm(q[..., 1:]), q[..., 0].abs())


def perturb_quaternions(q: torch.Tensor, kappa: float, generator: torch.Generator | None = None
                        ) -> torch.Tensor:
    """Sensor-orientation noise of Eq. (5.34): ``q̃ = q ∘ q_w``, one ``q_w`` per quaternion.

    Args:
        q: ``(..., 4)`` unit quaternions (w, x, y, z).
        kappa: vMF concentration of the noise (see :func:`sample_rotation_noise`).
        generator: ``torch.Generator`` on ``q.device``.

    Returns:
        ``(..., 4)`` perturbed unit quaternions (same dtype), w ≥ 0.
    """
    check_last_dims("q", q, (4,))
    single = not isinstance(kappa, torch.Tensor) or kappa.numel() == 1
    if single and q.dtype in (torch.float32, torch.float64) and q.numel() > 0:
        ops = _native_sampler(q.device)
        if ops is not None:   # the compiled sampler fused with the product and both sign flips
            consts = _wood_constants_float(_kappa_float(kappa), 4)
            out = ops.perturb(q.reshape(-1, 4), *consts, _seed(generator, q.device))
            return out.reshape(q.shape)
    noise = sample_rotation_noise(q[..., 0].numel(), kappa, generator, dtype=q.dtype,
                                  device=q.device).reshape(q.shape)
    out = quaternion.multiply(q, noise)
    return torch.where(out[..., :1] < 0, -out, out)
