"""Property-based tests (hypothesis) of the Paden-Kahan solvers (thesis §5.4.2, Eq. 5.15–5.32).

Whenever a solver's validity mask says a solution exists, the returned angles must
recompose the input (checked with scipy's rotation vectors, not with the solver's own
rotation helpers); where a solution provably exists the mask must say so; and for
subproblem 2 the mask must agree with a closed-form existence test written here:
``ω1ᵀ exp(θ ω̂2) p = A + B cos θ + C sin θ`` must reach ``ω1ᵀq``. The ball joint is
also compared with scipy's intrinsic Euler / Davenport angles. float64, bounded and
derandomised examples.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from posenet_hybrid.tracking.ik import solve_ball_joint, subproblem1, subproblem2

F64 = torch.float64
PROPS = settings(max_examples=60, deadline=None, database=None, derandomize=True)
TOL = 1e-9  # the solvers' float64 default tolerance

coords = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
angles = st.one_of(st.floats(-math.pi, math.pi), st.floats(-1e-6, 1e-6),
                   st.floats(1e-9, 1e-4).map(lambda d: math.pi - d))


@st.composite
def vectors(draw, min_norm=1e-3):
    v = np.array([draw(coords) for _ in range(3)])
    assume(np.linalg.norm(v) > min_norm)
    return v


@st.composite
def unit_vectors(draw):
    v = draw(vectors())
    return v / np.linalg.norm(v)


@st.composite
def rotations(draw):
    q = np.array([draw(coords) for _ in range(4)])
    assume(np.linalg.norm(q) > 1e-3)
    return Rotation.from_quat(q)


def rot(theta: float, axis) -> np.ndarray:
    """exp(θ ω̂) by scipy (the reference, independent of the solver's Rodrigues code)."""
    return Rotation.from_rotvec(float(theta) * np.asarray(axis, dtype=np.float64)).as_matrix()


def t(a):
    return torch.as_tensor(np.asarray(a), dtype=F64)


def wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------- subproblem 1
@PROPS
@given(vectors(), unit_vectors(), angles)
def test_subproblem1_recomposes_rotated_points(p, w, theta):
    off_axis = np.linalg.norm(p - w * (w @ p))
    assume(off_axis > 1e-3)
    q = rot(theta, w) @ p
    est, valid = subproblem1(t(p), t(q), t(w))
    assert bool(valid)  # an exact solution exists and p is off the axis
    np.testing.assert_allclose(rot(float(est), w) @ p, q, atol=1e-12)
    assert abs(wrap(float(est) - theta)) < 1e-9 / off_axis + 1e-12


@PROPS
@given(vectors(), vectors(), unit_vectors())
def test_subproblem1_valid_means_exact(p, q, w):
    """Arbitrary (p, q): if the mask says solvable, the angle maps p onto q."""
    est, valid = subproblem1(t(p), t(q), t(w))
    scale = max(np.linalg.norm(p), np.linalg.norm(q))
    if bool(valid):
        # valid admits radius / height mismatches up to TOL·scale: the residual is of that order
        assert np.linalg.norm(rot(float(est), w) @ p - q) < 4 * TOL * scale + 1e-12
    else:  # independent check: heights along ω or radii about ω differ (or p on the axis)
        rp, rq = np.linalg.norm(p - w * (w @ p)), np.linalg.norm(q - w * (w @ q))
        assert abs(w @ p - w @ q) > 0.5 * TOL * scale or abs(rp - rq) > 0.5 * TOL * scale \
            or rp <= 2 * TOL * scale


# --------------------------------------------------------------------------- subproblem 2
def _sp2_exists(p, q, w1, w2) -> tuple[bool, float]:
    """Closed-form: does some θ2 give ω1ᵀ exp(θ2 ω̂2) p = ω1ᵀ q?  Returns (exists, margin)."""
    A = (w1 @ w2) * (w2 @ p)
    B = w1 @ p - A
    C = w1 @ np.cross(w2, p)
    amp = math.hypot(B, C)
    target = w1 @ q - A
    return abs(target) <= amp, amp - abs(target)


@st.composite
def axis_pairs(draw):
    w1, w2 = draw(unit_vectors()), draw(unit_vectors())
    assume(np.linalg.norm(np.cross(w1, w2)) > 0.2)  # well away from parallel axes
    return w1, w2


@PROPS
@given(vectors(min_norm=0.1), axis_pairs(), angles, angles)
def test_subproblem2_constructed_cases_are_valid_and_recompose(p, axes, th1, th2):
    w1, w2 = axes
    q = rot(th1, w1) @ rot(th2, w2) @ p
    sol, valid = subproblem2(t(p), t(q), t(w1), t(w2))
    assert bool(valid)
    for k in range(2):
        a1, a2 = sol[k].tolist()
        np.testing.assert_allclose(rot(a1, w1) @ rot(a2, w2) @ p, q, atol=1e-7)


@PROPS
@given(unit_vectors(), unit_vectors(), axis_pairs(), st.floats(0.1, 3.0))
def test_subproblem2_mask_matches_closed_form_existence(p, q, axes, r):
    """Random p, q of equal norm r: valid ⟺ the circles meet (away from tangency)."""
    w1, w2 = axes
    p, q = r * p, r * q
    exists, margin = _sp2_exists(p, q, w1, w2)
    sol, valid = subproblem2(t(p), t(q), t(w1), t(w2))
    if abs(margin) > 1e-6 * r:
        assert bool(valid) == exists
    if bool(valid) and margin > 1e-6 * r:
        for k in range(2):
            a1, a2 = sol[k].tolist()
            np.testing.assert_allclose(rot(a1, w1) @ rot(a2, w2) @ p, q, atol=1e-7 * r)


# --------------------------------------------------------------------------- ball joint
@st.composite
def orthonormal_axes(draw):
    """Rows a1, a2, a3: the columns of a random rotation, a3 possibly flipped (either handedness)."""
    M = draw(rotations()).as_matrix().T.copy()
    if draw(st.booleans()):
        M[2] *= -1
    return M


def compose(theta, axes) -> np.ndarray:
    return rot(theta[0], axes[0]) @ rot(theta[1], axes[1]) @ rot(theta[2], axes[2])


EPS = float(np.finfo(np.float64).eps)


def ball_tolerance(R: np.ndarray, axes: np.ndarray) -> float:
    """Recomposition accuracy of the ball joint: γ = √γ² is ill-conditioned where the circles of
    subproblem 2 touch, i.e. where ``q = R ω3`` approaches the axis ω1 (gimbal lock). With
    ``δ = ‖ω1 × q‖`` the rounding of γ² (a few eps) moves c by ~eps/δ, at most ~√eps:
    ``min(4√eps, 1e-12 + 8 eps/δ)`` (1e-11 away from gimbal lock)."""
    delta = float(np.linalg.norm(np.cross(axes[0], R @ axes[2])))
    return min(4 * math.sqrt(EPS), 1e-12 + 8 * EPS / max(delta, 1e-300))


@PROPS
@given(rotations(), orthonormal_axes())
def test_ball_joint_orthogonal_axes_always_solvable(R, axes):
    Rm = R.as_matrix()
    sol, valid = solve_ball_joint(t(Rm), t(axes))
    assert bool(valid)  # §5.4.2: orthogonal axes reach every rotation
    for k in range(2):
        np.testing.assert_allclose(compose(sol[k].numpy(), axes), Rm, rtol=0,
                                   atol=ball_tolerance(Rm, axes))


@PROPS
@given(rotations())
def test_ball_joint_matches_scipy_intrinsic_xyz(R):
    """Axes x, y, z: one of the two solutions is scipy's intrinsic 'XYZ' Euler triple."""
    Rm = R.as_matrix()
    with warnings.catch_warnings():  # scipy warns at gimbal lock; such cases are skipped below
        warnings.simplefilter("ignore", UserWarning)
        ref = R.as_euler("XYZ")
    assume(abs(abs(ref[1]) - math.pi / 2) > 1e-3)  # away from gimbal lock, where θ1, θ3 mix
    sol, _ = solve_ball_joint(t(Rm), t(np.eye(3)))
    err = min(np.abs(wrap(sol[k].numpy() - ref)).max() for k in range(2))
    assert err < 1e-9


@PROPS
@given(st.floats(-math.pi, math.pi), st.sampled_from([1.0, -1.0]), st.floats(-1e-7, 1e-7),
       st.floats(-math.pi, math.pi), orthonormal_axes())
def test_ball_joint_recomposes_at_gimbal_lock(th1, sign, eps, th3, axes):
    """At and near |θ2| = π/2 the circles of subproblem 2 touch (γ² = 0): γ = √γ² turns the
    rounding of γ² into up to ~√eps ≈ 1.5e-8 in the point c, which θ3 cannot compensate,
    so recomposition holds to :func:`ball_tolerance` there, not to 1e-11."""
    theta = np.array([th1, sign * math.pi / 2 + eps, th3])
    Rm = compose(theta, axes)
    sol, valid = solve_ball_joint(t(Rm), t(axes))
    assert bool(valid)
    for k in range(2):
        np.testing.assert_allclose(compose(sol[k].numpy(), axes), Rm, rtol=0,
                                   atol=ball_tolerance(Rm, axes))


@PROPS
@given(rotations(), unit_vectors(), unit_vectors(), unit_vectors())
def test_ball_joint_general_axes_valid_means_exact(R, a1, a2, a3):
    """Non-orthogonal axes: not every R is reachable; where valid, both solutions recompose R."""
    assume(np.linalg.norm(np.cross(a1, a2)) > 0.2 and np.linalg.norm(np.cross(a2, a3)) > 0.2)
    axes = np.stack([a1, a2, a3])
    Rm = R.as_matrix()
    sol, valid = solve_ball_joint(t(Rm), t(axes))
    exists, margin = _sp2_exists(a3, Rm @ a3, a1, a2)
    if abs(margin) > 1e-6:
        assert bool(valid) == exists
    if bool(valid) and margin > 1e-6:
        for k in range(2):
            np.testing.assert_allclose(compose(sol[k].numpy(), axes), Rm, atol=1e-7)
