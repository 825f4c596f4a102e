"""The compiled FK's closed-form backward (posenet_hybrid/body/kinematics_grad.py) equals autograd
through the eager torch path, passes gradcheck, and stays finite at the root's singular point."""

import math

import pytest
import torch

from posenet_hybrid import _ext
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.kinematics_grad import root_vjp
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.geometry import se3

from .test_kinematics_native import generic_skeleton, poses


@pytest.fixture(scope="module", autouse=True)
def ops(compiled_op):
    return compiled_op("kinematics")


def _grads(chain, x, wR, wp, eager):
    x = x.detach().clone().requires_grad_(True)
    ctx = _ext.disabled() if eager else torch.enable_grad()
    with ctx:
        st = chain.state(x, axes=False)
        assert (type(st.R.grad_fn).__name__ == "NativeStateFnBackward") != eager
        L = (st.R * wR).sum() + (st.positions * wp).sum()
        (g,) = torch.autograd.grad(L, x)
    return g


@pytest.mark.parametrize("skeleton", [thesis31, generic_skeleton], ids=["thesis31", "generic"])
def test_backward_equals_autograd_of_the_eager_path(skeleton):
    sk = skeleton()
    chain = KinematicChain(sk, torch.float64)
    x = poses(sk, 6, torch.float64, seed=4)
    x[3, 3:6] = torch.tensor([0.049, 0.0, 0.0])           # either side of the series switch
    x[4, 3:6] = torch.tensor([0.0, 0.0351, -0.0351])
    g = torch.Generator().manual_seed(1)
    J = sk.n_joints
    for _ in range(3):   # random weights: every entry of R and of the positions matters
        wR = torch.randn(6, J, 3, 3, generator=g, dtype=torch.float64)
        wp = torch.randn(6, J, 3, generator=g, dtype=torch.float64)
        ref = _grads(chain, x, wR, wp, eager=True)
        got = _grads(chain, x, wR, wp, eager=False)
        torch.testing.assert_close(got, ref, atol=1e-11, rtol=1e-11)


def test_gradcheck_and_one_output_unused():
    chain = KinematicChain(thesis31(), torch.float64)
    x = poses(chain.skeleton, 3, torch.float64, seed=2).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda y: chain.state(y, axes=False).positions, (x,))
    assert torch.autograd.gradcheck(lambda y: chain.state(y, axes=False).R, (x,))


def test_root_vjp_against_autograd_of_se3_exp_near_and_at_zero():
    g = torch.Generator().manual_seed(3)
    for theta in (0.0, 1e-7, 1e-3, 0.0499, 0.0501, 0.7, 3.1):
        axis = torch.nn.functional.normalize(torch.randn(3, generator=g, dtype=torch.float64), dim=0)
        xi = torch.cat([torch.randn(3, generator=g, dtype=torch.float64), theta * axis])[None]
        MR = torch.randn(1, 3, 3, generator=g, dtype=torch.float64)
        m = torch.randn(1, 3, generator=g, dtype=torch.float64)
        xr = xi.clone().requires_grad_(True)
        G = se3.exp(xr)
        (ref,) = torch.autograd.grad((MR * G[:, :3, :3]).sum() + (m * G[:, :3, 3]).sum(), xr)
        # the same L through the world-twist form: C = axial(M R₀ᵀ) + t₀ × m (module docstring)
        R0, t0 = G[:, :3, :3].detach(), G[:, :3, 3].detach()
        A = MR @ R0.transpose(-1, -2)
        C = torch.stack([A[:, 2, 1] - A[:, 1, 2], A[:, 0, 2] - A[:, 2, 0], A[:, 1, 0] - A[:, 0, 1]], -1)
        got = root_vjp(xi, C + torch.linalg.cross(t0, m), m)
        assert torch.isfinite(got).all()
        torch.testing.assert_close(got, ref, atol=1e-10, rtol=1e-9, msg=f"theta={theta}")
    assert math.isfinite(float(root_vjp(torch.zeros(1, 6, dtype=torch.float64), m, m).sum()))


def test_second_derivatives_are_refused_not_wrong():
    chain = KinematicChain(thesis31(), torch.float64)
    x = poses(chain.skeleton, 3, torch.float64, seed=5).requires_grad_(True)
    (g,) = torch.autograd.grad(chain.state(x, axes=False).positions.square().sum(), x, create_graph=True)
    with pytest.raises(RuntimeError):
        torch.autograd.grad(g.sum(), x)
