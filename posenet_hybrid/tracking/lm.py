"""Batched Levenberg-Marquardt on the pose manifold (thesis §2.6.1, Eq. 2.79–2.81).

One damping value and one accept flag per batch element (independent
hypotheses or sequences in one call), steps applied by a retraction (for
poses: :meth:`KinematicChain.retract`, root twist increments composed on the
left) and projected onto box constraints (joint limits, §2.7.1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch


@dataclass
class LinearSystem:
    """Residuals and Jacobian of a least-squares problem at the current estimate.

    Attributes:
        residuals: ``(B, M)`` stacked residual vector ``e(x)``.
        jacobian: ``(B, M, D)`` ``∂e/∂dx`` at ``dx = 0`` (tangent-space Jacobian); None where
            the caller gives the normal equations instead.
        weights: optional ``(B, M)`` non-negative weights (0 removes a row), e.g. robust
            kernel weights or normalisation (Eq. 4.7).
        normal: optional ``(JᵀWJ (B, D, D), JᵀWe (B, D))``, the normal equations of Eq. (2.81),
            where the caller accumulates them without the dense Jacobian; else
            :meth:`normal_equations` computes them from ``jacobian`` once.
        objective: optional ``(B,)`` value of the objective ``cost(x)`` at this estimate, where
            the linearisation has it (it must equal ``cost(x)``); saves the LM one evaluation.
    """

    residuals: torch.Tensor
    jacobian: torch.Tensor | None
    weights: torch.Tensor | None = None
    normal: tuple[torch.Tensor, torch.Tensor] | None = None
    objective: torch.Tensor | None = None

    def cost(self) -> torch.Tensor:
        """``(B,)`` weighted sum of squares ``Σ w e²``."""
        r2 = self.residuals.square()
        return (r2 if self.weights is None else self.weights * r2).sum(-1)

    def normal_equations(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(JᵀWJ (B, D, D), JᵀWe (B, D))``, computed once per system (a rejected LM step
        re-solves the same system with another damping)."""
        if self.normal is None:
            if self.jacobian is None:
                raise ValueError("a LinearSystem needs a jacobian or its normal equations")
            J, e = self.jacobian, self.residuals
            Jw = J if self.weights is None else J * self.weights[..., None]
            H = Jw.transpose(-1, -2) @ J
            g = (Jw.transpose(-1, -2) @ e[..., None])[..., 0]
            self.normal = (H, g)
        return self.normal


@dataclass
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes:
        x: ``(B, D)`` final estimates.
        cost: ``(B,)`` final cost.
        iterations: ``(B,)`` accepted steps.
        converged: ``(B,)`` bool, step or relative cost change below tolerance.
        history: per iteration, a dict with ``cost (B,)``, ``damping (B,)``, ``accepted (B,)``.
    """

    x: torch.Tensor
    cost: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    history: list = field(default_factory=list)


def solve_step(system: LinearSystem, damping: torch.Tensor) -> torch.Tensor:
    """Damped normal equations ``(JᵀWJ + λ diag(JᵀWJ) + λ·ε I) δ = −JᵀW e`` (Eq. 2.81): ``(B, D)``."""
    H, g = system.normal_equations()
    diag = H.diagonal(dim1=-2, dim2=-1)
    scale = diag.mean(-1, keepdim=True).clamp_min(torch.finfo(H.dtype).tiny)
    reg = damping[:, None] * (diag + 1e-6 * scale)
    H = H + torch.diag_embed(reg)
    return -torch.linalg.solve(H, g[..., None])[..., 0]


def levenberg_marquardt(
    x0: torch.Tensor,
    linearize: Callable[[torch.Tensor], LinearSystem],
    cost: Callable[[torch.Tensor], torch.Tensor],
    retract: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    project: Callable[[torch.Tensor], torch.Tensor] | None = None,
    max_iter: int = 10,
    damping: float = 1e-3,
    step_tol: float = 1e-5,
    cost_tol: float = 1e-6,
) -> LMResult:
    """Minimise ``cost(x)`` for a batch of estimates by damped Gauss-Newton steps.

    Args:
        x0: ``(B, D)`` start.
        linearize: ``x -> LinearSystem`` at ``x`` (residuals and Jacobian).
        cost: ``x -> (B,)`` cost to accept/reject a trial step (same weights as ``linearize``).
        retract: ``(x, dx) -> x'`` applies a tangent step.
        project: optional ``x -> x`` onto the constraints (joint limits).
        max_iter: iterations (steps solved); a new linearisation follows each step that some
            estimate accepted, except the last.
        damping: initial λ; multiplied by 10 on rejection, divided by 10 on acceptance.
        step_tol, cost_tol: convergence when ``|δ|∞ < step_tol`` or the relative cost decrease
            is below ``cost_tol``.

    Returns:
        :class:`LMResult`; estimates that stopped improving keep their best value.
    """
    x = x0
    B = x.shape[0]
    lam = torch.full((B,), damping, dtype=x.dtype, device=x.device)
    iters = torch.zeros(B, dtype=torch.long, device=x.device)
    done = torch.zeros(B, dtype=torch.bool, device=x.device)
    history = []
    system = linearize(x)
    # the objective itself; the linear system's weighted cost may differ (IRLS)
    c = cost(x) if system.objective is None else system.objective
    for it in range(max_iter):
        dx = solve_step(system, lam)
        dx = torch.where(done[:, None], torch.zeros_like(dx), dx)
        x_try = retract(x, dx)
        if project is not None:
            x_try = project(x_try)
        c_try = cost(x_try)
        accept = (c_try < c) & ~done
        x = torch.where(accept[:, None], x_try, x)
        rel = (c - c_try) / c.clamp_min(torch.finfo(c.dtype).tiny)
        iters = iters + accept.long()
        small = (dx.abs().amax(-1) < step_tol) | (accept & (rel < cost_tol)) | (c_try == 0)
        done = done | small
        lam = torch.where(accept, lam / 10, lam * 10).clamp(1e-9, 1e9)
        c = torch.where(accept, c_try, c)
        history.append({"cost": c.clone(), "damping": lam.clone(), "accepted": accept.clone()})
        if bool(done.all()) or it == max_iter - 1:  # no linearisation the last step cannot use
            break
        if bool(accept.any()):  # where every step was rejected, x and its system are unchanged
            system = linearize(x)
    return LMResult(x, c, iters, done, history)
