"""Pose estimation from unlabelled 2D joints (§6.4, Eq. 6.13–6.14), against brute force."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.database import MoCapDatabase
from posenet_hybrid.posebits.estimate import (
    DETECTOR_JOINTS,
    chamfer_energy,
    estimate_pose,
    rotate_yaw,
)

SKEL = thesis31()
CHAIN = KinematicChain(SKEL, dtype=torch.float64)
N_YAW = 32


def candidate_set(K, seed):
    """K normalised random poses (joint angles within the limits, tilted roots)."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = SKEL.limits(torch.float64)
    x = torch.zeros(K, SKEL.pose_dim, dtype=torch.float64)
    x[:, 6:] = lo[6:] + (hi[6:] - lo[6:]) * torch.rand(K, SKEL.n_dofs, generator=g,
                                                       dtype=torch.float64)
    x[:, 3:6] = 0.3 * torch.randn(K, 3, generator=g, dtype=torch.float64)
    poses = MoCapDatabase.from_motions([Motion(SKEL, x, fps=30.0)]).poses.double()
    return poses, CHAIN.joint_positions(poses)


def observe(P, yaw, height=300.0, center=(320.0, 240.0), noise=0.5, seed=0):
    """Independent orthographic view of joints P (J, 3) rotated by yaw about z: u = y, v = -z,
    scaled to the image height, centred, noisy, in shuffled order (unlabelled)."""
    rng = np.random.default_rng(seed)
    Q = Rotation.from_euler("z", yaw).apply(P)
    uv = np.stack([Q[:, 1], -Q[:, 2]], 1)
    uv = uv * height / (uv[:, 1].max() - uv[:, 1].min())
    uv = uv - 0.5 * (uv.max(0) + uv.min(0)) + np.array(center)
    uv = uv + noise * rng.standard_normal(uv.shape)
    return uv[rng.permutation(len(uv))]


def brute_force(m, P, w, n_yaw, beta=1.0):
    """Loop over candidates and yaws: the thesis' x* = argmax max_θ p(z|M(θ; x)) w (Eq. 6.13–6.14)."""
    h_img = m[:, 1].max() - m[:, 1].min()
    c_img = 0.5 * (m.max(0) + m.min(0))
    best = (-math.inf, None, None, None)
    for k in range(P.shape[0]):
        for y in range(n_yaw):
            th = 2 * math.pi * y / n_yaw
            Q = Rotation.from_euler("z", th).apply(P[k])
            uv = np.stack([Q[:, 1], -Q[:, 2]], 1)
            s = h_img / (P[k, :, 2].max() - P[k, :, 2].min())
            uv = uv * s
            uv = uv - 0.5 * (uv.max(0) + uv.min(0)) + c_img
            E = 0.0
            for i in range(m.shape[0]):
                E += min(((m[i] - uv[j]) ** 2).sum() for j in range(uv.shape[0]))
            score = -beta * E + (math.log(w[k]) if w[k] > 0 else -math.inf)
            if score > best[0]:
                best = (score, k, y, E)
    return best


def test_recovers_candidate_and_yaw_of_a_projected_candidate():
    poses, joints = candidate_set(12, seed=1)
    k_true, y_true = 7, 11
    yaw = 2 * math.pi * y_true / N_YAW
    m = observe(joints[k_true].numpy(), yaw)
    w = torch.full((1, 12), 1 / 12, dtype=torch.float64)
    est = estimate_pose(torch.from_numpy(m)[None], poses[None], w, n_yaw=N_YAW)
    assert int(est.candidate[0]) == k_true
    assert int(est.yaw_index[0]) == y_true
    assert float(est.yaw[0]) == pytest.approx(yaw, abs=1e-12)
    # the error is at the noise level: 2 σ² per point, plus the scale and centre taken from
    # the noisy extremes
    assert float(est.error[0]) < 3 * 30 * 2 * 0.25
    w_one = torch.zeros(1, 12, dtype=torch.float64)
    w_one[0, k_true] = 1.0
    other = estimate_pose(torch.from_numpy(m)[None], poses[None], w_one, n_yaw=N_YAW * 2)
    assert int(other.yaw_index[0]) == 2 * y_true  # a finer grid finds the same angle
    # the returned pose is the candidate turned by the yaw about the root
    got = CHAIN.joint_positions(est.pose)[0].numpy()
    want = Rotation.from_euler("z", yaw).apply(joints[k_true].numpy())
    assert np.allclose(got, want, atol=1e-9)
    assert est.projection.shape == (1, 30, 2)


