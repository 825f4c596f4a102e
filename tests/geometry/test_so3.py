"""Tests of posenet_hybrid.geometry.so3 against scipy's Rotation and scipy.linalg."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry import so3

# dtype -> tolerance (kornia style): one table for the whole file.
TOL = {torch.float32: 2e-5, torch.float64: 1e-10}
DTYPES = [torch.float32, torch.float64]
SHAPES = [(), (5,), (2, 3)]
# Angles that exercise every branch: exact zero, the Taylor branches and just past their
# float32 threshold (θ² = 1e-3), generic, near and at π.
EDGE_ANGLES = [0.0, 1e-8, 1e-4, 0.02, 0.04, 1.0, 2.5, math.pi - 1e-6, math.pi]
AXES = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 1, 1), (-1, 2, 0.5), (0.3, -0.2, -0.9)]


def _unit(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a / np.linalg.norm(a)


def _random_rotvecs(shape: tuple[int, ...], seed: int) -> np.ndarray:
    """Rotation vectors of uniformly random rotations (angles in [0, π]), float64."""
    n = int(np.prod(shape)) if shape else 1
    rv = Rotation.random(n, random_state=seed).as_rotvec()
    return rv.reshape(*shape, 3)


def _np_hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _close(a: torch.Tensor, b, dtype) -> None:
    b = torch.as_tensor(np.asarray(b), dtype=torch.float64)
    torch.testing.assert_close(a.double(), b, atol=TOL[dtype], rtol=TOL[dtype])


def _close_up_to_pi_sign(w: torch.Tensor, ref: np.ndarray, dtype) -> None:
    """``w == ref``, or ``w == −ref`` where the angle is π (both are the same rotation)."""
    w = w.double().numpy()
    err = np.minimum(np.abs(w - ref).max(-1), np.abs(w + ref).max(-1))
    same = np.abs(w - ref).max(-1)
    at_pi = np.linalg.norm(ref, axis=-1) > math.pi - 10 * TOL[dtype]
    bad = np.where(at_pi, err, same)
    assert bad.max() < TOL[dtype], f"max error {bad.max()}"


# --------------------------------------------------------------------------- hat / vee
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_hat_is_cross_product_and_vee_inverts_it(dtype, shape):
    g = torch.Generator().manual_seed(0)
    w = torch.randn(*shape, 3, generator=g, dtype=dtype)
    p = torch.randn(*shape, 3, generator=g, dtype=dtype)
    W = so3.hat(w)
    assert W.shape == (*shape, 3, 3)
    cross = np.cross(w.double().numpy(), p.double().numpy())
    _close((W @ p[..., None])[..., 0], cross, dtype)
    _close(W + W.transpose(-1, -2), np.zeros(W.shape), dtype)
    _close(so3.vee(W), w.double().numpy(), dtype)


def test_vee_takes_skew_part():
    M = torch.randn(4, 3, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    skew = 0.5 * (M - M.transpose(-1, -2))
    torch.testing.assert_close(so3.vee(M), so3.vee(skew))


@pytest.mark.parametrize("fn,shape", [(so3.hat, (3, 4)), (so3.vee, (3, 4)), (so3.exp, (2,)),
                                      (so3.log, (4, 4)), (so3.left_jacobian, (4,))])
def test_wrong_shape_raises_shape_error(fn, shape):
    with pytest.raises(ShapeError):
        fn(torch.zeros(shape))


# --------------------------------------------------------------------------- exp
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_exp_matches_scipy_on_random_rotvecs(dtype, shape):
    rv = _random_rotvecs(shape, seed=2) * 1.7  # angles up to 1.7π, beyond the principal range
    R = so3.exp(torch.tensor(rv, dtype=dtype))
    assert R.shape == (*shape, 3, 3) and R.dtype == dtype
    ref = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(*shape, 3, 3)
    _close(R, ref, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", EDGE_ANGLES)
@pytest.mark.parametrize("axis", AXES)
def test_exp_and_log_at_edge_angles(dtype, angle, axis):
    w = _unit(axis) * angle
    R = so3.exp(torch.tensor(w, dtype=dtype))
    _close(R, Rotation.from_rotvec(w).as_matrix(), dtype)
    assert bool(so3.is_rotation(R))
    w_log = so3.log(R)
    # exp(log(R)) == R at every angle, including exactly π
    _close(so3.exp(w_log), R.double().numpy(), dtype)
    _close_up_to_pi_sign(w_log, w, dtype)
    # and scipy's rotvec of the same matrix (float64 copy)
    _close_up_to_pi_sign(w_log, Rotation.from_matrix(R.double().numpy()).as_rotvec(), dtype)


# --------------------------------------------------------------------------- log
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_log_matches_scipy_rotvec(dtype, shape):
    rv = _random_rotvecs(shape, seed=3)
    R = torch.tensor(Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(*shape, 3, 3),
                     dtype=dtype)
    w = so3.log(R)
    assert w.shape == (*shape, 3)
    _close(w, rv, dtype)
    assert float(w.double().norm(dim=-1).max()) <= math.pi + TOL[dtype]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("delta", [1e-6, 1e-5, 1e-3])
def test_log_keeps_axis_near_pi(dtype, delta):
    """No sign or axis flip just below π, over many random axes."""
    g = torch.Generator().manual_seed(4)
    a = torch.randn(2000, 3, generator=g, dtype=torch.float64)
    w = (a / a.norm(dim=-1, keepdim=True)) * (math.pi - delta)
    R = so3.exp(w.to(dtype))
    w_log = so3.log(R)
    _close(w_log, w.numpy(), dtype)  # same axis, same sign
    _close(so3.exp(w_log), R.double().numpy(), dtype)
    _close(w_log, Rotation.from_matrix(R.double().numpy()).as_rotvec(), dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_log_exactly_pi_has_angle_pi(dtype):
    for axis in AXES:
        R = torch.tensor(Rotation.from_rotvec(_unit(axis) * math.pi).as_matrix(), dtype=dtype)
        w = so3.log(R)
        assert abs(float(w.double().norm()) - math.pi) < 10 * TOL[dtype]
        _close(so3.exp(w), R.double().numpy(), dtype)


# --------------------------------------------------------------------------- Jacobians
def _reference_left_jacobian(w: np.ndarray) -> np.ndarray:
    """``∫₀¹ exp(s ŵ) ds``: top-right block of ``expm([[ŵ, I], [0, 0]])``."""
    M = np.zeros((6, 6))
    M[:3, :3] = _np_hat(w)
    M[:3, 3:] = np.eye(3)
    return scipy.linalg.expm(M)[:3, 3:]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-3, 0.02, 1.0, 3.0, math.pi - 1e-6])
def test_left_jacobian_and_inverse(dtype, angle):
    w = _unit((0.2, -0.7, 0.4)) * angle
    ref = _reference_left_jacobian(w)
    V = so3.left_jacobian(torch.tensor(w, dtype=dtype))
    Vinv = so3.left_jacobian_inverse(torch.tensor(w, dtype=dtype))
    _close(V, ref, dtype)
    # V⁻¹ grows like 1/(π − θ) only past π; below it it is well conditioned.
    _close(Vinv, np.linalg.inv(ref), dtype)


def test_left_jacobian_batched():
    rv = _random_rotvecs((2, 3), seed=5)
    V = so3.left_jacobian(torch.tensor(rv))
    Vinv = so3.left_jacobian_inverse(torch.tensor(rv))
    for i in range(2):
        for j in range(3):
            ref = _reference_left_jacobian(rv[i, j])
            _close(V[i, j], ref, torch.float64)
            _close(Vinv[i, j], np.linalg.inv(ref), torch.float64)


# --------------------------------------------------------------------------- projection
def test_project_to_so3_is_polar_factor():
    rng = np.random.default_rng(6)
    R = Rotation.random(20, random_state=6).as_matrix()
    M = R + 0.05 * rng.standard_normal(R.shape)
    P = so3.project_to_so3(torch.tensor(M))
    for k in range(len(M)):
        U, _ = scipy.linalg.polar(M[k])
        _close(P[k], U, torch.float64)
    assert bool(so3.is_rotation(P).all())


def test_is_rotation_rejects_reflections_and_scaling():
    R = torch.tensor(Rotation.random(3, random_state=7).as_matrix())
    assert bool(so3.is_rotation(R).all())
    assert not bool(so3.is_rotation(-R).any())
    assert not bool(so3.is_rotation(1.01 * R).any())


# --------------------------------------------------------------------------- Euler / Davenport
AXIS_TRIPLES = {
    "xyz": np.eye(3),
    "zyx": np.eye(3)[[2, 1, 0]],
    "yxz_left": np.eye(3)[[1, 0, 2]],  # y × x = −z: left-handed
    "xy-z_left": np.array([[1, 0, 0], [0, 1, 0], [0, 0, -1.0]]),
    "random_right": Rotation.random(random_state=8).as_matrix().T,
    "random_left": Rotation.random(random_state=9).as_matrix().T * np.array([[1], [1], [-1.0]]),
}


def _compose(axes: np.ndarray, angles: torch.Tensor) -> torch.Tensor:
    ax = torch.tensor(axes, dtype=angles.dtype)
    R = so3.exp(angles[..., 0, None] * ax[0])
    R = R @ so3.exp(angles[..., 1, None] * ax[1])
    return R @ so3.exp(angles[..., 2, None] * ax[2])


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("name", list(AXIS_TRIPLES))
def test_product_of_exponentials_is_scipy_intrinsic_davenport(name):
    axes = AXIS_TRIPLES[name]
    rng = np.random.default_rng(10)
    angles = rng.uniform(-math.pi, math.pi, (50, 3))
    R = _compose(axes, torch.tensor(angles))
    ref = Rotation.from_davenport(axes, "intrinsic", angles).as_matrix()
    _close(R, ref, torch.float64)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", list(AXIS_TRIPLES))
def test_euler_angles_match_scipy_as_davenport(dtype, name):
    axes = AXIS_TRIPLES[name]
    rng = np.random.default_rng(11)
    angles = rng.uniform(-math.pi, math.pi, (2, 25, 3))
    angles[..., 1] = rng.uniform(-math.pi / 2 + 0.05, math.pi / 2 - 0.05, (2, 25))
    R = _compose(axes, torch.tensor(angles)).to(dtype)
    out = so3.euler_angles(R, torch.tensor(axes, dtype=dtype))
    assert out.shape == (2, 25, 3)
    ref = Rotation.from_matrix(R.double().reshape(-1, 3, 3).numpy()).as_davenport(
        axes, "intrinsic").reshape(2, 25, 3)
    err = np.abs(_wrap(out.double().numpy() - ref))
    assert err.max() < 100 * TOL[dtype]
    _close(_compose(axes, out.double()), R.double().numpy(), dtype)


@pytest.mark.filterwarnings("ignore:Gimbal lock detected")  # scipy's, expected here
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", list(AXIS_TRIPLES))
@pytest.mark.parametrize("mid", [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-7, math.pi / 2 - 1e-4])
def test_euler_angles_near_gimbal_lock(dtype, name, mid):
    axes = AXIS_TRIPLES[name]
    angles = torch.tensor([[0.4, mid, -1.1], [-2.0, mid, 0.7]], dtype=torch.float64)
    R = _compose(axes, angles).to(dtype).requires_grad_(True)
    out = so3.euler_angles(R, torch.tensor(axes, dtype=dtype))
    _close(_compose(axes, out.double()), R.detach().double().numpy(), dtype)
    ref = Rotation.from_matrix(R.detach().double().numpy()).as_davenport(axes, "intrinsic")
    assert np.abs(out[:, 1].detach().double().numpy() - ref[:, 1]).max() < 1e-3
    out.sum().backward()
    assert torch.isfinite(R.grad).all()


def test_euler_angles_batched_axes():
    axes = torch.tensor(np.stack([AXIS_TRIPLES["xyz"], AXIS_TRIPLES["random_left"]]))
    angles = torch.tensor([[0.1, 0.2, 0.3], [-0.5, 0.6, 1.5]], dtype=torch.float64)
    R = torch.stack([_compose(axes[i].numpy(), angles[i]) for i in range(2)])
    torch.testing.assert_close(so3.euler_angles(R, axes), angles)


# --------------------------------------------------------------------------- gradients
def _unit_t(axis, dtype):
    return torch.tensor(_unit(axis), dtype=dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [0.0, 1e-8, math.pi - 1e-6, math.pi])
def test_gradients_finite_at_singular_points(dtype, angle):
    for axis in AXES:
        w = (_unit_t(axis, dtype) * angle).requires_grad_(True)
        R = so3.exp(w)
        (R * torch.arange(9, dtype=dtype).reshape(3, 3)).sum().backward()
        assert torch.isfinite(w.grad).all()

        Rl = torch.tensor(Rotation.from_rotvec(_unit(axis) * angle).as_matrix(), dtype=dtype)
        Rl.requires_grad_(True)
        (so3.log(Rl) * torch.tensor([1.0, -2.0, 3.0], dtype=dtype)).sum().backward()
        assert torch.isfinite(Rl.grad).all()

        w2 = (_unit_t(axis, dtype) * angle).requires_grad_(True)
        (so3.left_jacobian(w2).sum() + so3.left_jacobian_inverse(w2).sum()).backward()
        assert torch.isfinite(w2.grad).all()


def test_gradient_of_log_exp_is_identity_near_zero():
    w = torch.tensor([1e-9, -2e-9, 3e-9], dtype=torch.float64, requires_grad=True)
    J = torch.autograd.functional.jacobian(lambda v: so3.log(so3.exp(v)), w)
    torch.testing.assert_close(J, torch.eye(3, dtype=torch.float64))


def test_gradcheck_generic_points():
    g = torch.Generator().manual_seed(12)
    w = (0.8 * torch.randn(4, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(so3.exp, (w,))
    assert torch.autograd.gradcheck(so3.left_jacobian, (w,))
    assert torch.autograd.gradcheck(so3.left_jacobian_inverse, (w,))
    assert torch.autograd.gradcheck(so3.hat, (w,))
    # log is defined on the manifold: check it along rotations, R = exp(w)
    assert torch.autograd.gradcheck(lambda v: so3.log(so3.exp(v)), (w,))
    axes = torch.tensor(AXIS_TRIPLES["random_left"])
    assert torch.autograd.gradcheck(lambda v: so3.euler_angles(so3.exp(v), axes), (w,))


# --------------------------------------------------------------------------- properties
_coord = st.floats(-4.0, 4.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(_coord, _coord, _coord))
def test_property_exp_log_exp(w):
    w = torch.tensor(w, dtype=torch.float64)
    R = so3.exp(w)
    torch.testing.assert_close(so3.exp(so3.log(R)), R, atol=1e-10, rtol=0)
    ref = Rotation.from_rotvec(w.numpy()).as_matrix()
    np.testing.assert_allclose(R.numpy(), ref, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.tuples(_coord, _coord, _coord))
def test_property_log_inverts_exp_in_principal_range(w):
    w = np.asarray(w)
    n = np.linalg.norm(w)
    if n > math.pi - 1e-3:
        w = w / n * (n % (math.pi - 1e-3))
    out = so3.log(so3.exp(torch.tensor(w)))
    np.testing.assert_allclose(out.numpy(), w, atol=1e-9)


# --------------------------------------------------------------------------- component kernels
def _comps(t: torch.Tensor) -> tuple:
    return tuple(t.unbind(-1))


def _stack(c: tuple) -> torch.Tensor:
    return torch.stack(torch.broadcast_tensors(*c), -1)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", EDGE_ANGLES)
def test_rotate_about_axis_components_matches_scipy(dtype, angle):
    v = np.array([[0.3, -1.2, 0.8], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    for axis in AXES:
        u = _unit(axis)
        theta = torch.tensor(angle, dtype=dtype)
        out = so3.rotate_about_axis_components(torch.sin(theta), torch.cos(theta),
                                               _comps(torch.tensor(u, dtype=dtype)),
                                               _comps(torch.tensor(v, dtype=dtype)))
        _close(_stack(out), Rotation.from_rotvec(u * angle).apply(v), dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-3, 0.02, 1.0, 3.0, math.pi - 1e-6])
def test_left_jacobian_inverse_components(dtype, angle):
    """``V⁻¹(ω) t`` on components equals the matrix of Eq. (2.22–2.23) applied to t."""
    w = _unit((0.2, -0.7, 0.4)) * angle
    t = np.array([[0.5, -0.1, 2.0], [0.0, 0.0, 0.0], [-1.0, 3.0, 0.2]])
    ref = np.linalg.inv(_reference_left_jacobian(w)) @ t.T
    wt = torch.tensor(w, dtype=dtype)
    out = so3.left_jacobian_inverse_components(_comps(wt[None]), _comps(torch.tensor(t, dtype=dtype)))
    _close(_stack(out), ref.T, dtype)
    Vinv = so3.left_jacobian_inverse(wt)
    torch.testing.assert_close(_stack(out), (Vinv @ torch.tensor(t, dtype=dtype).T).T)


@pytest.mark.parametrize("dtype", DTYPES)
def test_left_jacobian_inverse_components_gradient_finite_at_zero(dtype):
    w = torch.zeros(3, dtype=dtype, requires_grad=True)
    t = torch.tensor([1.0, -2.0, 0.5], dtype=dtype)
    _stack(so3.left_jacobian_inverse_components(_comps(w), _comps(t))).sum().backward()
    assert torch.isfinite(w.grad).all()


def test_theta_coefficients_series_and_closed_form_agree():
    """A, B, C of Rodrigues and of the left Jacobian on both sides of the float64 series
    threshold (θ = 1e-3), against cancellation-free references. Just above the threshold the
    closed forms of B and C lose ~eps/θ² to cancellation (~1e-10), the series ~θ⁶ below it."""
    for th in (1e-4, 9.9e-4, 1.01e-3, 0.5, 3.0):
        A, B, C = so3.theta_coefficients(torch.tensor(th * th, dtype=torch.float64))
        c_ref = (1 / 6 - th**2 / 120 + th**4 / 5040) if th < 1e-2 else (th - math.sin(th)) / th**3
        assert abs(float(A) - math.sin(th) / th) < 1e-14
        assert abs(float(B) - 2 * math.sin(th / 2) ** 2 / th**2) < 1e-10
        assert abs(float(C) - c_ref) < 1e-10
