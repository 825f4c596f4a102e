"""Tests of posenet_hybrid.observations.correspondences (contour matching, Plücker residuals)."""

from __future__ import annotations

import contextlib
import copy
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import ndimage

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.render import render_silhouettes
from posenet_hybrid.data.rigs import indoor_rig
from posenet_hybrid.data.synth import make_sequence, read_mocap
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.observations.correspondences import (
    ContourMatcher,
    match_contour_points,
    occluding_contour_score,
    point_to_line_jacobian,
)


@pytest.fixture(scope="module")
def scene():
    """thesis31 body in a walking pose, rigidly posed and rendered in the indoor rig."""
    sk = thesis31()
    body, rig = BodyMesh(sk), indoor_rig(seed=2)
    x = procedural_motion("walking", seconds=1.0).poses[12:13].float()
    masks = render_silhouettes(body.posed_vertices(x, skinning=False)[0], body.faces, rig)
    return body, rig, x, masks


def _boundary_distance(uv: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Distance (px) of points ``uv (N, 2)`` to the boundary pixels of ``mask`` (bilinear EDT)."""
    boundary = mask & ~ndimage.binary_erosion(mask)
    dt = ndimage.distance_transform_edt(~boundary)
    return ndimage.map_coordinates(dt, [uv[:, 1], uv[:, 0]], order=1, mode="nearest")


def test_occluding_contour_score_matches_numpy():
    g = torch.Generator().manual_seed(0)
    p = torch.randn(2, 50, 3, generator=g, dtype=torch.float64)
    n = torch.nn.functional.normalize(torch.randn(2, 50, 3, generator=g, dtype=torch.float64), dim=-1)
    c = torch.randn(4, 3, generator=g, dtype=torch.float64) * 5
    s = occluding_contour_score(p, n, c).numpy()
    P, N, Cc = p.numpy(), n.numpy(), c.numpy()
    for b in range(2):
        for k in range(4):
            for i in range(50):
                v = P[b, i] - Cc[k]
                assert abs(s[b, k, i] - abs(N[b, i] @ v) / np.linalg.norm(v)) < 1e-12


def test_contour_projects_onto_rendered_boundary(scene):
    body, rig, x, masks = scene
    cm = ContourMatcher(body, rig, masks)
    _, valid, _, uv, _ = cm.contour(x)
    for c in range(len(rig)):
        d = _boundary_distance(uv[0, c][valid[0, c]].numpy(), masks[c].numpy())
        assert valid[0, c].sum() >= 50 and np.median(d) <= 1.5


def test_contour_on_mocap_sequence_boundary():
    root = os.environ.get("POSENET_MOCAP_DIR")
    if not root or not Path(root, "cmu_bvh", "walk").is_dir():
        pytest.skip("POSENET_MOCAP_DIR is unset or has no cmu_bvh/walk (real mocap not available)")
    m = read_mocap(sorted(Path(root, "cmu_bvh", "walk").glob("*.bvh"))[2])
    seq = make_sequence(Motion(m.skeleton, m.poses[100:200], m.fps, m.name), "indoor", seed=1,
                        frames=1)                                    # rendered with skinning
    cm = ContourMatcher(BodyMesh(seq.skeleton), seq.cameras, seq.silhouettes[0])
    _, valid, _, uv, _ = cm.contour(seq.ground_truth.poses[0:1].float())
    for c in range(seq.n_cameras):
        d = _boundary_distance(uv[0, c][valid[0, c]].numpy(), seq.silhouettes[0, c].numpy())
        assert np.median(d) <= 1.5


def test_residual_is_point_to_ray_distance(scene):
    body, rig, x, masks = scene
    cm = ContourMatcher(body, rig, masks)
    cc = cm(x + 0.02)
    ok = cc.weights > 0
    assert int(ok.sum()) > 200
    # distance of the posed sample to the ray through the matched pixel, from scratch
    p = KinematicChain(body.skeleton).transform_points(
        x + 0.02, cm.points[cc.sample[ok]], cm.bone_index[cc.sample[ok]])[0]
    C = rig.centers[cc.camera[ok[0]]]
    Kinv = torch.linalg.inv(rig.K[cc.camera[ok[0]]])
    d = (rig.R[cc.camera[ok[0]]].mT @ Kinv @ torch.cat(
        [cc.image_uv[ok], torch.ones(int(ok.sum()), 1)], 1)[..., None])[..., 0]
    d = d / d.norm(dim=-1, keepdim=True)
    v = p - C
    dist = (v - (v * d).sum(-1, keepdim=True) * d).norm(dim=-1)
    torch.testing.assert_close(cc.residuals[ok].norm(dim=-1), dist, atol=1e-5, rtol=1e-4)
    assert bool((cc.residuals[~ok] == 0).all()) and bool((cc.jacobian[~ok] == 0).all())


def test_jacobian_matches_autograd_and_finite_differences(scene):
    body, rig, x, masks = scene
    chain = KinematicChain(body.skeleton).double()
    cm = ContourMatcher(body, rig, masks).double()
    rig = cm.rig
    x = x.double() + 0.03 * torch.randn(2, x.shape[1], generator=torch.Generator().manual_seed(1),
                                        dtype=torch.float64)
    cc = cm(x)
    ok = cc.weights[0] > 0
    idx = cc.sample[0, ok]
    n_ray, m_ray = rig.pixel_rays(cc.image_uv[0, ok][None].expand(len(rig), -1, -1))
    n_ray = n_ray[cc.camera[ok], torch.arange(int(ok.sum()))]
    m_ray = m_ray[cc.camera[ok], torch.arange(int(ok.sum()))]

    def e(dx):
        p = chain.transform_points(chain.retract(x[0], dx)[None], cm.points[idx], cm.bone_index[idx])[0]
        return torch.linalg.cross(p, n_ray, dim=-1) - m_ray

    torch.testing.assert_close(e(torch.zeros(x.shape[1], dtype=torch.float64)), cc.residuals[0, ok])
    J_auto = torch.func.jacfwd(e)(torch.zeros(x.shape[1], dtype=torch.float64))
    torch.testing.assert_close(cc.jacobian[0, ok], J_auto, atol=1e-10, rtol=1e-9)
    for i in (0, 4, 6, 6 + 14, 6 + 24):
        h = torch.zeros(x.shape[1], dtype=torch.float64)
        h[i] = 1e-6
        fd = (e(h) - e(-h)) / 2e-6
        torch.testing.assert_close(cc.jacobian[0, ok, :, i], fd, atol=1e-7, rtol=1e-6)


def test_point_to_line_jacobian_is_minus_hat_n():
    g = torch.Generator().manual_seed(3)
    n = torch.randn(5, 3, generator=g, dtype=torch.float64)
    Jp = torch.randn(5, 3, 7, generator=g, dtype=torch.float64)
    # e(p) = p × n is linear in p: its Jacobian applied to J_p column by column
    ref = torch.stack([torch.linalg.cross(Jp[..., k], n, dim=-1) for k in range(7)], -1)
    torch.testing.assert_close(point_to_line_jacobian(n, Jp), ref)


def _brute_match(q, qn, valid, P, Pn, Pv, max_d, ang, k, mutual):
    B, C, K = valid.shape
    idx = np.zeros((B, C, K), int)
    hit = np.zeros((B, C, K), bool)
    for b in range(B):
        for c in range(C):
            real = np.nonzero(Pv[c])[0]
            for i in range(K):
                if not valid[b, c, i] or len(real) == 0:
                    continue
                d = np.linalg.norm(P[c, real] - q[b, c, i], axis=1)
                for j in real[np.argsort(d, kind="stable")[:k]]:
                    if (np.linalg.norm(P[c, j] - q[b, c, i]) <= max_d
                            and Pn[c, j] @ qn[b, c, i] >= math.cos(ang)):
                        if mutual:
                            dm = np.where(valid[b, c], np.linalg.norm(q[b, c] - P[c, j], axis=1),
                                          np.inf)
                            if np.argmin(dm) != i:
                                break
                        idx[b, c, i], hit[b, c, i] = j, True
                        break
    return idx, hit


@pytest.mark.parametrize("path", ["compiled", "eager"])
@pytest.mark.parametrize("mutual", [False, True])
def test_match_contour_points_equals_brute_force(mutual, path):
    """Both paths (the compiled op of _ext/contours.cpp serves mutual=False on the CPU) against a
    brute-force loop."""
    from posenet_hybrid import _ext

    if path == "compiled" and not mutual and _ext.load("contours") is None:
        pytest.skip(f"compiled op unavailable: {_ext.load_error('contours')}")
    g = torch.Generator().manual_seed(4)
    B, C, K, L = 3, 2, 40, 60
    q = torch.rand(B, C, K, 2, generator=g, dtype=torch.float64) * 100
    qn = torch.nn.functional.normalize(torch.randn(B, C, K, 2, generator=g, dtype=torch.float64), dim=-1)
    valid = torch.rand(B, C, K, generator=g) > 0.2
    P = torch.rand(C, L, 2, generator=g, dtype=torch.float64) * 100
    Pn = torch.nn.functional.normalize(torch.randn(C, L, 2, generator=g, dtype=torch.float64), dim=-1)
    Pv = torch.rand(C, L, generator=g) > 0.1
    ctx = _ext.disabled() if path == "eager" else contextlib.nullcontext()
    with ctx:
        idx, hit = match_contour_points(q, qn, valid, P, Pn, Pv, 12.0, math.radians(70), 4, mutual)
    ri, rh = _brute_match(q.numpy(), qn.numpy(), valid.numpy(), P.numpy(), Pn.numpy(), Pv.numpy(),
                          12.0, math.radians(70), 4, mutual)
    assert hit.sum() > 10
    np.testing.assert_array_equal(hit.numpy(), rh)
    np.testing.assert_array_equal(idx.numpy()[rh], ri[rh])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize(("max_d", "k"), [(0.5, 5), (5.0, 1), (20.0, 32), (1e3, 5)])
def test_compiled_match_equals_brute_force_with_ties(dtype, max_d, k, compiled_op):
    """The compiled matcher's grid search (only the cells around a model point) against the brute
    force rule on integer pixels, where many image points are equally far or coincide (the lower
    index wins), model points on and off the image points' box, radii below a pixel to above the
    image, k = 1 to 32."""
    compiled_op("contours")
    g = torch.Generator().manual_seed(int(max_d * 10) + k)
    for trial in range(6):
        B, C, K, L = 2, 3, 40, int(torch.randint(1, 300, (1,), generator=g))
        P = torch.randint(0, 60, (C, L, 2), generator=g).to(dtype)
        q = torch.rand(B, C, K, 2, generator=g, dtype=torch.float64) * 80 - 10
        q = (q.round() if trial % 2 else q).to(dtype)
        qn = torch.nn.functional.normalize(torch.randn(B, C, K, 2, generator=g), dim=-1).to(dtype)
        Pn = torch.nn.functional.normalize(torch.randn(C, L, 2, generator=g), dim=-1).to(dtype)
        valid, Pv = torch.rand(B, C, K, generator=g) > 0.1, torch.rand(C, L, generator=g) > 0.1
        idx, hit = match_contour_points(q, qn, valid, P, Pn, Pv, max_d, math.radians(60), k)
        ri, rh = _brute_match(*(t.double().numpy() if t.is_floating_point() else t.numpy()
                                for t in (q, qn, valid, P, Pn, Pv)), max_d, math.radians(60), k, False)
        np.testing.assert_array_equal(hit.numpy(), rh)
        np.testing.assert_array_equal(idx.numpy()[rh], ri[rh])


def test_gauss_newton_steps_converge(scene):
    body, rig, x_gt, masks = scene
    chain = KinematicChain(body.skeleton)
    cm = ContourMatcher(body, rig, masks)
    x = x_gt.clone()
    x[0, :3] += torch.tensor([0.03, -0.02, 0.01])
    x[0, 6 + 13] += 0.15                                              # left shoulder flexion
    err0 = float((chain.joint_positions(x) - chain.joint_positions(x_gt)).norm(dim=-1).mean())
    for _ in range(8):
        cc = cm(x)
        J = cc.jacobian[0][cc.weights[0] > 0].reshape(-1, x.shape[1]).double()
        r = cc.residuals[0][cc.weights[0] > 0].reshape(-1).double()
        H = J.T @ J
        step = torch.linalg.solve(H + 1e-3 * torch.diag(H.diagonal()) + 1e-9 * torch.eye(len(H)),
                                  -J.T @ r)
        x = chain.retract(x, step.float()[None])
    err = float((chain.joint_positions(x) - chain.joint_positions(x_gt)).norm(dim=-1).mean())
    assert err < 0.25 * err0 and err < 0.01


def test_batched_over_hypotheses(scene):
    body, rig, x, masks = scene
    cm = ContourMatcher(body, rig, masks, per_camera=120)
    xs = torch.cat([x, x + 0.01, x - 0.01])
    cc = cm(xs)
    M = len(rig) * 120
    assert cc.residuals.shape == (3, M, 3) and cc.jacobian.shape == (3, M, 3, x.shape[1])
    assert cc.weights.shape == (3, M) and cc.camera.shape == (M,)
    single = cm(xs[1:2])
    torch.testing.assert_close(cc.residuals[1:2], single.residuals)
    torch.testing.assert_close(cc.jacobian[1:2], single.jacobian)


def test_bad_input_raises(scene):
    body, rig, x, masks = scene
    with pytest.raises(ShapeError):
        ContourMatcher(body, rig, masks[:2])
    with pytest.raises(ShapeError):
        ContourMatcher("body", rig, masks)
    with pytest.raises(ShapeError):
        ContourMatcher(body, rig, masks, threshold=0)
    with pytest.raises(ShapeError):
        ContourMatcher(body, rig)(x)
    with pytest.raises(ShapeError):
        occluding_contour_score(torch.zeros(4, 3), torch.zeros(5, 3), torch.zeros(2, 3))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_match_equals_eager_on_a_real_frame(scene, dtype):
    """On the scene's silhouettes and hypotheses around the truth, the compiled matcher and the eager
    one agree slot by slot (float32 included), with few image points (k > L) too."""
    from posenet_hybrid import _ext

    if _ext.load("contours") is None:
        pytest.skip(f"compiled op unavailable: {_ext.load_error('contours')}")
    body, rig, x, masks = scene
    cm = ContourMatcher(body, rig, masks)
    xs = torch.cat([x, x + 0.02, x - 0.03])
    idx, valid, pc, uv, n2 = cm.contour(xs)
    args = (uv.to(dtype), n2.to(dtype), valid, cm.image_uv.to(dtype), cm.image_normals.to(dtype),
            cm.image_valid, 20.0, math.radians(60), 5)
    fast = match_contour_points(*args)
    with _ext.disabled():
        slow = match_contour_points(*args)
    assert fast[1].sum() > 50
    # image points sit on integer pixels: a model point can be almost equally far from two of them,
    # and the eager float32 cdist (matrix-product form) rounds by ~1e-3 px: there the two paths may
    # choose differently, the compiled one never the farther point (distances recomputed in float64)
    assert (fast[1] == slow[1]).float().mean() > 0.999
    same = fast[1] & slow[1]
    diff = same & (fast[0] != slow[0])
    b, c, kk = diff.nonzero(as_tuple=True)
    P = cm.image_uv.double()
    d_fast = (uv[b, c, kk].double() - P[c, fast[0][b, c, kk]]).norm(dim=-1)
    d_slow = (uv[b, c, kk].double() - P[c, slow[0][b, c, kk]]).norm(dim=-1)
    if len(b):
        assert bool((d_fast <= d_slow + 1e-6).all())
        assert float((d_slow - d_fast).max()) < (1e-2 if dtype == torch.float32 else 1e-9)
    assert diff.sum() <= 0.005 * same.sum()
    few = (args[0], args[1], valid, args[3][:, :3], args[4][:, :3], cm.image_valid[:, :3], 1e3,
           math.radians(179), 5)
    f2 = match_contour_points(*few)
    with _ext.disabled():
        s2 = match_contour_points(*few)
    assert torch.equal(f2[1], s2[1]) and torch.equal(f2[0][f2[1]], s2[0][s2[1]])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_contour_scores_equal_the_eager_posed_samples_and_scores(scene, dtype, compiled_op):
    """posed_contour_scores (_ext/contours.cpp) against ContourMatcher._rigid and
    occluding_contour_score, on three hypotheses; bit-equal on 1 and 2 threads."""
    ops = compiled_op("contours")
    body, rig, x, masks = scene
    chain = KinematicChain(body.skeleton, dtype)
    cm = ContourMatcher((chain, body.surface_samples(2000, 0)),
                        copy.deepcopy(rig).double() if dtype == torch.float64 else rig, masks)
    xs = torch.cat([x, x + 0.02, x - 0.03]).to(dtype)
    G = chain(xs)
    p_ref, n_ref = cm._rigid(xs)
    s_ref = occluding_contour_score(p_ref, n_ref, cm.rig.centers)
    old = torch.get_num_threads()
    try:
        outs = []
        for t in (1, 2):
            torch.set_num_threads(t)
            outs.append(ops.posed_contour_scores(G, cm.points, cm.normals, cm.bone_index,
                                                 cm.rig.centers))
    finally:
        torch.set_num_threads(old)
    assert all(torch.equal(a, b) for a, b in zip(*outs, strict=True))
    p, n, s = outs[0]
    tol = dict(atol=1e-5, rtol=1e-5) if dtype == torch.float32 else dict(atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(p, p_ref, **tol)
    torch.testing.assert_close(n, n_ref, **tol)
    torch.testing.assert_close(s, s_ref, **tol)
    with pytest.raises(RuntimeError, match="bone index"):
        ops.posed_contour_scores(G, cm.points, cm.normals, cm.bone_index + 100, cm.rig.centers)


def test_matcher_contour_equal_on_compiled_and_eager_paths(scene):
    """ContourMatcher.contour picks the same occluding-contour samples on both paths."""
    from posenet_hybrid import _ext

    body, rig, x, masks = scene
    cm = ContourMatcher(body, rig, masks)
    xs = torch.cat([x, x + 0.02])
    fast = cm.contour(xs)
    with _ext.disabled():
        slow = cm.contour(xs)
    assert torch.equal(fast[0], slow[0]) and torch.equal(fast[1], slow[1])
    for a, b in zip(fast[2:], slow[2:], strict=True):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)  # float32 scene
