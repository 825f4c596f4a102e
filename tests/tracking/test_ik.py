"""Paden-Kahan subproblems and the ball-joint solver (Eq. 5.15–5.32), checked against constructed
ground truth, scipy's Davenport angles, so3.euler_angles and brute-force grid searches."""

import math

import numpy as np
import pytest
import torch
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry import so3
from posenet_hybrid.tracking.ik import (
    axis_rotation,
    select,
    solve_ball_joint,
    subproblem1,
    subproblem2,
    wrap_to,
)

F64 = torch.float64


def gen(seed):
    return torch.Generator().manual_seed(seed)


def unit(v):
    return v / v.norm(dim=-1, keepdim=True)


def rand_unit(n, g):
    return unit(torch.randn(n, 3, generator=g, dtype=F64))


def angle_diff(a, b):
    """|a − b| modulo 2π, in [0, π]."""
    return (wrap_to(a - b, 0.0)).abs()


def compose(theta, axes):
    """exp(θ1 â1) exp(θ2 â2) exp(θ3 â3) for theta (..., 3), axes (3, 3)."""
    R = axis_rotation(theta[..., 0], axes[0])
    for k in (1, 2):
        R = R @ axis_rotation(theta[..., k], axes[k])
    return R


def ball_axes():
    """The distinct ball joints of thesis31 (spine, left/right hip, left/right shoulder): (5, 3, 3)."""
    sk = thesis31()
    out = []
    for j in ("spine", "left_hip", "right_hip", "left_shoulder", "right_shoulder"):
        idx = [i for i, d in enumerate(sk.dofs) if d.joint == sk.joint_index(j)]
        out.append(sk.axes(F64)[idx])
    return torch.stack(out)


# --------------------------------------------------------------------------- helpers
def test_axis_rotation_matches_so3_exp():
    g = gen(0)
    w, th = rand_unit(50, g), torch.randn(50, generator=g, dtype=F64) * 3
    torch.testing.assert_close(axis_rotation(th, w), so3.exp(th[:, None] * w))


def test_wrap_to_nearest():
    th = torch.tensor([3.0, -3.0, 10.0], dtype=F64)
    out = wrap_to(th, torch.tensor([-3.0, 3.0, 0.0], dtype=F64))
    torch.testing.assert_close(out, torch.tensor([3.0 - 2 * math.pi, 2 * math.pi - 3.0,
                                                  10.0 - 4 * math.pi], dtype=F64))


# --------------------------------------------------------------------------- subproblem 1
def test_subproblem1_recovers_constructed_angle():
    g = gen(1)
    n = 500
    w, p = rand_unit(n, g), torch.randn(n, 3, generator=g, dtype=F64)
    th = (torch.rand(n, generator=g, dtype=F64) * 2 - 1) * 3.1
    q = (axis_rotation(th, w) @ p[..., None])[..., 0]
    est, valid = subproblem1(p, q, w)
    assert valid.all()
    assert angle_diff(est, th).max() < 1e-10
    torch.testing.assert_close((axis_rotation(est, w) @ p[..., None])[..., 0], q)


def test_subproblem1_with_point_on_axis_and_unnormalised_axis():
    g = gen(2)
    w, c = rand_unit(100, g), torch.randn(100, 3, generator=g, dtype=F64)
    p = torch.randn(100, 3, generator=g, dtype=F64)
    th = torch.rand(100, generator=g, dtype=F64) * 6 - 3
    q = c + (axis_rotation(th, w) @ (p - c)[..., None])[..., 0]
    est, valid = subproblem1(p, q, 2.5 * w, point=c + 0.7 * w)   # any point on the axis
    assert valid.all()
    assert angle_diff(est, th).max() < 1e-10


