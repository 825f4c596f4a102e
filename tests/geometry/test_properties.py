"""Property-based tests (hypothesis) of SO(3), SE(3), quaternions and rotation distances.

References are independent: scipy's ``Rotation`` (rotation vectors, quaternions in
(x, y, z, w) order, composition, magnitudes) and ``scipy.linalg.expm`` of the Lie
algebra matrix. Angles are drawn in three regimes: generic, near 0 (Taylor branches)
and near π (axis sign and log accuracy). float64 throughout; examples are bounded and
derandomised so the file runs in a few seconds and every run sees the same cases.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from posenet_hybrid.geometry import distances, quaternion, se3, so3

F64 = torch.float64
PROPS = settings(max_examples=50, deadline=None, database=None, derandomize=True)

unit_floats = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_vectors(draw):
    v = np.array([draw(unit_floats) for _ in range(3)])
    n = np.linalg.norm(v)
    assume(n > 1e-3)
    return v / n


#: generic angles, angles near 0 (series branches) and angles just below π
angles = st.one_of(st.floats(1e-3, math.pi - 1e-3),
                   st.floats(0.0, 1e-4),
                   st.floats(1e-10, 1e-3).map(lambda d: math.pi - d))


@st.composite
def rotation_vectors(draw):
    return draw(unit_vectors()) * draw(angles)


@st.composite
def quaternions(draw):
    """Unit (w, x, y, z) quaternions, either sign of w."""
    q = np.array([draw(unit_floats) for _ in range(4)])
    n = np.linalg.norm(q)
    assume(n > 1e-3)
    return q / n


def t(a):
    return torch.as_tensor(np.asarray(a), dtype=F64)


def scipy_rot(q_wxyz) -> Rotation:
    q = np.asarray(q_wxyz)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def rot_of_quat(q):
    return quaternion.to_matrix(t(q))


# --------------------------------------------------------------------------- SO(3)
@PROPS
@given(rotation_vectors())
def test_so3_exp_matches_scipy_and_expm(w):
    R = so3.exp(t(w)).numpy()
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-13)
    np.testing.assert_allclose(R, expm(so3.hat(t(w)).numpy()), atol=1e-12)


@PROPS
@given(rotation_vectors())
def test_so3_log_inverts_exp(w):
    """log(exp(w)) = w for |w| < π, accurate near 0 and just below π (no axis flip)."""
    back = so3.log(so3.exp(t(w))).numpy()
    np.testing.assert_allclose(back, w, atol=1e-9)
    np.testing.assert_allclose(back, Rotation.from_rotvec(w).as_rotvec(), atol=1e-9)


@PROPS
@given(quaternions())
def test_so3_exp_inverts_log_on_any_rotation(q):
    R = scipy_rot(q).as_matrix()
    w = so3.log(t(R))
    assert float(w.norm()) <= math.pi + 1e-12
    np.testing.assert_allclose(so3.exp(w).numpy(), R, atol=1e-12)
    assert abs(float(w.norm()) - scipy_rot(q).magnitude()) < 1e-9


@PROPS
@given(unit_vectors(), st.floats(-1e-9, 1e-9))
def test_so3_log_at_pi(axis, eps):
    """Exactly at (and a hair around) π the angle is π and exp(log R) recovers R."""
    R = Rotation.from_rotvec(axis * (math.pi + eps)).as_matrix()
    w = so3.log(t(R))
    assert abs(float(w.norm()) - math.pi) < 1e-8
    np.testing.assert_allclose(so3.exp(w).numpy(), R, atol=1e-12)


# --------------------------------------------------------------------------- SE(3)
@st.composite
def twists(draw):
    v = np.array([draw(st.floats(-5.0, 5.0)) for _ in range(3)])
    return np.concatenate([v, draw(rotation_vectors())])


@PROPS
@given(twists())
def test_se3_exp_matches_expm(xi):
    np.testing.assert_allclose(se3.exp(t(xi)).numpy(), expm(se3.hat(t(xi)).numpy()), atol=1e-11)


@PROPS
@given(twists())
def test_se3_log_inverts_exp(xi):
    np.testing.assert_allclose(se3.log(se3.exp(t(xi))).numpy(), xi, atol=1e-8)


@PROPS
@given(quaternions(), st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3))
def test_se3_exp_inverts_log_on_any_motion(q, tr):
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = scipy_rot(q).as_matrix(), tr
    np.testing.assert_allclose(se3.exp(se3.log(t(G))).numpy(), G, atol=1e-10)
    # the inverse composes to the identity
    np.testing.assert_allclose((se3.inverse(t(G)) @ t(G)).numpy(), np.eye(4), atol=1e-12)


# --------------------------------------------------------------------------- quaternions
@PROPS
@given(quaternions())
def test_quaternion_matrix_matches_scipy_and_double_cover(q):
    R = scipy_rot(q).as_matrix()
    np.testing.assert_allclose(rot_of_quat(q).numpy(), R, atol=1e-13)
    np.testing.assert_allclose(rot_of_quat(-q).numpy(), R, atol=1e-13)
    back = quaternion.from_matrix(t(R)).numpy()
    assert back[0] >= 0
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-12


@PROPS
@given(quaternions(), quaternions())
def test_quaternion_product_is_rotation_composition(q1, q2):
    prod = quaternion.multiply(t(q1), t(q2))
    ref = (scipy_rot(q1) * scipy_rot(q2)).as_matrix()
    np.testing.assert_allclose(quaternion.to_matrix(prod).numpy(), ref, atol=1e-13)
    # the sign of either factor only flips the sign of the product
    np.testing.assert_allclose(quaternion.multiply(t(-q1), t(q2)).numpy(), -prod.numpy(),
                               atol=1e-15)


@PROPS
@given(quaternions(), rotation_vectors())
def test_axis_angle_round_trip_against_scipy(q, w):
    np.testing.assert_allclose(quaternion.to_axis_angle(t(q)).numpy(), scipy_rot(q).as_rotvec(),
                               atol=1e-9)
    ref = Rotation.from_rotvec(w).as_quat()[[3, 0, 1, 2]]
    np.testing.assert_allclose(quaternion.from_axis_angle(t(w)).numpy(), ref, atol=1e-13)


# --------------------------------------------------------------------------- distances
@PROPS
@given(quaternions(), quaternions(), st.sampled_from([1.0, -1.0]), st.sampled_from([1.0, -1.0]))
def test_distances_are_sign_invariant_and_match_scipy(q1, q2, s1, s2):
    theta = (scipy_rot(q1).inv() * scipy_rot(q2)).magnitude()  # reference angle in [0, π]
    a, b = t(s1 * q1), t(s2 * q2)
    assert abs(float(distances.quaternion_angle(a, b)) - theta) < 1e-7
    assert abs(float(distances.quaternion_distance(a, b)) - 2 * math.sin(theta / 4)) < 1e-12
    R1, R2 = rot_of_quat(q1), rot_of_quat(q2)
    assert abs(float(distances.geodesic(R1, R2)) - theta) < 1e-7
    assert abs(float(distances.chordal(R1, R2)) - 2 * math.sqrt(2) * math.sin(theta / 2)) < 1e-12


@PROPS
@given(quaternions(), quaternions(), quaternions())
def test_distances_invariant_under_common_rotation(q1, q2, q):
    """d(Q R1, Q R2) = d(R1, R2) = d(R1 Q, R2 Q) for the geodesic, chordal and quaternion metrics."""
    R1, R2, Q = rot_of_quat(q1), rot_of_quat(q2), rot_of_quat(q)
    for f in (distances.geodesic, distances.chordal):
        d = float(f(R1, R2))
        assert abs(float(f(Q @ R1, Q @ R2)) - d) < 1e-7
        assert abs(float(f(R1 @ Q, R2 @ Q)) - d) < 1e-7
    a, b, c = t(q1), t(q2), t(q)
    d = float(distances.quaternion_distance(a, b))
    left = distances.quaternion_distance(quaternion.multiply(c, a), quaternion.multiply(c, b))
    right = distances.quaternion_distance(quaternion.multiply(a, c), quaternion.multiply(b, c))
    assert abs(float(left) - d) < 1e-12 and abs(float(right) - d) < 1e-12


@PROPS
@given(quaternions(), rotation_vectors())
def test_geodesic_recovers_angle_near_zero_and_pi(q, w):
    """R2 = R1 exp(w): the geodesic distance is |w| even for tiny angles and angles near π."""
    R1 = rot_of_quat(q)
    R2 = R1 @ so3.exp(t(w))
    theta = float(np.linalg.norm(w))
    assert abs(float(distances.geodesic(R1, R2)) - theta) < 1e-9 + 1e-9 * theta
