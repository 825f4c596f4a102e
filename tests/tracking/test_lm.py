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


def test_linearises_once_per_step_it_can_use():
    """max_iter steps need at most max_iter linearisations: none after the last step, none after
    a step every estimate rejected (x unchanged); the normal equations are computed once per
    linearisation (a rejected step re-solves them with more damping)."""
    t = torch.linspace(0, 1, 20, dtype=torch.float64)
    y = 2.0 * torch.exp(-1.5 * t)

    def run(sign):
        calls = {"lin": 0, "normal": 0}

        class Counting(LinearSystem):
            def normal_equations(self):
                if self.normal is None:
                    calls["normal"] += 1
                return super().normal_equations()

        def linearize(p):
            calls["lin"] += 1
            e = torch.exp(p[:, 1:2] * t)
            return Counting(p[:, :1] * e - y, sign * torch.stack([e, p[:, :1] * t * e], -1))

        def cost(p):
            return (p[:, :1] * torch.exp(p[:, 1:2] * t) - y).square().sum(-1)

        x0 = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
        res = levenberg_marquardt(x0, linearize, cost, lambda p, d: p + d, max_iter=4,
                                  step_tol=0, cost_tol=0)
        return res, calls

    res, calls = run(1.0)                     # every step accepted
    assert len(res.history) == 4 and bool(torch.stack([h["accepted"] for h in res.history]).all())
    assert calls == {"lin": 4, "normal": 4}
    res, calls = run(-1.0)                    # a Jacobian of the wrong sign: every step uphill
    assert len(res.history) == 4 and not bool(torch.stack([h["accepted"] for h in res.history]).any())
    assert calls == {"lin": 1, "normal": 1}
    assert torch.equal(res.x, torch.tensor([[1.0, 0.0]], dtype=torch.float64))
