"""Batched Levenberg-Marquardt against scipy.optimize.least_squares."""

import numpy as np
import torch
from scipy.optimize import least_squares

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.tracking.lm import LinearSystem, levenberg_marquardt


def test_curve_fit_matches_scipy():
    """Exponential fits y = a·exp(b t) + c for a batch of 5 data sets, Euclidean retraction."""
    gen = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, 40, dtype=torch.float64)
    truth = torch.tensor([[2.0, -1.5, 0.3], [1.0, 0.5, -0.2], [0.5, -3.0, 1.0],
                          [3.0, 0.2, 0.0], [1.5, -0.7, 0.4]], dtype=torch.float64)
    y = truth[:, :1] * torch.exp(truth[:, 1:2] * t) + truth[:, 2:]
    y = y + 0.01 * torch.randn(y.shape, generator=gen, dtype=torch.float64)

    def residuals(p):
        return p[:, :1] * torch.exp(p[:, 1:2] * t) + p[:, 2:] - y

    def linearize(p):
        e = torch.exp(p[:, 1:2] * t)
        J = torch.stack([e, p[:, :1] * t * e, torch.ones_like(e)], dim=-1)
        return LinearSystem(residuals(p), J)

    x0 = torch.tensor([[1.0, 0.0, 0.0]] * 5, dtype=torch.float64)
    res = levenberg_marquardt(x0, linearize, lambda p: residuals(p).square().sum(-1),
                              lambda p, d: p + d, max_iter=100, step_tol=1e-12, cost_tol=1e-14)
    for i in range(5):
        ref = least_squares(
            lambda p, i=i: (p[0] * np.exp(p[1] * t.numpy()) + p[2] - y[i].numpy()),
            x0[i].numpy(), method="lm", xtol=1e-14, ftol=1e-14)
        assert np.allclose(res.x[i].numpy(), ref.x, atol=1e-6)
        assert abs(float(res.cost[i]) - 2 * ref.cost) < 1e-10
    assert res.converged.all()
    costs = torch.stack([h["cost"] for h in res.history])
    assert (costs[1:] <= costs[:-1] + 1e-15).all()  # never increases


def test_pose_fit_to_joint_positions_reaches_zero():
    """Inverse kinematics as least squares on the pose manifold (retraction + joint limits)."""
    skel = thesis31()
    chain = KinematicChain(skel, torch.float64)
    gen = torch.Generator().manual_seed(1)
    x_true = skel.clamp_to_limits(torch.randn(4, skel.pose_dim, generator=gen,
                                              dtype=torch.float64) * 0.3)
    pts = skel.rest_positions
    bone = torch.tensor(skel.joint_bone)
    target = chain.transform_points(x_true, pts, bone)

    def linearize(x):
        r = (chain.transform_points(x, pts, bone) - target).reshape(4, -1)
        return LinearSystem(r, chain.pose_jacobian(x, pts, bone).reshape(4, -1, skel.pose_dim))

    x0 = x_true.clone()
    x0[:, 6:] = skel.clamp_to_limits(x_true + 0.15 * torch.randn(x_true.shape, generator=gen,
                                                                 dtype=torch.float64))[:, 6:]
    res = levenberg_marquardt(x0, linearize, lambda x: linearize(x).cost(), chain.retract,
                              skel.clamp_to_limits, max_iter=50, step_tol=1e-12, cost_tol=0)
    assert (res.cost < 1e-12).all()
    lo, hi = skel.limits()
    assert (res.x[:, 6:] >= lo[6:]).all() and (res.x[:, 6:] <= hi[6:]).all()
