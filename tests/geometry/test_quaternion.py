"""Tests of posenet_hybrid.geometry.quaternion (w, x, y, z) against scipy's Rotation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry import quaternion as Q

TOL = {torch.float32: 2e-5, torch.float64: 1e-10}
DTYPES = [torch.float32, torch.float64]
SHAPES = [(), (5,), (2, 3)]
EDGE_ANGLES = [0.0, 1e-8, 1e-4, 0.02, 0.04, 1.0, 2.5, math.pi - 1e-6, math.pi]
AXES = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 1, 1), (-1, 2, 0.5), (0.3, -0.2, -0.9)]


def _unit(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a / np.linalg.norm(a)


def _rotations(shape: tuple[int, ...], seed: int) -> Rotation:
    n = int(np.prod(shape)) if shape else 1
    return Rotation.random(n, random_state=seed)


def _quats(rot: Rotation, shape, dtype) -> torch.Tensor:
    """scipy rotations → (w, x, y, z) tensor of ``shape + (4,)``."""
    return torch.tensor(rot.as_quat(scalar_first=True).reshape(*shape, 4), dtype=dtype)


def _close(a: torch.Tensor, b, dtype) -> None:
    b = torch.as_tensor(np.asarray(b), dtype=torch.float64)
    torch.testing.assert_close(a.double(), b, atol=TOL[dtype], rtol=TOL[dtype])


def _close_up_to_sign(q: torch.Tensor, ref, dtype) -> None:
    """Quaternions equal as rotations: ``q == ref`` or ``q == −ref`` per element."""
    q = q.double().numpy()
    ref = np.asarray(ref)
    err = np.minimum(np.abs(q - ref).max(-1), np.abs(q + ref).max(-1))
    assert err.max() < TOL[dtype], f"max error {err.max()}"


# --------------------------------------------------------------------------- algebra
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_multiply_matches_scipy_composition(dtype, shape):
    r1, r2 = _rotations(shape, 0), _rotations(shape, 1)
    q = Q.multiply(_quats(r1, shape, dtype), _quats(r2, shape, dtype))
    assert q.shape == (*shape, 4)
    _close_up_to_sign(q, (r1 * r2).as_quat(scalar_first=True).reshape(*shape, 4), dtype)
    _close(Q.to_matrix(q), (r1 * r2).as_matrix().reshape(*shape, 3, 3), dtype)


def test_multiply_broadcasts():
    r1, r2 = _rotations((4,), 2), _rotations((), 3)
    q = Q.multiply(_quats(r1, (4,), torch.float64), _quats(r2, (), torch.float64))
    _close_up_to_sign(q, (r1 * r2).as_quat(scalar_first=True), torch.float64)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_conjugate_is_scipy_inverse(dtype, shape):
    r = _rotations(shape, 4)
    q = Q.conjugate(_quats(r, shape, dtype))
    _close_up_to_sign(q, r.inv().as_quat(scalar_first=True).reshape(*shape, 4), dtype)
    ident = Q.multiply(q, _quats(r, shape, dtype))
    _close_up_to_sign(ident, Q.identity(*shape, dtype=torch.float64).numpy(), dtype)


def test_identity_shape_and_value():
    q = Q.identity(2, 3, dtype=torch.float64)
    assert q.shape == (2, 3, 4)
    np.testing.assert_array_equal(q.numpy(), np.broadcast_to([1.0, 0, 0, 0], (2, 3, 4)))
    np.testing.assert_allclose(Q.to_matrix(q).numpy(), np.broadcast_to(np.eye(3), (2, 3, 3, 3)))


@pytest.mark.parametrize("dtype", DTYPES)
def test_normalize_scales_to_unit_and_zero_becomes_identity(dtype):
    g = torch.Generator().manual_seed(5)
    q = 3 * torch.randn(2, 6, 4, generator=g, dtype=dtype)
    q[1, 2] = 0
    n = Q.normalize(q)
    qn = q.double().numpy()
    norms = np.linalg.norm(qn, axis=-1, keepdims=True)
    expected = np.where(norms > 0, qn / np.where(norms > 0, norms, 1), [1.0, 0, 0, 0])
    _close(n, expected, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_rotate_matches_scipy_apply(dtype, shape):
    r = _rotations(shape, 6)
    p = np.random.default_rng(6).standard_normal((*shape, 3))
    out = Q.rotate(_quats(r, shape, dtype), torch.tensor(p, dtype=dtype))
    assert out.shape == (*shape, 3)
    _close(out, r.apply(p.reshape(-1, 3)).reshape(*shape, 3), dtype)


def test_rotate_broadcasts_one_quaternion_over_points():
    r = _rotations((), 7)
    p = np.random.default_rng(7).standard_normal((10, 3))
    out = Q.rotate(_quats(r, (), torch.float64), torch.tensor(p))
    _close(out, r.apply(p), torch.float64)


# --------------------------------------------------------------------------- conversions
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_to_matrix_matches_scipy_and_normalises(dtype, shape):
    r = _rotations(shape, 8)
    q = _quats(r, shape, dtype)
    ref = r.as_matrix().reshape(*shape, 3, 3)
    _close(Q.to_matrix(q), ref, dtype)
    _close(Q.to_matrix(2.5 * q), ref, dtype)
    _close(Q.to_matrix(-q), ref, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_from_matrix_matches_scipy(dtype, shape):
    r = _rotations(shape, 9)
    q = Q.from_matrix(torch.tensor(r.as_matrix().reshape(*shape, 3, 3), dtype=dtype))
    assert q.shape == (*shape, 4)
    assert bool((q[..., 0] >= 0).all())
    _close_up_to_sign(q, r.as_quat(scalar_first=True).reshape(*shape, 4), dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", EDGE_ANGLES)
@pytest.mark.parametrize("axis", AXES)
def test_conversions_at_edge_angles(dtype, angle, axis):
    w = _unit(axis) * angle
    r = Rotation.from_rotvec(w)
    ref_q = r.as_quat(scalar_first=True)
    q_aa = Q.from_axis_angle(torch.tensor(w, dtype=dtype))
    if angle < math.pi:  # w ≥ 0 for θ < π; at π (w = 0) both signs are valid
        _close(q_aa, ref_q if ref_q[0] >= 0 else -ref_q, dtype)
    _close_up_to_sign(q_aa, ref_q, dtype)
    q_m = Q.from_matrix(torch.tensor(r.as_matrix(), dtype=dtype))
    _close_up_to_sign(q_m, ref_q, dtype)
    assert float(q_m[0]) >= 0
    _close(Q.to_matrix(q_m), r.as_matrix(), dtype)
    w_back = Q.to_axis_angle(q_aa).double().numpy()
    if angle < math.pi - 1e-3:
        np.testing.assert_allclose(w_back, w, atol=TOL[dtype], rtol=0)
    else:  # at π, ±w are the same rotation
        err = min(np.abs(w_back - w).max(), np.abs(w_back + w).max())
        assert err < TOL[dtype]
    np.testing.assert_allclose(Rotation.from_rotvec(w_back).as_matrix(), r.as_matrix(),
                               atol=TOL[dtype], rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_axis_angle_round_trip_matches_scipy(dtype, shape):
    r = _rotations(shape, 10)
    rv = r.as_rotvec().reshape(*shape, 3)
    q = Q.from_axis_angle(torch.tensor(rv, dtype=dtype))
    _close_up_to_sign(q, r.as_quat(scalar_first=True).reshape(*shape, 4), dtype)
    _close(Q.to_axis_angle(q), rv, dtype)
    # a negative-w representative gives the same rotation vector
    _close(Q.to_axis_angle(-q), rv, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_to_axis_angle_keeps_axis_near_pi(dtype):
    g = torch.Generator().manual_seed(11)
    a = torch.randn(1000, 3, generator=g, dtype=torch.float64)
    w = a / a.norm(dim=-1, keepdim=True) * (math.pi - 1e-6)
    q = torch.tensor(Rotation.from_rotvec(w.numpy()).as_quat(scalar_first=True), dtype=dtype)
    _close(Q.to_axis_angle(q), w.numpy(), dtype)
    _close(Q.to_axis_angle(Q.from_matrix(Q.to_matrix(q))), w.numpy(), dtype)


# --------------------------------------------------------------------------- slerp
@pytest.mark.parametrize("dtype", DTYPES)
def test_slerp_matches_scipy(dtype):
    r = _rotations((12,), 12)
    q = _quats(r, (12,), dtype)
    times = np.linspace(0, 1, 7)
    for i in range(0, 12, 2):
        ref = Slerp([0, 1], r[i:i + 2])(times).as_quat(scalar_first=True)
        out = Q.slerp(q[i].expand(7, 4), q[i + 1].expand(7, 4),
                      torch.tensor(times, dtype=dtype))
        _close_up_to_sign(out, ref, dtype)


def test_slerp_end_points_shorter_arc_and_scalar_t():
    r = _rotations((2,), 13)
    q0, q1 = _quats(r, (2,), torch.float64)
    _close(Q.slerp(q0, q1, 0.0), q0.numpy(), torch.float64)
    _close_up_to_sign(Q.slerp(q0, q1, 1.0), q1.numpy(), torch.float64)
    # −q1 is the same rotation: slerp must take the same (shorter) path
    _close_up_to_sign(Q.slerp(q0, -q1, 0.3), Q.slerp(q0, q1, 0.3).numpy(), torch.float64)
    # the midpoint is at half the angle from both ends (angle via scipy)
    mid = Rotation.from_quat(Q.slerp(q0, q1, 0.5).numpy(), scalar_first=True)
    a0 = (mid * r[0].inv()).magnitude()
    a1 = (mid * r[1].inv()).magnitude()
    np.testing.assert_allclose(a0, a1, atol=1e-12)
    np.testing.assert_allclose(a0 + a1, (r[1] * r[0].inv()).magnitude(), atol=1e-12)


def test_slerp_of_equal_and_nearly_equal_quaternions():
    q = _quats(_rotations((), 14), (), torch.float64)
    _close(Q.slerp(q, q, 0.4), q.numpy(), torch.float64)
    dq = Q.from_axis_angle(torch.tensor([1e-9, 0, 0], dtype=torch.float64))
    q1 = Q.multiply(q, dq)
    ref = Q.multiply(q, Q.from_axis_angle(torch.tensor([0.4e-9, 0, 0], dtype=torch.float64)))
    _close(Q.slerp(q, q1, 0.4), ref.numpy(), torch.float64)


@pytest.mark.parametrize(
    "fn,args",
    [(Q.multiply, ((3,), (4,))), (Q.conjugate, ((3,),)), (Q.normalize, ((5,),)),
     (Q.rotate, ((4,), (4,))), (Q.to_matrix, ((3, 3),)), (Q.from_matrix, ((4,),)),
     (Q.from_axis_angle, ((4,),)), (Q.to_axis_angle, ((3,),))],
)
def test_wrong_shape_raises_shape_error(fn, args):
    with pytest.raises(ShapeError):
        fn(*[torch.ones(s) for s in args])


# --------------------------------------------------------------------------- gradients
def _rot_matrix(angle: float, axis, dtype) -> torch.Tensor:
    return torch.tensor(Rotation.from_rotvec(_unit(axis) * angle).as_matrix(), dtype=dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [0.0, 1e-8, math.pi - 1e-6, math.pi])
def test_gradients_finite_at_singular_points(dtype, angle):
    weights4 = torch.tensor([0.3, -1.0, 2.0, 0.5], dtype=dtype)
    weights3 = torch.tensor([1.0, -2.0, 3.0], dtype=dtype)
    for axis in AXES:
        R = _rot_matrix(angle, axis, dtype).requires_grad_(True)
        (Q.from_matrix(R) * weights4).sum().backward()
        assert torch.isfinite(R.grad).all()

        w = torch.tensor(_unit(axis) * angle, dtype=dtype, requires_grad=True)
        (Q.from_axis_angle(w) * weights4).sum().backward()
        assert torch.isfinite(w.grad).all()

        q = Q.from_axis_angle(torch.tensor(_unit(axis) * angle, dtype=dtype))
        q = q.detach().requires_grad_(True)
        (Q.to_axis_angle(q) * weights3).sum().backward()
        assert torch.isfinite(q.grad).all()

        q0 = q.detach().clone().requires_grad_(True)
        q1 = q.detach().clone().requires_grad_(True)
        (Q.slerp(q0, q1, 0.3) * weights4).sum().backward()  # equal end points
        assert torch.isfinite(q0.grad).all() and torch.isfinite(q1.grad).all()


@pytest.mark.parametrize("dtype", DTYPES)
def test_normalize_gradient_finite_at_zero(dtype):
    q = torch.zeros(3, 4, dtype=dtype, requires_grad=True)
    (Q.normalize(q) * torch.arange(4, dtype=dtype)).sum().backward()
    assert torch.isfinite(q.grad).all()
    q = torch.tensor([1e-30, 0, 0, 0], dtype=dtype, requires_grad=True)
    Q.normalize(q).sum().backward()
    assert torch.isfinite(q.grad).all()


def test_gradcheck_generic_points():
    g = torch.Generator().manual_seed(15)
    q0 = torch.randn(3, 4, generator=g, dtype=torch.float64).requires_grad_(True)
    q1 = torch.randn(3, 4, generator=g, dtype=torch.float64).requires_grad_(True)
    p = torch.randn(3, 3, generator=g, dtype=torch.float64).requires_grad_(True)
    w = torch.randn(3, 3, generator=g, dtype=torch.float64).requires_grad_(True)
    t = torch.rand(3, generator=g, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(Q.multiply, (q0, q1))
    assert torch.autograd.gradcheck(Q.normalize, (q0,))
    assert torch.autograd.gradcheck(Q.rotate, (Q.normalize(q0), p))
    assert torch.autograd.gradcheck(Q.to_matrix, (q0,))
    assert torch.autograd.gradcheck(Q.from_axis_angle, (w,))
    assert torch.autograd.gradcheck(Q.to_axis_angle, (q0,))
    assert torch.autograd.gradcheck(Q.slerp, (q0, q1, t))
    # from_matrix along the manifold of rotations
    assert torch.autograd.gradcheck(lambda v: Q.from_matrix(Q.to_matrix(Q.from_axis_angle(v))),
                                    (w,))


# --------------------------------------------------------------------------- properties
_c = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=80, deadline=None)
@given(st.tuples(_c, _c, _c, _c).filter(lambda v: sum(x * x for x in v) > 1e-4))
def test_property_matrix_round_trip(v):
    q = Q.normalize(torch.tensor(v, dtype=torch.float64))
    back = Q.from_matrix(Q.to_matrix(q))
    _close_up_to_sign(back, q.numpy(), torch.float64)
    ref = Rotation.from_quat(np.asarray(v), scalar_first=True).as_matrix()
    np.testing.assert_allclose(Q.to_matrix(q).numpy(), ref, atol=1e-12)


@settings(max_examples=80, deadline=None)
@given(st.tuples(_c, _c, _c, _c).filter(lambda v: sum(x * x for x in v) > 1e-4),
       st.tuples(_c, _c, _c))
def test_property_rotate_equals_matrix_product(v, p):
    q = torch.tensor(v, dtype=torch.float64)
    p = torch.tensor(p, dtype=torch.float64)
    out = Q.rotate(Q.normalize(q), p)
    np.testing.assert_allclose(out.numpy(), (Q.to_matrix(q) @ p).numpy(), atol=1e-12)


# --------------------------------------------------------------------------- component kernels
def _comps(t: torch.Tensor) -> tuple:
    return tuple(t.unbind(-1))


def _stack(c: tuple) -> torch.Tensor:
    return torch.stack(torch.broadcast_tensors(*c), -1)


@pytest.mark.parametrize("dtype", DTYPES)
def test_component_kernels_match_scipy(dtype):
    """multiply / conjugate / rotate / to_axis_angle on (w, x, y, z) component tuples."""
    shape = (7,)
    r1, r2 = _rotations(shape, 3), _rotations(shape, 4)
    q1, q2 = _quats(r1, shape, dtype), _quats(r2, shape, dtype)
    _close_up_to_sign(_stack(Q.multiply_components(_comps(q1), _comps(q2))),
                      (r1 * r2).as_quat(scalar_first=True), dtype)
    _close_up_to_sign(_stack(Q.conjugate_components(_comps(q1))), r1.inv().as_quat(scalar_first=True),
                      dtype)
    p = np.random.default_rng(0).normal(size=(7, 3))
    _close(_stack(Q.rotate_components(_comps(q1), _comps(torch.tensor(p, dtype=dtype)))),
           r1.apply(p), dtype)
    _close(_stack(Q.to_axis_angle_components(_comps(q1))), r1.as_rotvec(), dtype)
    _close(_stack(Q.to_axis_angle_components(_comps(-q1))), r1.as_rotvec(), dtype)  # q ~ −q


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", EDGE_ANGLES)
def test_about_axis_and_axis_angle_components_at_edge_angles(dtype, angle):
    for axis in AXES:
        u = _unit(axis)
        ref = Rotation.from_rotvec(u * angle)
        theta = torch.tensor(angle, dtype=dtype)
        q = _stack(Q.about_axis_components(theta, _comps(torch.tensor(u, dtype=dtype))))
        _close_up_to_sign(q, ref.as_quat(scalar_first=True), dtype)
        w = _stack(Q.to_axis_angle_components(_comps(q)))
        _close(Q.to_matrix(Q.from_axis_angle(w)), ref.as_matrix(), dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_component_kernels_equal_tensor_functions(dtype):
    q1, q2 = _quats(_rotations((5,), 8), (5,), dtype), _quats(_rotations((5,), 9), (5,), dtype)
    assert torch.equal(_stack(Q.multiply_components(_comps(q1), _comps(q2))), Q.multiply(q1, q2))
    p = torch.randn(5, 3, dtype=dtype, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(_stack(Q.rotate_components(_comps(q1), _comps(p))), Q.rotate(q1, p))
    torch.testing.assert_close(_stack(Q.to_axis_angle_components(_comps(q1))), Q.to_axis_angle(q1))
    s = 3.0 * q1
    torch.testing.assert_close(_stack(Q.normalize_components(_comps(s))), q1)
    zero = _stack(Q.normalize_components(_comps(torch.zeros(2, 4, dtype=dtype))))
    assert torch.equal(zero, torch.zeros(2, 4, dtype=dtype))  # no division by 0


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [0.0, 1e-8, math.pi - 1e-6, math.pi])
def test_component_kernel_gradients_finite_at_singular_points(dtype, angle):
    weights3 = torch.tensor([1.0, -2.0, 3.0], dtype=dtype)
    for axis in AXES:
        q = Q.from_axis_angle(torch.tensor(_unit(axis) * angle, dtype=dtype))
        q = q.detach().requires_grad_(True)
        (_stack(Q.to_axis_angle_components(_comps(q))) * weights3).sum().backward()
        assert torch.isfinite(q.grad).all()
        z = torch.zeros(4, dtype=dtype, requires_grad=True)
        (_stack(Q.normalize_components(_comps(z))) * torch.arange(1.0, 5.0, dtype=dtype)).sum().backward()
        assert torch.isfinite(z.grad).all()
