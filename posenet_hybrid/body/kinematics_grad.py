"""The compiled forward kinematics with a gradient: the twist form of the FK's vector–Jacobian product.

The compiled FK (``posenet_hybrid/_ext/kinematics.cpp``) has no autograd; with inputs that
require grad the chain used to fall back to the eager torch path (~100 small ops forward and
as many backward, 10 ms per call at B = 3: most of a body-fit step). :class:`NativeStateFn`
runs the compiled forward and differentiates it in closed form (Eq. 2.51, 2.58):

* a revolute DoF ``i`` of joint ``a`` turns every frame of its subtree about the posed axis
  ``ω'_i`` through ``q'_a``: ``∂R_j/∂θ_i = ω̂'_i R_j``, ``∂q'_j/∂θ_i = ω'_i × (q'_j − q'_a)``, so
  with the incoming gradients ``G_j = ∂L/∂R_j`` and ``g_j = ∂L/∂q'_j``

  ``∂L/∂θ_i = ω'_i · Σ_{j ∈ sub(a)} [axial(G_j R_jᵀ) + q'_j × g_j − q'_a × g_j]``,

  where ``axial(M) = (M_zy − M_yz, M_xz − M_zx, M_yx − M_xy)`` (``⟨G, ω̂ R⟩ = ω · axial(G Rᵀ)``);
* the root motion ``G₀ = se3.exp(ξ)``, ``ξ = x[:6] = (v, ω)``, ``R₀ = exp(ω̂)``,
  ``t₀ = J_l(ω) v`` with ``J_l = I + a(θ) ω̂ + b(θ) ω̂²``, ``a = (1 − cos θ)/θ²``,
  ``b = (θ − sin θ)/θ³`` (Eq. 2.19), moves every frame: a world twist ``δ`` on the left turns
  ``R_j`` by ``δ̂_ω`` and moves ``q'_j`` by ``δ_v + δ_ω × q'_j``. With ``m = Σ_j g_j`` and
  ``C = Σ_j axial(G_j R_jᵀ) + q'_j × g_j`` (all joints), ``dR₀ = (J_l dω)^ R₀`` gives
  ``∂L/∂ω ⊃ J_lᵀ (C − t₀ × m)``, and ``L ⊃ mᵀ J_l(ω) v`` (the translation) gives
  ``∂L/∂v = J_lᵀ m`` and the derivative of ``f(ω) = m·v + a ω·(v × m) + b [(ω·m)(ω·v) − θ² m·v]``
  (:func:`root_vjp`; ``a'/θ``, ``b'/θ`` by their series near θ = 0).

Tested against the eager path's autograd and by ``gradcheck`` (tests/body/test_kinematics_grad.py).
First derivatives only (``once_differentiable``): a second backward raises instead of being
silently wrong.
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from ..geometry import so3

__all__ = ["NativeStateFn", "axial", "fk_vjp_dofs", "root_vjp"]


def axial(M: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3) -> (..., 3)``: the vector ``a`` with ``⟨M, ω̂⟩ = ω · a`` for every ``ω``
    (twice ``so3.vee`` of its skew part)."""
    return 2.0 * so3.vee(M)


def fk_vjp_dofs(c: torch.Tensor, p: torch.Tensor, w: torch.Tensor, gp: torch.Tensor,
                subtree: torch.Tensor, dof_joint: torch.Tensor) -> torch.Tensor:
    """``∂L/∂θ (B, n)`` of the revolute DoFs (module docstring).

    Args:
        c: ``(B, J, 3)`` per joint ``axial(G_j R_jᵀ) + q'_j × g_j``.
        p: ``(B, J, 3)`` posed joint positions (m).
        w: ``(B, n, 3)`` posed unit DoF axes ``ω'_i``.
        gp: ``(B, J, 3)`` the incoming gradient of the positions ``g_j``.
        subtree: ``(n, J)`` float, 1 where DoF ``i`` moves joint ``j`` (its joint is ``j`` or an
            ancestor of ``j``).
        dof_joint: ``(n,)`` long, the joint of each DoF.
    """
    S1 = torch.einsum("ij,bjk->bik", subtree, c)
    S2 = torch.einsum("ij,bjk->bik", subtree, gp)
    q = p.index_select(1, dof_joint)                                       # (B, n, 3)
    return (w * (S1 - torch.linalg.cross(q, S2))).sum(-1)