def test_subproblem1_validity_flags():
    z = torch.tensor([0.0, 0.0, 1.0], dtype=F64)
    p = torch.tensor([[1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [0, 0, 2.0]], dtype=F64)
    q = torch.tensor([[0, 1.0, 0],           # solvable: +90°
                      [0, 2.0, 0],           # radii differ
                      [0, 1.0, 0.5],         # heights along the axis differ
                      [0, 0, 2.0]], dtype=F64)  # p on the axis: degenerate
    th, valid = subproblem1(p, q, z)
    assert valid.tolist() == [True, False, False, False]
    assert th[0].item() == pytest.approx(math.pi / 2, abs=1e-12)
    assert th[3].item() == 0.0


def test_subproblem1_gradients_finite_on_axis():
    z = torch.tensor([0.0, 0.0, 1.0], dtype=F64, requires_grad=True)
    p = torch.tensor([0.0, 0.0, 1.0], dtype=F64, requires_grad=True)
    q = torch.tensor([0.0, 0.0, 1.0], dtype=F64, requires_grad=True)
    th, valid = subproblem1(p, q, z)
    th.backward()
    assert not valid and th.item() == 0.0
    for t in (z, p, q):
        assert torch.isfinite(t.grad).all()


def test_subproblem1_gradient_matches_finite_differences():
    g = gen(3)
    w = rand_unit(1, g)[0]
    p = torch.randn(3, generator=g, dtype=F64)
    q = (axis_rotation(torch.tensor(0.8, dtype=F64), w) @ p)

    def f(q_):
        return subproblem1(p, q_, w)[0]

    q = q.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(f, (q,))


# --------------------------------------------------------------------------- subproblem 2
def _sp2_case(n, g, orthogonal=False):
    w1 = rand_unit(n, g)
    w2 = rand_unit(n, g)
    if orthogonal:
        w2 = unit(w2 - (w2 * w1).sum(-1, keepdim=True) * w1)
    p = torch.randn(n, 3, generator=g, dtype=F64)
    th = (torch.rand(n, 2, generator=g, dtype=F64) * 2 - 1) * 3.1
    q = (axis_rotation(th[:, 0], w1) @ axis_rotation(th[:, 1], w2) @ p[..., None])[..., 0]
    return w1, w2, p, q, th


@pytest.mark.parametrize("orthogonal", [False, True])
def test_subproblem2_both_solutions_recompose(orthogonal):
    w1, w2, p, q, th = _sp2_case(400, gen(4), orthogonal)
    sol, valid = subproblem2(p, q, w1, w2)
    assert sol.shape == (400, 2, 2) and valid.all()
    for k in range(2):
        qk = (axis_rotation(sol[:, k, 0], w1) @ axis_rotation(sol[:, k, 1], w2) @ p[..., None])[..., 0]
        assert (qk - q).norm(dim=-1).max() < 1e-9
    # the constructed angles are one of the two solutions
    err = torch.stack([angle_diff(sol[:, k], th).amax(-1) for k in range(2)], -1).amin(-1)
    assert err.max() < 1e-7


def test_subproblem2_with_point():
    w1, w2, p, q, th = _sp2_case(50, gen(5))
    c = torch.randn(50, 3, generator=gen(6), dtype=F64)
    sol, valid = subproblem2(p + c, q + c, w1, w2, point=c)
    assert valid.all()
    err = torch.stack([angle_diff(sol[:, k], th).amax(-1) for k in range(2)], -1).amin(-1)
    assert err.max() < 1e-7


def test_subproblem2_no_solution_constructed():
    # ω1 = z, ω2 = x, p on ω2: exp(θ1 ẑ) exp(θ2 x̂) x stays in the xy-plane, so q = z is out of reach
    z = torch.tensor([0.0, 0, 1], dtype=F64)
    x = torch.tensor([1.0, 0, 0], dtype=F64)
    sol, valid = subproblem2(x, z, z, x)
    assert not valid and torch.isfinite(sol).all()
    # mismatched norms and parallel axes are invalid too
    assert not subproblem2(x, 2 * z, z, x)[1]
    assert not subproblem2(x, z, z, -z)[1]


def np_rot(theta, axis):
    """Rodrigues in numpy (an independent implementation for the brute-force references)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * (K @ K)


def _brute_force_sp2_residual(p, q, w1, w2, n=121):
    """min over a 2-D grid + least-squares refinement of ‖exp(θ1ω̂1)exp(θ2ω̂2)p − q‖."""
    t = torch.linspace(-math.pi, math.pi, n, dtype=F64)
    v2 = axis_rotation(t, w2) @ p                                   # (n, 3)
    P = (axis_rotation(t, w1)[:, None] @ v2[None, :, :, None])[..., 0]  # (n, n, 3)
    r = (P - q).norm(dim=-1)
    i, j = divmod(int(r.argmin()), n)
    x0 = np.array([t[i].item(), t[j].item()])
    p, q, w1, w2 = (t.numpy() for t in (p, q, w1, w2))

    def fun(a):
        return np_rot(a[0], w1) @ np_rot(a[1], w2) @ p - q

    res = least_squares(fun, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=100)
    return float(np.linalg.norm(res.fun))


def test_subproblem2_validity_matches_brute_force():
    """Random (p, q) of equal norm: solvable iff a grid search finds a zero residual."""
    g = gen(7)
    n = 24
    w1, w2 = rand_unit(n, g), rand_unit(n, g)
    p = rand_unit(n, g)
    q = rand_unit(n, g)
    sol, valid = subproblem2(p, q, w1, w2)
    assert 0 < valid.sum() < n        # both cases occur
    for i in range(n):
        best = _brute_force_sp2_residual(p[i], q[i], w1[i], w2[i])
        if valid[i]:
            assert best < 1e-7
            for k in range(2):
                qk = axis_rotation(sol[i, k, 0], w1[i]) @ axis_rotation(sol[i, k, 1], w2[i]) @ p[i]
                assert (qk - q[i]).norm() < 1e-9
        else:
            assert best > 1e-4


def test_subproblem2_tangent_circles_and_gradients():
    """γ² = 0: c in span(ω1, ω2); both solutions coincide, gradients finite."""
    w1 = torch.tensor([0.0, 0, 1], dtype=F64)
    w2 = unit(torch.tensor([1.0, 0, 1], dtype=F64))
    c = unit(torch.tensor([2.0, 0, 0.5], dtype=F64))       # in the xz-plane = span(ω1, ω2)
    p = axis_rotation(torch.tensor(-0.7, dtype=F64), w2) @ c   # exp(0.7 ω̂2) p = c
    q = axis_rotation(torch.tensor(1.3, dtype=F64), w1) @ c    # exp(1.3 ω̂1) c = q
    p, q = p.requires_grad_(True), q.requires_grad_(True)
    a1, a2 = w1.clone().requires_grad_(True), w2.clone().requires_grad_(True)
    sol, valid = subproblem2(p, q, a1, a2)
    assert valid
    torch.testing.assert_close(sol[0], sol[1], atol=1e-6, rtol=0)
    assert angle_diff(sol[0, 0], torch.tensor(1.3, dtype=F64)) < 1e-6
    assert angle_diff(sol[0, 1], torch.tensor(0.7, dtype=F64)) < 1e-6
    sol.sum().backward()
    for t in (p, q, a1, a2):
        assert torch.isfinite(t.grad).all()


def test_subproblem2_gradients_finite_at_degenerate_inputs():
    z = torch.tensor([0.0, 0, 1], dtype=F64)
    x = torch.tensor([1.0, 0, 0], dtype=F64)
    cases = [(x, z, z, x),            # no solution (γ² < 0)
             (x, x, z, z),            # parallel axes
             (z, z, z, x),            # p on ω1 and on ... q on ω1
             (x, x, z, x),            # p on ω2 (θ2 free)
             (torch.zeros(3, dtype=F64), torch.zeros(3, dtype=F64), z, x)]
    for case in cases:
        args = [t.clone().requires_grad_(True) for t in case]
        sol, _ = subproblem2(*args)
        assert torch.isfinite(sol).all()
        sol.sum().backward()
        for t in args:
            assert torch.isfinite(t.grad).all()


def test_subproblem2_broadcasts():
    g = gen(8)
    w1, w2, p, q, _ = _sp2_case(6, g)
    sol, valid = subproblem2(p.reshape(2, 3, 3), q.reshape(2, 3, 3), w1[0], w2[0])
    assert sol.shape == (2, 3, 2, 2) and valid.shape == (2, 3)


# --------------------------------------------------------------------------- ball joint
def random_rotations(n, seed):
    return torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())


def test_ball_joint_both_solutions_recompose_all_thesis_joints():
    R = random_rotations(300, 0)
    for axes in ball_axes():
        sol, valid = solve_ball_joint(R, axes)
        assert sol.shape == (300, 2, 3) and valid.all()
        for k in range(2):
            assert (compose(sol[:, k], axes) - R).abs().max() < 1e-12
        # the two solutions are distinct rotations-of-angles but the same R
        assert (angle_diff(sol[:, 0], sol[:, 1]).amax(-1) > 0.1).all()


def test_ball_joint_matches_scipy_davenport_and_euler_angles():
    R = random_rotations(300, 1)
    Rn = Rotation.from_matrix(R.numpy())
    for axes in ball_axes():
        sol, _ = solve_ball_joint(R, axes)
        ref = torch.from_numpy(Rn.as_davenport(axes.numpy(), "intrinsic"))
        eul = so3.euler_angles(R, axes)
        for other in (ref, eul):
            err = torch.stack([angle_diff(sol[:, k], other).amax(-1) for k in range(2)], -1).amin(-1)
            assert err.max() < 1e-9


def test_ball_joint_proper_euler_axes_vs_scipy():
    """a1 = a3 (z-x-z), the general case of Eq. (5.15) (not only Tait-Bryan)."""
    axes = torch.tensor([[0.0, 0, 1], [1, 0, 0], [0, 0, 1]], dtype=F64)
    R = random_rotations(200, 2)
    sol, valid = solve_ball_joint(R, axes)
    assert valid.all()
    ref = torch.from_numpy(Rotation.from_matrix(R.numpy()).as_davenport(axes.numpy(), "intrinsic"))
    err = torch.stack([angle_diff(sol[:, k], ref).amax(-1) for k in range(2)], -1).amin(-1)
    assert err.max() < 1e-9
    for k in range(2):
        assert (compose(sol[:, k], axes) - R).abs().max() < 1e-12


def _grid_search_ball(R, axes, n=25):
    """Coarse 3-D grid over the angles, then least-squares refinement from the best few."""
    t = torch.linspace(-math.pi, math.pi, n, dtype=F64)
    G = torch.stack(torch.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    r = (compose(G, axes) - R).flatten(-2).norm(dim=-1)
    found = []
    Rn, ax = R.numpy(), axes.numpy()
    for i in torch.argsort(r)[:12].tolist():
        def fun(a):
            return (np_rot(a[0], ax[0]) @ np_rot(a[1], ax[1]) @ np_rot(a[2], ax[2]) - Rn).ravel()

        res = least_squares(fun, G[i].numpy(), xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=100)
        if np.linalg.norm(res.fun) < 1e-9:
            found.append(torch.tensor(res.x, dtype=F64))
    return found


def test_ball_joint_vs_brute_force_grid_search():
    axes = ball_axes()[3]                                    # left shoulder
    R = random_rotations(6, 3)
    for i in range(len(R)):
        sol, _ = solve_ball_joint(R[i], axes)
        found = _grid_search_ball(R[i], axes)
        assert found
        for f in found:                                      # every minimiser is one of ours
            assert min(angle_diff(sol[k], f).max().item() for k in range(2)) < 1e-6
        for k in range(2):                                   # and ours are both found
            assert min(angle_diff(sol[k], f).max().item() for f in found) < 1e-6


def test_ball_joint_gimbal_lock_recomposes_with_finite_gradients():
    axes = ball_axes()[1]
    th = torch.tensor([[0.4, math.pi / 2, -1.0], [-2.0, -math.pi / 2, 0.3]], dtype=F64)
    R = compose(th, axes).requires_grad_(True)
    sol, valid = solve_ball_joint(R, axes)
    assert valid.all()
    for k in range(2):
        assert (compose(sol[:, k], axes) - R).abs().max() < 1e-9
    sol.sum().backward()
    assert torch.isfinite(R.grad).all()


def test_ball_joint_identity_gradients_finite():
    R = torch.eye(3, dtype=F64).requires_grad_(True)
    sol, _ = solve_ball_joint(R, ball_axes()[0])
    assert angle_diff(sol[0], torch.zeros(3, dtype=F64)).max() < 1e-12 or \
        angle_diff(sol[1], torch.zeros(3, dtype=F64)).max() < 1e-12
    sol.sum().backward()
    assert torch.isfinite(R.grad).all()


def test_ball_joint_validity_for_non_orthogonal_axes():
    """a3 at φ from ω2 = x and ω1 = z: R a3 is reachable iff |(R a3)_z| ≤ sin φ."""
    phi = 0.3
    axes = torch.tensor([[0.0, 0, 1], [1, 0, 0], [math.cos(phi), 0, math.sin(phi)]], dtype=F64)
    R = random_rotations(400, 4)
    sol, valid = solve_ball_joint(R, axes)
    qz = (R @ axes[2])[:, 2]
    expected = qz.abs() <= math.sin(phi)
    far = (qz.abs() - math.sin(phi)).abs() > 1e-6
    assert (valid[far] == expected[far]).all()
    assert 0 < expected.sum() < 400
    ok = valid
    for k in range(2):
        assert (compose(sol[ok, k], axes) - R[ok]).abs().max() < 1e-10
    assert torch.isfinite(sol).all()


def test_ball_joint_float32():
    R = random_rotations(200, 5).float()
    axes = ball_axes()[2].float()
    sol, valid = solve_ball_joint(R, axes)
    assert sol.dtype == torch.float32 and valid.all()
    for k in range(2):
        assert (compose(sol[:, k], axes) - R).abs().max() < 1e-5


def test_ball_joint_shape_errors():
    with pytest.raises(ShapeError):
        solve_ball_joint(torch.eye(3)[:2], torch.eye(3))
    with pytest.raises(ShapeError):
        solve_ball_joint(torch.eye(3), torch.eye(3)[:2])


# --------------------------------------------------------------------------- select
def test_select_reference_and_limits_vs_enumeration():
    g = gen(9)
    axes = ball_axes()[3]
    sk = thesis31()
    idx = [i for i, d in enumerate(sk.dofs) if d.joint == sk.joint_index("left_shoulder")]
    lo = torch.tensor([sk.dofs[i].lower for i in idx], dtype=F64)
    hi = torch.tensor([sk.dofs[i].upper for i in idx], dtype=F64)
    th = lo + (hi - lo) * torch.rand(300, 3, generator=g, dtype=F64)   # inside the limits
    sol, _ = solve_ball_joint(compose(th, axes), axes)
    # with the true angles as reference the true angles come back (2π shifts included)
    torch.testing.assert_close(select(sol, th, lo, hi), th, atol=1e-9, rtol=0)
    torch.testing.assert_close(select(sol, th), th, atol=1e-9, rtol=0)
    # without reference: brute force over k ∈ {0, 1} and 2π shifts
    out, idx_sel = select(sol, None, lo, hi, return_index=True)
    for i in range(300):
        cands = []
        for k in range(2):
            shifts = [[a + 2 * math.pi * m for m in (-1, 0, 1)] for a in sol[i, k].tolist()]
            inside = [[s for s in sh if lo[j] - 1e-12 <= s <= hi[j] + 1e-12] for j, sh in enumerate(shifts)]
            if all(inside):
                cands.append((k, [c[0] for c in inside]))
        assert cands, "the true angles are inside the limits"
        ks = [k for k, _ in cands]
        assert idx_sel[i].item() in ks
        chosen = dict(cands)[idx_sel[i].item()]
        if len(ks) == 1:
            torch.testing.assert_close(out[i], torch.tensor(chosen, dtype=F64))
        else:   # both inside: the one nearer the rest pose
            norms = {k: sum(v * v for v in vals) for k, vals in cands}
            assert norms[idx_sel[i].item()] <= min(norms.values()) + 1e-12


def test_select_prefers_inside_limits_over_reference():
    sol = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], dtype=F64)
    lo, hi = torch.full((3,), 0.5, dtype=F64), torch.full((3,), 2.0, dtype=F64)
    torch.testing.assert_close(select(sol, torch.zeros(3, dtype=F64), lo, hi), sol[1])
    torch.testing.assert_close(select(sol, torch.zeros(3, dtype=F64)), sol[0])
    with pytest.raises(ShapeError):
        select(sol, None, lo, None)
    with pytest.raises(ShapeError):
        select(sol, torch.zeros(2, dtype=F64))
