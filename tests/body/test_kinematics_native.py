"""The compiled FK (posenet_hybrid/_ext/kinematics.cpp) equals the eager torch reference.

Every public FK entry point is run twice on the same poses: compiled, and inside
``_ext.disabled()`` (the eager path that the other kinematics tests check against
pytorch_kinematics and an independent scipy loop). ``torch.func`` keeps the eager path;
gradients of the state without axes run the compiled op with a closed-form backward
(tests/body/test_kinematics_grad.py).
"""

import contextlib

import pytest
import torch

from posenet_hybrid import _ext
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.body.skeleton import Dof, Skeleton


@pytest.fixture(scope="module", autouse=True)
def ops(compiled_op):
    return compiled_op("kinematics")


def generic_skeleton():
    """Random axes, a DoF on the root, a rigid joint inside a chain, an end site."""
    g = torch.Generator().manual_seed(8)
    axes = torch.nn.functional.normalize(torch.randn(7, 3, generator=g, dtype=torch.float64), dim=-1)
    dofs = [Dof(f"d{i}", j, tuple(axes[i].tolist())) for i, j in enumerate([0, 1, 1, 3, 4, 4, 4])]
    return Skeleton(["r", "a", "b", "c", "d", "e"], [-1, 0, 1, 2, 0, 4],
                    torch.randn(6, 3, generator=g, dtype=torch.float64), dofs)


def poses(sk, B, dtype, seed=0):
    x = torch.randn(B, sk.pose_dim, generator=torch.Generator().manual_seed(seed),
                    dtype=torch.float64) * 0.8
    x[0] = 0                                             # zero pose: small-angle root series
    x[1, 3:6] = torch.tensor([2e-4, -1e-4, 3e-5])        # tiny root rotation (series branch)
    x[2, 3:6] = torch.tensor([3.0, 0.5, -1.0])           # large root rotation
    return x.to(dtype)


def outputs(chain, x):
    st = chain.state(x)
    R, p = chain.bone_frames_batch_last(x)
    return {"forward": chain(x), "R": st.R, "positions": st.positions, "axes": st.axes,
            "state_no_axes": chain.state(x, axes=False).positions,
            "joint_positions": chain.joint_positions(x), "bone_rotations": chain.bone_rotations(x),
            "batch_last_R": R, "batch_last_p": p,
            "batch_last_G": chain.bone_transforms_batch_last(x)}


@pytest.mark.parametrize("skeleton", ["thesis31", "generic"])
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-13), (torch.float32, 5e-6)])
def test_compiled_equals_eager(skeleton, dtype, tol):
    sk = thesis31() if skeleton == "thesis31" else generic_skeleton()
    chain = KinematicChain(sk, dtype)
    x = poses(sk, 300, dtype)                            # > one parallel_for grain
    fast = outputs(chain, x)
    with _ext.disabled():
        ref = outputs(chain, x)
    for name, r in ref.items():
        assert fast[name].shape == r.shape and fast[name].dtype == r.dtype, name
        torch.testing.assert_close(fast[name], r, atol=tol, rtol=0, msg=name)
    assert fast["state_no_axes"] is not None and chain.state(x, axes=False).axes is None


def test_compiled_path_is_the_one_taken(monkeypatch):
    """Without grad the compiled op runs; a broken op would show (its result is used)."""
    chain = KinematicChain(thesis31(), torch.float64)
    x = poses(chain.skeleton, 5, torch.float64)
    calls = []
    real = chain._native_fk
    monkeypatch.setattr(chain, "_native_fk", lambda *a, **k: calls.append(1) or real(*a, **k))
    chain(x)
    chain.state(x)
    chain.bone_frames_batch_last(x)
    assert len(calls) == 3
    with _ext.disabled():
        chain(x)
    assert len(calls) == 3                                # eager for disabled()
    x.requires_grad_(True)
    chain(x)
    assert len(calls) == 4            # autograd: the compiled state with its closed-form backward
    chain.state(x)
    assert len(calls) == 4            # ... but not where the DoF axes are asked for (eager)


def test_gradients_and_torch_func_use_the_eager_path():
    """requires_grad inputs get a gradient; jacfwd/vmap (pose_jacobian_autograd) still work
    and agree with the analytic Jacobian, which itself runs on the compiled state."""
    sk = thesis31()
    chain = KinematicChain(sk, torch.float64)
    x = poses(sk, 4, torch.float64, seed=3).requires_grad_(True)
    G = chain(x)
    assert G.requires_grad
    g, = torch.autograd.grad(G.sum(), x)
    assert torch.isfinite(g).all() and g.abs().sum() > 0
    pts = sk.rest_positions.to(torch.float64)
    bone = torch.tensor(sk.joint_bone)
    xd = x.detach()
    J_auto = chain.pose_jacobian_autograd(xd, pts, bone, "jacfwd")
    J = chain.pose_jacobian(xd, pts, bone)
    torch.testing.assert_close(J, J_auto, atol=1e-10, rtol=1e-10)
    with _ext.disabled():
        J_eager = chain.pose_jacobian(xd, pts, bone)
    torch.testing.assert_close(J, J_eager, atol=1e-13, rtol=0)