def _series_switch(theta: torch.Tensor, closed, series, small: float = 0.05) -> torch.Tensor:
    """``closed(θ)`` where ``θ ≥ small``, ``series(θ)`` below (both evaluated on safe inputs)."""
    safe = torch.where(theta < small, torch.full_like(theta, 1.0), theta)
    return torch.where(theta < small, series(theta), closed(safe))


def root_vjp(xi: torch.Tensor, C: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """``∂L/∂ξ (B, 6)`` of the root twist ``ξ = (v, ω)`` (module docstring).

    Args:
        xi: ``(B, 6)`` root coordinates ``x[:6]``.
        C: ``(B, 3)`` ``Σ_j axial(G_j R_jᵀ) + q'_j × g_j``; m: ``(B, 3)`` ``Σ_j g_j``.
    """
    v, w = xi[:, :3], xi[:, 3:]
    th = w.norm(dim=-1, keepdim=True)
    t2 = th * th
    a = _series_switch(th, lambda t: (1 - torch.cos(t)) / t ** 2, lambda t: 0.5 - t ** 2 / 24 + t ** 4 / 720)
    b = _series_switch(th, lambda t: (t - torch.sin(t)) / t ** 3,
                       lambda t: 1 / 6 - t ** 2 / 120 + t ** 4 / 5040)
    da = _series_switch(th, lambda t: (t * torch.sin(t) - 2 + 2 * torch.cos(t)) / t ** 4,
                        lambda t: -1 / 12 + t ** 2 / 180 - t ** 4 / 6720)                # a'(θ)/θ
    db = _series_switch(th, lambda t: (t * (1 - torch.cos(t)) - 3 * t + 3 * torch.sin(t)) / t ** 5,
                        lambda t: -1 / 60 + t ** 2 / 1260 - t ** 4 / 60480)              # b'(θ)/θ
    cross = torch.linalg.cross

    def jl_t(u):   # J_lᵀ u = u − a ω × u + b ω × (ω × u)
        wu = cross(w, u)
        return u - a * wu + b * cross(w, wu)

    t0 = v + a * cross(w, v) + b * cross(w, cross(w, v))                      # J_l v
    vm = cross(v, m)
    wm, wv, mv = (w * m).sum(-1, keepdim=True), (w * v).sum(-1, keepdim=True), (m * v).sum(-1, keepdim=True)
    g_trans = (da * (w * vm).sum(-1, keepdim=True) * w + a * vm
               + db * (wm * wv - t2 * mv) * w + b * (m * wv + v * wm - 2 * w * mv))
    return torch.cat([jl_t(m), jl_t(C - cross(t0, m)) + g_trans], -1)


class NativeStateFn(torch.autograd.Function):
    """``(R (B, J, 3, 3), positions (B, J, 3))`` of poses ``x (B, D)`` by the compiled FK, with
    the closed-form backward of the module docstring. Call through
    :meth:`~.kinematics.KinematicChain.state` (it picks this path for CPU inputs that require
    grad when the compiled op is there)."""

    @staticmethod
    def forward(ctx, x, chain, ops):
        with torch.no_grad():
            R, p, w = chain._native_fk(ops, x.detach(), 0, False, True)[:3]
        ctx.save_for_backward(x.detach(), R, p, w)
        ctx.chain = chain
        return R, p

    @staticmethod
    @once_differentiable
    def backward(ctx, gR, gp):
        x, R, p, w = ctx.saved_tensors
        chain = ctx.chain
        gR = torch.zeros_like(R) if gR is None else gR
        gp = torch.zeros_like(p) if gp is None else gp
        c = axial(gR @ R.transpose(-1, -2)) + torch.linalg.cross(p, gp)       # (B, J, 3)
        g_dofs = fk_vjp_dofs(c, p, w, gp, chain.ancestor.t().to(R.dtype), chain.dof_joint)
        return torch.cat([root_vjp(x[:, :6], c.sum(1), gp.sum(1)), g_dofs], -1), None, None
