"""Tests of posenet_hybrid.geometry.distances against scipy's Rotation (Eq. 2.36–2.47)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry import distances as D
from posenet_hybrid.geometry import so3

TOL = {torch.float32: 2e-5, torch.float64: 1e-10}
DTYPES = [torch.float32, torch.float64]
SHAPES = [(), (5,), (2, 3)]
# relative angles between the two rotations
EDGE_ANGLES = [0.0, 1e-8, 1e-4, 0.02, 0.04, 1.0, 2.5, math.pi - 1e-6, math.pi]
AXES = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (-1, 2, 0.5)]


def _unit(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a / np.linalg.norm(a)


def _pair(shape, seed):
    n = int(np.prod(shape)) if shape else 1
    return Rotation.random(n, random_state=seed), Rotation.random(n, random_state=seed + 100)


def _mat(r: Rotation, shape, dtype):
    return torch.tensor(r.as_matrix().reshape(*shape, 3, 3), dtype=dtype)


def _quat(r: Rotation, shape, dtype):
    return torch.tensor(r.as_quat(scalar_first=True).reshape(*shape, 4), dtype=dtype)


def _scipy_angle(r1: Rotation, r2: Rotation, shape) -> np.ndarray:
    """Geodesic angle by scipy: magnitude of the relative rotation ``R1 R2ᵀ``."""
    return (r1 * r2.inv()).magnitude().reshape(shape)


def _close(a: torch.Tensor, b, dtype) -> None:
    b = torch.as_tensor(np.asarray(b), dtype=torch.float64)
    torch.testing.assert_close(a.double(), b, atol=TOL[dtype], rtol=TOL[dtype])


# --------------------------------------------------------------------------- random pairs
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_distances_match_scipy_angle_on_random_pairs(dtype, shape):
    r1, r2 = _pair(shape, 0)
    theta = _scipy_angle(r1, r2, shape)
    R1, R2 = _mat(r1, shape, dtype), _mat(r2, shape, dtype)
    q1, q2 = _quat(r1, shape, dtype), _quat(r2, shape, dtype)
    g = D.geodesic(R1, R2)
    assert g.shape == shape
    _close(g, theta, dtype)
    # Eq. (2.37) is the Frobenius norm, and Eq. (2.42) relates it to the angle
    frob = np.linalg.norm((r1.as_matrix() - r2.as_matrix()).reshape(-1, 9), axis=-1)
    _close(D.chordal(R1, R2), frob.reshape(shape), dtype)
    _close(D.chordal(R1, R2), 2 * math.sqrt(2) * np.sin(theta / 2), dtype)
    # Eq. (2.47): sign-invariant quaternion distance is 2 sin(θ/4), for either sign of q2
    _close(D.quaternion_distance(q1, q2), 2 * np.sin(theta / 4), dtype)
    _close(D.quaternion_distance(q1, -q2), 2 * np.sin(theta / 4), dtype)
    _close(D.quaternion_angle(q1, q2), theta, dtype)
    _close(D.quaternion_angle(q1, -q2), theta, dtype)


def test_quaternion_distance_without_sign_invariance_is_euclidean():
    r1, r2 = _pair((7,), 1)
    q1, q2 = _quat(r1, (7,), torch.float64), _quat(r2, (7,), torch.float64)
    ref = np.linalg.norm(q1.numpy() + q2.numpy(), axis=-1)
    _close(D.quaternion_distance(q1, -q2, sign_invariant=False), ref, torch.float64)


def test_distances_broadcast():
    r1, r2 = _pair((4,), 2)
    R1 = _mat(r1, (4,), torch.float64)
    R2 = _mat(r2[0], (), torch.float64)
    ref = (r1 * r2[0].inv()).magnitude()
    _close(D.geodesic(R1[:, None], R2), ref[:, None], torch.float64)
    q1, q2 = _quat(r1, (4,), torch.float64), _quat(r2[0], (), torch.float64)
    _close(D.quaternion_angle(q1, q2), ref, torch.float64)


def test_quaternion_angle_normalises_its_inputs():
    r1, r2 = _pair((5,), 3)
    q1, q2 = _quat(r1, (5,), torch.float64), _quat(r2, (5,), torch.float64)
    _close(D.quaternion_angle(3 * q1, 0.2 * q2), _scipy_angle(r1, r2, (5,)), torch.float64)


def test_degrees():
    x = torch.tensor([0.0, math.pi / 6, math.pi, -2.0], dtype=torch.float64)
    np.testing.assert_allclose(D.degrees(x).numpy(), np.degrees(x.numpy()), rtol=1e-15)


# --------------------------------------------------------------------------- edge angles
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", EDGE_ANGLES)
def test_distances_at_edge_angles(dtype, angle):
    base = Rotation.random(len(AXES), random_state=4)
    rel = Rotation.from_rotvec(np.stack([_unit(a) * angle for a in AXES]))
    r1, r2 = rel * base, base
    shape = (len(AXES),)
    theta = _scipy_angle(r1, r2, shape)
    np.testing.assert_allclose(theta, angle, atol=1e-12)
    R1, R2 = _mat(r1, shape, dtype), _mat(r2, shape, dtype)
    q1, q2 = _quat(r1, shape, dtype), _quat(r2, shape, dtype)
    _close(D.geodesic(R1, R2), theta, dtype)
    _close(D.chordal(R1, R2), 2 * math.sqrt(2) * np.sin(theta / 2), dtype)
    _close(D.quaternion_distance(q1, q2), 2 * np.sin(theta / 4), dtype)
    _close(D.quaternion_angle(q1, q2), theta, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_zero_distance_is_exactly_zero(dtype):
    r = Rotation.random(6, random_state=5)
    R, q = _mat(r, (6,), dtype), _quat(r, (6,), dtype)
    assert float(D.geodesic(R, R).abs().max()) < TOL[dtype]
    assert float(D.chordal(R, R).max()) == 0.0
    assert float(D.quaternion_distance(q, q).max()) == 0.0
    assert float(D.quaternion_distance(q, -q).max()) == 0.0
    assert float(D.quaternion_angle(q, q).max()) == 0.0


@pytest.mark.parametrize("fn,a,b", [(D.geodesic, (3, 3), (3, 4)), (D.chordal, (3,), (3, 3)),
                                    (D.quaternion_distance, (3,), (4,))])
def test_wrong_shape_raises_shape_error(fn, a, b):
    with pytest.raises(ShapeError):
        fn(torch.zeros(a), torch.zeros(b))


# --------------------------------------------------------------------------- gradients
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [0.0, 1e-8, math.pi - 1e-6, math.pi])
def test_gradients_finite_at_zero_and_pi(dtype, angle):
    base = Rotation.random(len(AXES), random_state=6)
    rel = Rotation.from_rotvec(np.stack([_unit(a) * angle for a in AXES]))
    shape = (len(AXES),)
    for fn, conv in [(D.geodesic, _mat), (D.chordal, _mat), (D.quaternion_distance, _quat),
                     (D.quaternion_angle, _quat)]:
        a = conv(rel * base, shape, dtype).requires_grad_(True)
        b = conv(base, shape, dtype).requires_grad_(True)
        fn(a, b).sum().backward()
        assert torch.isfinite(a.grad).all(), fn.__name__
        assert torch.isfinite(b.grad).all(), fn.__name__


def test_gradcheck_generic_points():
    r1, r2 = _pair((3,), 7)
    w1 = torch.tensor(r1.as_rotvec(), requires_grad=True)
    w2 = torch.tensor(r2.as_rotvec(), requires_grad=True)
    q1 = _quat(r1, (3,), torch.float64).requires_grad_(True)
    q2 = _quat(r2, (3,), torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: D.geodesic(so3.exp(a), so3.exp(b)), (w1, w2))
    assert torch.autograd.gradcheck(lambda a, b: D.chordal(so3.exp(a), so3.exp(b)), (w1, w2))
    assert torch.autograd.gradcheck(D.quaternion_distance, (q1, q2))
    assert torch.autograd.gradcheck(D.quaternion_angle, (q1, q2))


def test_geodesic_gradient_is_unit_along_the_relative_axis():
    """d θ / d (angle of R1 about the relative axis) = 1 for 0 < θ < π (autograd vs analytic)."""
    axis = _unit((0.3, -1.0, 0.4))
    base = Rotation.random(random_state=8)
    for angle in [0.3, 1.5, 3.0]:
        s = torch.tensor(angle, dtype=torch.float64, requires_grad=True)
        R1 = so3.exp(s * torch.tensor(axis)) @ torch.tensor(base.as_matrix())
        D.geodesic(R1, torch.tensor(base.as_matrix())).backward()
        np.testing.assert_allclose(float(s.grad), 1.0, atol=1e-10)


# --------------------------------------------------------------------------- properties
_c = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(_c, _c, _c), st.tuples(_c, _c, _c))
def test_property_relations_eq_2_42_and_2_47(a, b):
    r1, r2 = Rotation.from_rotvec(a), Rotation.from_rotvec(b)
    theta = (r1 * r2.inv()).magnitude()
    R1 = torch.tensor(r1.as_matrix())
    R2 = torch.tensor(r2.as_matrix())
    np.testing.assert_allclose(float(D.geodesic(R1, R2)), theta, atol=1e-9)
    np.testing.assert_allclose(float(D.chordal(R1, R2)), 2 * math.sqrt(2) * math.sin(theta / 2),
                               atol=1e-12)
    q1 = torch.tensor(r1.as_quat(scalar_first=True))
    q2 = torch.tensor(r2.as_quat(scalar_first=True))
    np.testing.assert_allclose(float(D.quaternion_distance(q1, q2)), 2 * math.sin(theta / 4),
                               atol=1e-12)
