"""Tests of posenet_hybrid.geometry.se3 against scipy (Rotation, expm, logm) and Eq. (2.19)."""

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
from posenet_hybrid.geometry import se3

TOL = {torch.float32: 5e-5, torch.float64: 1e-10}
DTYPES = [torch.float32, torch.float64]
SHAPES = [(), (5,), (2, 3)]
EDGE_ANGLES = [0.0, 1e-8, 1e-4, 0.02, 0.04, 1.0, 2.5, math.pi - 1e-6]


def _unit(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a / np.linalg.norm(a)


def _np_hat3(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _np_hat6(xi):
    X = np.zeros((4, 4))
    X[:3, :3] = _np_hat3(xi[3:])
    X[:3, 3] = xi[:3]
    return X


def _random_twists(shape, seed, max_angle=math.pi - 1e-3) -> np.ndarray:
    """Twists ``(v, ω)`` with ``|ω| < max_angle`` and ``|v|`` of order 1 (metres)."""
    rng = np.random.default_rng(seed)
    n = int(np.prod(shape)) if shape else 1
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    w = axis * rng.uniform(0, max_angle, (n, 1))
    v = rng.standard_normal((n, 3))
    return np.concatenate([v, w], -1).reshape(*shape, 6)


def _reference_exp(xi: np.ndarray) -> np.ndarray:
    """Eq. (2.19) with unit ω: ``R = exp(θω̂)`` (scipy), ``t = (I − R)(ω × v) + ω ωᵀ v θ``.

    ``xi = θ (v, ω)``; for ``θ = 0`` the motion is a pure translation (Eq. 2.20). The closed
    form divides ``v`` by θ, so it loses ~``1e-16/θ`` absolute accuracy: use it for θ ≥ 1e-3
    and :func:`scipy.linalg.expm` below.
    """
    theta = np.linalg.norm(xi[3:])
    G = np.eye(4)
    if theta == 0:
        G[:3, 3] = xi[:3]
        return G
    w, v = xi[3:] / theta, xi[:3] / theta
    R = Rotation.from_rotvec(xi[3:]).as_matrix()
    G[:3, :3] = R
    G[:3, 3] = (np.eye(3) - R) @ np.cross(w, v) + np.outer(w, w) @ v * theta
    return G


def _close(a: torch.Tensor, b, dtype) -> None:
    b = torch.as_tensor(np.asarray(b), dtype=torch.float64)
    torch.testing.assert_close(a.double(), b, atol=TOL[dtype], rtol=TOL[dtype])


# --------------------------------------------------------------------------- hat / vee
@pytest.mark.parametrize("shape", SHAPES)
def test_hat_vee(shape):
    xi = _random_twists(shape, 0)
    X = se3.hat(torch.tensor(xi))
    assert X.shape == (*shape, 4, 4)
    ref = np.stack([_np_hat6(x) for x in xi.reshape(-1, 6)]).reshape(*shape, 4, 4)
    _close(X, ref, torch.float64)
    _close(se3.vee(X), xi, torch.float64)


# --------------------------------------------------------------------------- exp
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_exp_matches_eq_2_19_and_expm(dtype, shape):
    xi = _random_twists(shape, 1, max_angle=2 * math.pi)
    G = se3.exp(torch.tensor(xi, dtype=dtype))
    assert G.shape == (*shape, 4, 4) and G.dtype == dtype
    flat = xi.reshape(-1, 6)
    ref = np.stack([_reference_exp(x) for x in flat]).reshape(*shape, 4, 4)
    _close(G, ref, dtype)
    ref_expm = np.stack([scipy.linalg.expm(_np_hat6(x)) for x in flat]).reshape(*shape, 4, 4)
    _close(G, ref_expm, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", EDGE_ANGLES + [math.pi])
def test_exp_at_edge_angles(dtype, angle):
    for axis in [(1, 0, 0), (0, 0, 1), (1, -2, 0.5)]:
        xi = np.concatenate([[0.3, -1.2, 0.7], _unit(axis) * angle])
        G = se3.exp(torch.tensor(xi, dtype=dtype))
        if angle == 0 or angle >= 1e-3:
            _close(G, _reference_exp(xi), dtype)
        _close(G, scipy.linalg.expm(_np_hat6(xi)), dtype)


def test_exp_of_pure_translation_is_translation():
    xi = torch.tensor([[1.0, 2.0, -3.0, 0, 0, 0]], dtype=torch.float64)
    G = se3.exp(xi)
    np.testing.assert_allclose(G[0, :3, :3].numpy(), np.eye(3), atol=0)
    np.testing.assert_allclose(G[0, :3, 3].numpy(), [1.0, 2.0, -3.0], atol=0)


# --------------------------------------------------------------------------- log
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_log_exp_round_trip_and_logm(dtype, shape):
    xi = _random_twists(shape, 2)
    G = torch.tensor(np.stack([_reference_exp(x) for x in xi.reshape(-1, 6)]).reshape(
        *shape, 4, 4), dtype=dtype)
    out = se3.log(G)
    assert out.shape == (*shape, 6)
    _close(out, xi, dtype)
    ref = np.stack([se3.vee(torch.tensor(scipy.linalg.logm(g).real)).numpy()
                    for g in G.double().reshape(-1, 4, 4).numpy()]).reshape(*shape, 6)
    _close(out, ref, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", EDGE_ANGLES)
def test_log_at_edge_angles(dtype, angle):
    for axis in [(1, 0, 0), (0, 1, 0), (0.2, 0.9, -0.4)]:
        xi = np.concatenate([[-0.4, 0.25, 1.1], _unit(axis) * angle])
        G = torch.tensor(scipy.linalg.expm(_np_hat6(xi)), dtype=dtype)
        _close(se3.log(G), xi, dtype)
        _close(se3.exp(se3.log(G)), G.double().numpy(), dtype)


def test_log_of_identity_and_pure_translation():
    G = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    G[1, :3, 3] = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    np.testing.assert_allclose(se3.log(G).numpy(), [[0, 0, 0, 0, 0, 0], [0.5, -1.0, 2.0, 0, 0, 0]],
                               atol=1e-15)


# --------------------------------------------------------------------------- group operations
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_inverse_transform_from_rt(dtype, shape):
    xi = _random_twists(shape, 3, max_angle=2 * math.pi)
    Gn = np.stack([_reference_exp(x) for x in xi.reshape(-1, 6)]).reshape(*shape, 4, 4)
    G = torch.tensor(Gn, dtype=dtype)
    _close(se3.inverse(G), np.linalg.inv(Gn), dtype)
    p = np.random.default_rng(3).standard_normal((*shape, 3))
    ref = np.einsum("...ij,...j->...i", Gn[..., :3, :3], p) + Gn[..., :3, 3]
    _close(se3.transform(G, torch.tensor(p, dtype=dtype)), ref, dtype)
    _close(se3.from_rt(G[..., :3, :3], G[..., :3, 3]), Gn, dtype)


def test_transform_broadcasts_one_motion_over_points():
    Gn = _reference_exp(_random_twists((), 4))
    p = np.random.default_rng(4).standard_normal((7, 3))
    out = se3.transform(torch.tensor(Gn), torch.tensor(p))
    np.testing.assert_allclose(out.numpy(), p @ Gn[:3, :3].T + Gn[:3, 3], atol=1e-12)


def test_from_rt_broadcasts_rotation_and_translation():
    R = torch.tensor(Rotation.random(5, random_state=5).as_matrix())
    t = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    G = se3.from_rt(R, t)
    assert G.shape == (5, 4, 4)
    np.testing.assert_array_equal(G[:, :3, 3].numpy(), np.broadcast_to(t.numpy(), (5, 3)))
    np.testing.assert_array_equal(G[:, 3].numpy(), np.broadcast_to([0, 0, 0, 1.0], (5, 4)))


@pytest.mark.parametrize("dtype", DTYPES)
def test_adjoint_eq_2_25_and_2_27(dtype):
    xi_g = _random_twists((6,), 6, max_angle=2 * math.pi)
    xi = _random_twists((6,), 7)
    Gn = np.stack([_reference_exp(x) for x in xi_g])
    Ad = se3.adjoint(torch.tensor(Gn, dtype=dtype))
    assert Ad.shape == (6, 6, 6)
    xi_s = (Ad @ torch.tensor(xi, dtype=dtype)[..., None])[..., 0]
    # Eq. (2.25): hat(Ad_G ξ) = G hat(ξ) G⁻¹
    ref = np.stack([g @ _np_hat6(x) @ np.linalg.inv(g) for g, x in zip(Gn, xi, strict=True)])
    _close(se3.hat(xi_s), ref, dtype)
    # Eq. (2.27): exp(Ad_G ξ) = G exp(ξ) G⁻¹
    ref_exp = np.stack([g @ scipy.linalg.expm(_np_hat6(x)) @ np.linalg.inv(g)
                        for g, x in zip(Gn, xi, strict=True)])
    _close(se3.exp(xi_s), ref_exp, dtype)


def test_revolute_twist_rotates_about_axis_through_point():
    rng = np.random.default_rng(8)
    axis, q = _unit(rng.standard_normal(3)), rng.standard_normal(3)
    xi = se3.revolute_twist(torch.tensor(axis), torch.tensor(q))
    assert xi.shape == (6,)
    p = rng.standard_normal((10, 3))
    for theta in [0.0, 0.7, -2.0, math.pi]:
        G = se3.exp(theta * xi)
        out = se3.transform(G, torch.tensor(p))
        ref = Rotation.from_rotvec(theta * axis).apply(p - q) + q
        np.testing.assert_allclose(out.numpy(), ref, atol=1e-12)


@pytest.mark.parametrize("fn,shape", [(se3.hat, (3,)), (se3.vee, (3, 3)), (se3.exp, (3,)),
                                      (se3.log, (3, 3)), (se3.inverse, (3, 4)),
                                      (se3.adjoint, (3, 3))])
def test_wrong_shape_raises_shape_error(fn, shape):
    with pytest.raises(ShapeError):
        fn(torch.zeros(shape))


def test_transform_wrong_point_shape_raises():
    with pytest.raises(ShapeError):
        se3.transform(torch.eye(4), torch.zeros(4, 2))


# --------------------------------------------------------------------------- gradients
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [0.0, 1e-8, math.pi - 1e-6, math.pi])
def test_gradients_finite_at_singular_points(dtype, angle):
    weights = torch.arange(16, dtype=dtype).reshape(4, 4)
    for axis in [(1, 0, 0), (0, 1, 0), (1, 1, 1), (0.3, -0.2, -0.9)]:
        xi = torch.tensor(np.concatenate([[0.2, -0.5, 0.9], _unit(axis) * angle]), dtype=dtype)
        xi.requires_grad_(True)
        (se3.exp(xi) * weights).sum().backward()
        assert torch.isfinite(xi.grad).all()

        G = torch.tensor(scipy.linalg.expm(_np_hat6(xi.detach().double().numpy())), dtype=dtype)
        G.requires_grad_(True)
        (se3.log(G) * torch.arange(6, dtype=dtype)).sum().backward()
        assert torch.isfinite(G.grad).all()


def test_gradcheck_generic_points():
    xi = torch.tensor(_random_twists((3,), 9), requires_grad=True)
    p = torch.randn(3, 3, generator=torch.Generator().manual_seed(9), dtype=torch.float64,
                    requires_grad=True)
    assert torch.autograd.gradcheck(se3.exp, (xi,))
    assert torch.autograd.gradcheck(lambda x: se3.log(se3.exp(x)), (xi,))
    assert torch.autograd.gradcheck(lambda x: se3.inverse(se3.exp(x)), (xi,))
    assert torch.autograd.gradcheck(lambda x: se3.adjoint(se3.exp(x)), (xi,))
    assert torch.autograd.gradcheck(lambda x, y: se3.transform(se3.exp(x), y), (xi, p))


# --------------------------------------------------------------------------- properties
_c = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(_c, _c, _c, _c, _c, _c))
def test_property_log_inverts_exp(xi):
    xi = np.asarray(xi)
    n = np.linalg.norm(xi[3:])
    if n > math.pi - 1e-3:  # fold into the principal range |ω| < π
        xi[3:] *= (n % (math.pi - 1e-3)) / n
    G = se3.exp(torch.tensor(xi))
    np.testing.assert_allclose(G.numpy(), scipy.linalg.expm(_np_hat6(xi)), atol=1e-12)
    np.testing.assert_allclose(se3.log(G).numpy(), xi, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.tuples(_c, _c, _c, _c, _c, _c), st.tuples(_c, _c, _c, _c, _c, _c))
def test_property_exp_composition_is_matrix_product(a, b):
    A = se3.exp(torch.tensor(a, dtype=torch.float64))
    B = se3.exp(torch.tensor(b, dtype=torch.float64))
    AB = A @ B
    np.testing.assert_allclose(se3.inverse(AB).numpy(), np.linalg.inv(AB.numpy()), atol=1e-10)
    np.testing.assert_allclose((se3.inverse(B) @ se3.inverse(A)).numpy(),
                               np.linalg.inv(AB.numpy()), atol=1e-10)