def test_equals_a_brute_force_loop_over_candidates_and_yaws():
    poses, joints = candidate_set(6, seed=2)
    g = torch.Generator().manual_seed(3)
    B, n_yaw = 3, 8
    w = torch.rand(B, 6, generator=g, dtype=torch.float64)
    w[1, 2] = 0.0  # an excluded (padding) candidate
    w = w / w.sum(1, keepdim=True)
    # observations: a noisy view of some candidate, but with a coarse yaw grid and big noise
    obs = [observe(joints[k].numpy(), 0.37 + k, noise=4.0, seed=k) for k in (1, 2, 4)]
    m = torch.from_numpy(np.stack(obs))
    cand = poses[None].repeat(B, 1, 1)
    est = estimate_pose(m, cand, w, n_yaw=n_yaw, beta=0.01)
    for b in range(B):
        score, k, y, E = brute_force(m[b].numpy(), joints.numpy(), w[b].numpy(), n_yaw, beta=0.01)
        assert (int(est.candidate[b]), int(est.yaw_index[b])) == (k, y)
        assert float(est.error[b]) == pytest.approx(E, rel=1e-9)
        assert float(est.log_posterior[b]) == pytest.approx(score, rel=1e-9)
    # chunked evaluation and precomputed joints give the same answer
    est2 = estimate_pose(m, cand, w, n_yaw=n_yaw, beta=0.01, max_elements=1000,
                         candidate_joints=joints[None].repeat(B, 1, 1, 1))
    assert torch.equal(est2.candidate, est.candidate) and torch.equal(est2.yaw_index, est.yaw_index)
    assert torch.allclose(est2.error, est.error, rtol=1e-12)


def test_chamfer_energy_against_brute_force():
    g = torch.Generator().manual_seed(4)
    m = 100 * torch.randn(2, 7, 2, generator=g, dtype=torch.float64)
    P = 100 * torch.randn(2, 3, 4, 9, 2, generator=g, dtype=torch.float64)
    E = chamfer_energy(m, P)
    for b in range(2):
        for k in range(3):
            for y in range(4):
                ref = sum(min(float(((m[b, i] - P[b, k, y, j]) ** 2).sum()) for j in range(9))
                          for i in range(7))
                assert float(E[b, k, y]) == pytest.approx(ref, rel=1e-10)


def test_weights_break_ties_and_float32_agrees():
    poses, joints = candidate_set(4, seed=5)
    cand = torch.cat([poses, poses[2:3]])[None]  # candidate 4 duplicates candidate 2
    w = torch.tensor([[0.1, 0.1, 0.1, 0.1, 0.6]], dtype=torch.float64)
    m = torch.from_numpy(observe(joints[2].numpy(), 1.0, noise=0.3))[None]
    est = estimate_pose(m, cand, w)
    assert int(est.candidate[0]) == 4
    est32 = estimate_pose(m.float(), cand.float(), w.float())
    assert int(est32.candidate[0]) == 4 and int(est32.yaw_index[0]) == int(est.yaw_index[0])
    assert float(est32.error[0]) == pytest.approx(float(est.error[0]), rel=1e-3, abs=0.05)