@pytest.mark.parametrize("var", ["POSENET_HYBRID_EXT", "POSENET_NATIVE"])
def test_environment_switch_turns_the_compiled_path_off(monkeypatch, var):
    """POSENET_HYBRID_EXT=0 (or the deprecated POSENET_NATIVE=0), set after the op was
    loaded: load() answers None and every caller runs the eager path."""
    chain = KinematicChain(thesis31(), torch.float64)
    x = poses(chain.skeleton, 3, torch.float64)
    fast = chain(x)
    monkeypatch.setenv(var, "0")
    monkeypatch.setattr(_ext, "_warned_deprecated", False)
    with pytest.warns(DeprecationWarning) if var == "POSENET_NATIVE" else contextlib.nullcontext():
        assert not _ext.enabled()
    assert _ext.load("kinematics") is None and var in _ext.load_error("kinematics")
    calls = []
    monkeypatch.setattr(chain, "_native_fk", lambda *a, **k: calls.append(1))
    torch.testing.assert_close(chain(x), fast, atol=1e-13, rtol=0)
    assert calls == []


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 2e-5)])
def test_compiled_retract_equals_eager_and_scipy(dtype, tol):
    """KinematicChain.retract through the compiled op: equal to the eager se3.log(exp · exp) on small,
    large and near-π root rotations, and its root rotation equal to scipy's composition."""
    from scipy.spatial.transform import Rotation

    sk = thesis31()
    chain = KinematicChain(sk, dtype)
    x = poses(sk, 300, dtype)
    x[3, 3:6] = torch.tensor([0.0, 0.0, 3.14159])              # at π
    dx = (0.05 * torch.randn(300, sk.pose_dim, generator=torch.Generator().manual_seed(3),
                             dtype=torch.float64)).to(dtype)
    dx[0] = 0
    dx[1, 3:6] = torch.tensor([1e-5, 0.0, -2e-5])              # tiny step: series branches
    fast = chain.retract(x, dx)
    with _ext.disabled():
        slow = chain.retract(x, dx)
    torch.testing.assert_close(fast[:, 6:], slow[:, 6:], rtol=0, atol=0)
    # the log is unique up to 2π wraps at π: compare the rotations and the translations
    from posenet_hybrid.geometry import se3
    torch.testing.assert_close(se3.exp(fast[:, :6].double()), se3.exp(slow[:, :6].double()),
                               rtol=0, atol=tol * 10)
    keep = slow[:, 3:6].double().norm(dim=-1) < 3.1
    torch.testing.assert_close(fast[keep, :6], slow[keep, :6], rtol=0, atol=tol)
    ref = Rotation.from_rotvec(dx[:, 3:6].double().numpy()) * Rotation.from_rotvec(x[:, 3:6].double().numpy())
    got = Rotation.from_rotvec(fast[:, 3:6].double().numpy())
    assert (got.inv() * ref).magnitude().max() < (1e-10 if dtype == torch.float64 else 1e-5)
    assert fast.shape == x.shape and fast.dtype == dtype
    # leading batch shapes, and autograd takes the eager path with its gradient
    torch.testing.assert_close(chain.retract(x[:6].reshape(2, 3, -1), dx[:6].reshape(2, 3, -1)),
                               fast[:6].reshape(2, 3, -1), rtol=0, atol=0)
    d = dx[:4].clone().requires_grad_(True)
    chain.retract(x[:4], d).sum().backward()
    assert d.grad is not None and torch.isfinite(d.grad).all()


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
def test_compiled_line_jacobian_equals_eager_and_finite_differences(dtype, tol):
    """KinematicChain.line_jacobian (−n̂ J_p, Eq. 4.4 / 2.58) through the compiled op equals the eager
    −(hat(n) @ pose_jacobian) one pose at a time, and (float64) the finite differences of the
    residual p(retract(x, dx)) × n."""
    sk = thesis31()
    chain = KinematicChain(sk, dtype)
    B, N = 3, 70
    g = torch.Generator().manual_seed(5)
    x = poses(sk, B, dtype)
    bones = torch.randint(sk.n_bones, (B, N), generator=g)
    pts = (0.3 * torch.randn(B, N, 3, generator=g, dtype=torch.float64)).to(dtype)
    n = torch.nn.functional.normalize(torch.randn(B, N, 3, generator=g, dtype=torch.float64), dim=-1)
    n = n.to(dtype)
    valid = torch.rand(B, N, generator=g) > 0.2
    fast = chain.line_jacobian(x, pts, bones, n, valid)
    with _ext.disabled():
        slow = chain.line_jacobian(x, pts, bones, n, valid)
    assert fast.shape == (B, N, 3, sk.pose_dim) and fast.dtype == dtype
    torch.testing.assert_close(fast, slow, rtol=0, atol=tol)
    assert (fast[~valid] == 0).all()
    if dtype == torch.float64:
        def resid(dx):
            y = chain.retract(x[1:2], dx[None])
            p = chain.transform_points(y, pts[1], bones[1])[0]
            return torch.cross(p, n[1], dim=-1)
        eps = 1e-6
        fd = torch.stack([(resid(eps * e) - resid(-eps * e)) / (2 * eps)
                          for e in torch.eye(sk.pose_dim, dtype=dtype)], -1)
        torch.testing.assert_close(fast[1][valid[1]], fd[valid[1]], rtol=0, atol=1e-7)
