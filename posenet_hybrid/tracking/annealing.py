"""Interacting simulated annealing / annealed particle filter (thesis §2.6.2 Alg. 1, §5.4.4 Alg. 2).

Each layer ``k``: **weighting** ``π_i ∝ exp(−β_k E(x_i))`` (Eq. 5.38), **resampling**
(multinomial, or Gall et al.'s interacting selection that keeps a particle with
probability ``π_i / max π`` and replaces only the others), **diffusion** with a
Gaussian of covariance ``Σ = α_Σ/(N−1) (ρI + Σ_i (x_i − µ)(x_i − µ)ᵀ)``
(Eq. 5.37). The estimate is the weighted mean of the last layer's (full-space)
particles (Eq. 5.39). Everything is batched over particles: one cost call per
layer for all of them.

The search space can differ from the pose space: ``cost`` receives particles
``(N, d)`` (for the IK sampling tracker, the active manifold coordinates) and
returns their energies and the full poses they stand for.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from .. import _ext
from ..errors import ConfigError

CostFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


@dataclass
class AnnealingConfig:
    """Settings of :func:`anneal` (defaults: the thesis' 200 particles × 15 layers).

    Attributes:
        n_particles: N.
        n_layers: number of annealing layers M.
        alpha: α_Σ, diffusion covariance scale (Eq. 5.37).
        rho: ρ, regulariser added to the sample covariance (Eq. 5.37), in squared units of
            the search space.
        schedule: ``"adaptive"`` (β chosen per layer so that the effective sample size of
            the weights is ``survival`` · N, Deutscher's survival rate, never decreasing) or ``"polynomial"``
            (``β_k = beta0 · (k + 1)^power``, Gall et al.'s ISA).
        survival: target survival rate for the adaptive schedule.
        beta0, power: polynomial schedule parameters.
        resampling: ``"multinomial"`` or ``"interacting"`` (Gall's selection).
        alpha_decay: α_Σ is multiplied by this after each layer (1 = constant).
    """

    n_particles: int = 200
    n_layers: int = 15
    alpha: float = 0.4
    rho: float = 1e-6
    schedule: str = "adaptive"
    survival: float = 0.5
    beta0: float = 1.0
    power: float = 0.7
    resampling: str = "interacting"
    alpha_decay: float = 0.9

    def __post_init__(self):
        if self.n_particles < 2 or self.n_layers < 1:
            raise ConfigError("annealing needs n_particles ≥ 2 and n_layers ≥ 1")
        if self.schedule not in ("adaptive", "polynomial"):
            raise ConfigError(f"schedule must be 'adaptive' or 'polynomial', got {self.schedule!r}")
        if self.resampling not in ("multinomial", "interacting"):
            raise ConfigError("resampling must be 'multinomial' or 'interacting', "
                              f"got {self.resampling!r}")
        if not 0 < self.survival < 1:
            raise ConfigError(f"survival must be in (0, 1), got {self.survival}")


@dataclass
class AnnealingResult:
    """Outcome of :func:`anneal`.

    Attributes:
        estimate: ``(D,)`` weighted mean of the last layer's full poses (Eq. 5.39).
        particles: ``(N, d)`` search-space particles after the last weighting.
        poses: ``(N, D)`` their full poses.
        weights: ``(N,)`` normalised weights of the last layer.
        energies: ``(N,)`` their energies.
        history: per layer ``{"beta", "min_energy", "mean_energy", "ess"}``.
    """

    estimate: torch.Tensor
    particles: torch.Tensor
    poses: torch.Tensor
    weights: torch.Tensor
    energies: torch.Tensor
    history: list = field(default_factory=list)


def normalized_weights(energies: torch.Tensor, beta: torch.Tensor | float) -> torch.Tensor:
    """``π_i ∝ exp(−β E_i)`` normalised, computed stably (Eq. 5.38): ``(N,) -> (N,)``.

    Non-finite energies get weight 0 (all non-finite → uniform).
    """
    E = torch.where(torch.isfinite(energies), energies, torch.full_like(energies, float("inf")))
    logw = -beta * (E - E.min())
    if not torch.isfinite(E).any():
        return torch.full_like(energies, 1.0 / len(energies))
    return torch.softmax(logw, dim=0)


def effective_sample_size(weights: torch.Tensor) -> torch.Tensor:
    """``1 / Σ π_i²`` for normalised weights."""
    return 1.0 / weights.square().sum()


_TINY = {t: np.finfo(t).tiny for t in (np.float16, np.float32, np.float64)}


def adaptive_beta(energies: torch.Tensor, survival: float, iters: int = 3, grid: int = 33) -> torch.Tensor:
    """β with effective sample size ``survival · N`` (Deutscher et al.).

    The ESS falls monotonically with β; it is searched on log β ∈ [−12, 12] (β in units
    of 1 / mean energy spread) by ``iters`` rounds of a ``grid``-point bracket, each
    round one batched softmax over all grid points: a bracket of 24 / 32³ ≈ 7·10⁻⁴ in
    log β with the defaults.
    """
    N = len(energies)
    out = {"dtype": energies.dtype, "device": energies.device}
    # NumPy: ~30 operations on (grid, N) arrays, where torch's per-call overhead was 1–2 ms a layer
    e = energies.detach().cpu().numpy()
    finite = np.isfinite(e)
    all_finite = bool(finite.all())
    ef = e if all_finite else e[finite]
    if ef.size == 0:
        return torch.ones((), **out)
    e_min = ef.min()
    spread = ef - e_min                           # >= 0
    if not spread.max() > 0:                      # all energies equal: nothing to prefer, uniform weights
        return torch.zeros((), **out)
    scale = max(spread.mean(), _TINY[e.dtype.type])
    dE = (e - e_min) / scale if all_finite else \
        np.where(finite, (e - e_min) / scale, np.inf).astype(e.dtype)   # (N,), inf for non-finite
    target = survival * N
    lo, hi = -12.0, 12.0
    ops = _ext.load_for("annealing", energies) if dE.dtype == np.float64 and iters >= 1 \
        and grid >= 2 else None
    if ops is not None:      # the compiled search: the same grid, bisected (_ext/annealing.cpp)
        lo, hi = ops.ess_bracket(torch.from_numpy(np.ascontiguousarray(dE)), float(target), lo, hi,
                                 int(iters), int(grid))
    else:
        for _ in range(iters):
            logb = np.linspace(lo, hi, grid, dtype=e.dtype)
            a = -np.exp(logb)[:, None] * dE[None]                           # (grid, N), -inf: weight 0
            w = np.exp(a - a.max(1, keepdims=True))
            w /= w.sum(1, keepdims=True)
            ess = 1.0 / np.square(w).sum(1)
            k = int((ess > target).sum()) - 1                          # last grid point above target
            if k < 0:
                lo, hi = float(logb[0]) - (hi - lo), float(logb[0])
                break
            if k >= grid - 1:
                lo = hi = float(logb[-1])
                break
            lo, hi = float(logb[k]), float(logb[k + 1])
    return torch.tensor(math.exp(0.5 * (lo + hi)) / float(scale), **out)


def resample(weights: torch.Tensor, method: str, generator: torch.Generator | None = None
             ) -> torch.Tensor:
    """Indices ``(N,)`` of the surviving particles.

    ``"multinomial"``: N draws from the weights. ``"interacting"`` (Gall et al.): particle
    ``i`` is kept with probability ``π_i / max π``; the others are replaced by draws from
    the weights, so good particles are never lost.
    """
    N = len(weights)
    drawn = torch.multinomial(weights, N, replacement=True, generator=generator)
    if method == "multinomial":
        return drawn
    keep = torch.rand(N, generator=generator, dtype=weights.dtype, device=weights.device) < (
        weights / weights.max())
    return torch.where(keep, torch.arange(N, device=weights.device), drawn)


def diffusion_covariance(particles: torch.Tensor, alpha: float, rho: float) -> torch.Tensor:
    """``Σ = α/(N−1) (ρI + Σ_i (x_i − µ)(x_i − µ)ᵀ)`` (Eq. 5.37): ``(N, d) -> (d, d)``."""
    N, d = particles.shape
    c = particles - particles.mean(0)
    eye = torch.eye(d, dtype=particles.dtype, device=particles.device)
    return alpha / (N - 1) * (rho * eye + c.T @ c)


def diffuse(particles: torch.Tensor, cov: torch.Tensor, generator: torch.Generator | None = None
            ) -> torch.Tensor:
    """Add zero-mean Gaussian noise of covariance ``cov`` to every particle: ``(N, d)``."""
    L = torch.linalg.cholesky(cov + 1e-12 * torch.eye(len(cov), dtype=cov.dtype, device=cov.device))
    z = torch.randn(particles.shape, generator=generator, dtype=particles.dtype,
                    device=particles.device)
    return particles + z @ L.T


def anneal(cost: CostFn, particles: torch.Tensor, config: AnnealingConfig | None = None,
           generator: torch.Generator | None = None,
           diffusion: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
           ) -> AnnealingResult:
    """Minimise ``cost`` by interacting simulated annealing (Alg. 1 / Alg. 2 of the thesis).

    Args:
        cost: ``(N, d) -> (energies (N,), full poses (N, D))``; called once per layer.
        particles: ``(N, d)`` initial particles (e.g. the predicted particle set).
        config: :class:`AnnealingConfig`.
        generator: source of randomness (required for reproducible runs).
        diffusion: ``(particles (N, d), Σ (d, d)) -> (N, d)`` replacing :func:`diffuse`
            (the rejection-sampling baseline RS redraws diffusions that break the sensor
            constraints, :mod:`.baselines`).

    Returns:
        :class:`AnnealingResult` with the weighted-mean estimate of the last layer.
    """
    cfg = config or AnnealingConfig()
    x = particles
    alpha = cfg.alpha
    history = []
    beta_prev = torch.tensor(0.0, dtype=x.dtype)
    for k in range(cfg.n_layers):
        E, poses = cost(x)
        if cfg.schedule == "adaptive":
            # the temperature only decreases: β never falls below the previous layer's
            beta = torch.maximum(adaptive_beta(E, cfg.survival), beta_prev)
            beta_prev = beta
        else:
            beta = torch.tensor(cfg.beta0 * (k + 1) ** cfg.power, dtype=x.dtype)
        w = normalized_weights(E, beta)
        history.append({"beta": float(beta), "min_energy": float(E.min()),
                        "mean_energy": float(E[torch.isfinite(E)].mean()) if torch.isfinite(E).any()
                        else float("inf"), "ess": float(effective_sample_size(w))})
        if k == cfg.n_layers - 1:
            estimate = (w[:, None] * poses).sum(0)
            return AnnealingResult(estimate, x, poses, w, E, history)
        idx = resample(w, cfg.resampling, generator)
        x = x[idx]
        cov = diffusion_covariance(x, alpha, cfg.rho)
        x = diffuse(x, cov, generator) if diffusion is None else diffusion(x, cov)
        alpha *= cfg.alpha_decay
    raise AssertionError("unreachable")