def test_detector_joint_subset():
    poses, joints = candidate_set(10, seed=6)
    idx = [SKEL.joint_index(n) for n in DETECTOR_JOINTS]
    m = torch.from_numpy(observe(joints[3, idx].numpy(), 2.0, noise=0.5, seed=9))[None]
    w = torch.full((1, 10), 0.1, dtype=torch.float64)
    est = estimate_pose(m, poses[None], w, model_joints=DETECTOR_JOINTS)
    assert int(est.candidate[0]) == 3
    assert float(est.yaw[0]) == pytest.approx(2 * math.pi * round(2.0 / (2 * math.pi / 32)) / 32)
    assert est.projection.shape == (1, 15, 2)


def test_rotate_yaw_against_scipy():
    poses, joints = candidate_set(5, seed=7)
    th = torch.tensor([0.0, 0.5, -2.0, math.pi, 3.0], dtype=torch.float64)
    got = CHAIN.joint_positions(rotate_yaw(poses, th)).numpy()
    for k in range(5):
        assert np.allclose(got[k], Rotation.from_euler("z", float(th[k])).apply(joints[k].numpy()),
                           atol=1e-9)


def test_bad_input():
    poses, _ = candidate_set(3, seed=8)
    m = torch.zeros(1, 5, 2, dtype=torch.float64)
    m[0, :, 1] = torch.arange(5.0)
    w = torch.full((1, 3), 1 / 3, dtype=torch.float64)
    with pytest.raises(ShapeError):
        estimate_pose(m[..., :1], poses[None], w)
    with pytest.raises(ShapeError):
        estimate_pose(m, poses[None], w[:, :2])
    with pytest.raises(ShapeError):
        estimate_pose(m, poses[None], torch.zeros(1, 3, dtype=torch.float64))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("labelled", [False, True])
def test_compiled_fit_energies_equal_the_eager_path(dtype, labelled):
    """The compiled op (_ext/posebit_fit.cpp) against the eager projection + chamfer energy, with a
    yaw count that is no multiple of the kernel's 8 lanes and more model joints than detections."""
    from posenet_hybrid import _ext
    from posenet_hybrid.posebits.estimate import fit_energies, yaw_angles

    if _ext.load("posebit_fit") is None:
        pytest.skip(f"compiled op unavailable: {_ext.load_error('posebit_fit')}")
    g = torch.Generator().manual_seed(11)
    B, K, Jm, J2, Y = 5, 7, 15, 15 if labelled else 9, 13
    P3 = (0.5 * torch.randn(B, K, Jm, 3, generator=g, dtype=torch.float64)).to(dtype)
    m = (200 * torch.rand(B, J2, 2, generator=g, dtype=torch.float64) + 50).to(dtype)
    lo, hi = m.amin(1), m.amax(1)
    args = (P3, yaw_angles(Y, dtype), hi[:, 1] - lo[:, 1], 0.5 * (lo + hi), m)
    for y_down in (True, False):
        E, s = fit_energies(*args, y_down, labelled)
        with _ext.disabled():
            E0, s0 = fit_energies(*args, y_down, labelled)
        assert E.shape == (B, K, Y) and E.dtype == dtype
        tol = dict(rtol=1e-4, atol=1e-2) if dtype == torch.float32 else dict(rtol=1e-10, atol=1e-8)
        torch.testing.assert_close(E, E0, **tol)
        torch.testing.assert_close(s, s0, rtol=1e-6 if dtype == torch.float32 else 1e-14, atol=0)


def test_eager_path_equals_the_brute_force_loop_too():
    """The eager reference (compiled ops off) picks the brute force's candidate and yaw as well."""
    from posenet_hybrid import _ext

    poses, joints = candidate_set(5, seed=6)
    m = torch.from_numpy(observe(joints[3].numpy(), 1.1, noise=3.0, seed=2))[None]
    w = torch.full((1, 5), 0.2, dtype=torch.float64)
    with _ext.disabled():
        est = estimate_pose(m, poses[None], w, n_yaw=12, beta=0.01)
    score, k, y, E = brute_force(m[0].numpy(), joints.numpy(), w[0].numpy(), 12, beta=0.01)
    assert (int(est.candidate[0]), int(est.yaw_index[0])) == (k, y)
    assert float(est.error[0]) == pytest.approx(E, rel=1e-9)
