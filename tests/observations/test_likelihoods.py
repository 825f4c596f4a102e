"""Tests of posenet_hybrid.observations.likelihoods (rendering-free silhouette/appearance costs)."""

from __future__ import annotations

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
from posenet_hybrid.data.render import make_background, render_colour, render_silhouettes
from posenet_hybrid.data.rigs import indoor_rig
from posenet_hybrid.data.synth import make_sequence, read_mocap
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.observations.likelihoods import (
    AppearanceCost,
    SilhouetteCost,
    blocks_from_samples,
    make_sample_blocks,
    rigid_groups,
)


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def walk_seq():
    """Two frames of the procedural walk, indoor suite (exact silhouettes, LBS body)."""
    return make_sequence(procedural_motion("walking", seconds=1.0), "indoor", seed=3, frames=2)


@pytest.fixture(scope="module")
def mocap_seq():
    root = os.environ.get("POSENET_MOCAP_DIR")
    if not root or not Path(root, "cmu_bvh", "walk").is_dir():
        pytest.skip("POSENET_MOCAP_DIR is unset or has no cmu_bvh/walk (real mocap not available)")
    m = read_mocap(sorted(Path(root, "cmu_bvh", "walk").glob("*.bvh"))[1])
    m = Motion(m.skeleton, m.poses[200:320], m.fps, m.name)
    return make_sequence(m, "indoor", seed=5, frames=1)


def _perturbations(chain: KinematicChain, x: torch.Tensor, n: int, seed: int,
                   min_disp: float = 0.05) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` poses whose largest joint displacement from ``x (D,)`` is ≥ ``min_disp`` metres.

    Mixes root shifts/turns, one-DoF and four-DoF joint-angle changes; a
    perturbation that moves no joint far enough is scaled up until one does.
    """
    g = torch.Generator().manual_seed(seed)
    D, n_dof = x.shape[0], x.shape[0] - 6
    J0 = chain.joint_positions(x[None])[0]
    out, disp = [], []
    while len(out) < n:
        dx = torch.zeros(D, dtype=x.dtype)
        kind = int(torch.randint(3, (1,), generator=g))
        if kind == 0:
            dx[:6] = torch.randn(6, generator=g, dtype=x.dtype) * 0.03
        elif kind == 1:
            dx[6 + int(torch.randint(n_dof, (1,), generator=g))] = 0.3 * float(
                torch.randn(1, generator=g))
        else:
            idx = torch.randperm(n_dof, generator=g)[:4]
            dx[6 + idx] = torch.randn(4, generator=g, dtype=x.dtype) * 0.15
        for _ in range(6):
            d = float((chain.joint_positions((x + dx)[None])[0] - J0).norm(dim=-1).max())
            if d >= min_disp:
                break
            dx = dx * (min_disp / max(d, 1e-4)) * (1.05 + 0.3 * float(torch.rand(1, generator=g)))
        if d >= min_disp:
            out.append(x + dx)
            disp.append(d)
    return torch.stack(out), torch.tensor(disp)


def _check_gt_beats_perturbations(seq, frame: int = 0, n: int = 200):
    cost = SilhouetteCost.from_sequence(seq, frame)
    chain = KinematicChain(seq.skeleton)
    x = seq.ground_truth.poses[frame].float()
    xp, disp = _perturbations(chain, x, n, seed=frame + 11)
    assert bool((disp >= 0.05).all())
    with torch.no_grad():
        c_gt = cost(x[None])[0]
        c = cost(xp)
    frac = float((c > c_gt).float().mean())
    assert frac >= 0.95, f"GT beats only {frac:.1%} of the ≥5 cm perturbations"
    return cost


# --------------------------------------------------------------------------- blocks
def test_sample_blocks_cover_the_body():
    body = BodyMesh(thesis31())
    bl = make_sample_blocks(body, 500, 20, skinning=True, generator=1)
    S = bl.offsets.shape[0] * bl.offsets.shape[1]
    assert 0.9 * 500 <= S <= 1.1 * 500
    assert abs(float(bl.weights.sum()) - 1) < 1e-6
    torch.testing.assert_close(bl.blend.sum(1), torch.ones(bl.blend.shape[0]))
    # blend columns are rigid-group representatives only
    reps = set(rigid_groups(body.skeleton))
    assert set(torch.nonzero(bl.blend.sum(0)).squeeze(1).tolist()) <= reps
    # every sample lies on the rest surface: distance to the nearest vertex below one voxel
    d = torch.cdist(bl.points().double(), body.vertices.double()).min(1).values
    assert float(d.max()) < 0.02
    # blocks are compact (the torso's are the largest): radius below 20 cm
    assert float(bl.offsets[..., :3].norm(dim=-1).max()) < 0.2


def test_blocks_from_samples_keep_every_sample_once():
    body = BodyMesh(thesis31())
    smp = body.surface_samples(333, 2)
    bl = blocks_from_samples(smp.points, smp.bone_index, body.skeleton.n_bones, 16)
    real = bl.weights > 0
    assert int(real.sum()) == 333
    got = bl.points()[real].double()
    d = torch.cdist(got, smp.points.double()).min(1).values
    assert float(d.max()) < 1e-5
    torch.testing.assert_close(bl.weights[real], torch.full((333,), 1 / 333))


# --------------------------------------------------------------------------- the silhouette cost
def test_gt_beats_perturbations_procedural(walk_seq):
    _check_gt_beats_perturbations(walk_seq, 0)


def test_gt_beats_perturbations_mocap(mocap_seq):
    _check_gt_beats_perturbations(mocap_seq, 0)


def test_linearised_projection_is_close_to_exact(walk_seq):
    cost = SilhouetteCost.from_sequence(walk_seq, 1).double()
    x = walk_seq.ground_truth.poses[1:2].double() + 0.05 * torch.randn(
        4, walk_seq.skeleton.pose_dim, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    uv = cost.project(x)                                               # (B, C, S, 2)
    bl = cost.blocks
    G = cost.fk.bone_transforms_batch_last(x)                     # exact blended positions
    Gb = torch.einsum("jn,nklb->jklb", bl.blend, G)
    p0 = torch.cat([bl.points(), torch.ones(bl.points().shape[0], 1, dtype=torch.float64)], 1)
    blk = torch.arange(bl.offsets.shape[0]).repeat_interleave(bl.offsets.shape[1])
    p = torch.einsum("skl,sl->sk", Gb[blk].permute(3, 0, 1, 2).reshape(-1, 3, 4),
                     p0.repeat(x.shape[0], 1)).view(x.shape[0], -1, 3)
    exact = cost.rig.project(p)
    err = (uv - exact).norm(dim=-1)
    assert float(err.max()) < 0.5 and float(err.mean()) < 0.05


def test_model_to_image_term_equals_scipy_reference(walk_seq):
    cost = SilhouetteCost.from_sequence(walk_seq, 0)
    x = walk_seq.ground_truth.poses[0:1].float() + 0.04 * torch.randn(
        3, walk_seq.skeleton.pose_dim, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        m2i, _ = cost.terms(x)
        uv = cost.project(x).double().numpy()
    w = cost.blocks.weights.double().numpy()
    masks = walk_seq.silhouettes[0].numpy()
    H, W = masks.shape[1:]
    ref = np.zeros(m2i.shape)
    for c in range(masks.shape[0]):
        dt = ndimage.distance_transform_edt(~masks[c])
        for b in range(x.shape[0]):
            for s, (u, v) in enumerate(uv[b, c]):                       # one point at a time
                i, j = int(np.floor(v + 0.5)), int(np.floor(u + 0.5))
                d = dt[i, j] if 0 <= i < H and 0 <= j < W else cost.tau
                ref[b, c] += w[s] * min(d, cost.tau) / cost.tau
    # the map stores the distance next to the cell id: 2^-11 resolution; rounding ties are rare
    np.testing.assert_allclose(m2i.double().numpy(), ref, atol=3e-3, rtol=0)


def test_distance_maps_equal_scipy_over_the_whole_image(walk_seq):
    """The ROI distance maps (computed on each camera's window) are the whole image's EDT,
    also for silhouettes cut by the image border and for an empty camera."""
    masks = walk_seq.silhouettes[0].clone()
    C, H, W = masks.shape
    masks[0] = False
    masks[0, :30, :20] = True                                       # in the corner
    masks[1] = torch.roll(masks[1], shifts=(0, W // 2), dims=(0, 1))  # cut by the border
    masks[2] = False                                                # no foreground
    cost = SilhouetteCost.from_sequence(walk_seq, 0)
    cost.set_masks(masks)
    dist = cost.dist[:, 0].double().numpy()
    for c in range(C):
        x0, y0 = (int(v) for v in cost.roi[c])
        pad = H + W                                                 # the whole plane around it
        big = np.zeros((H + 2 * pad, W + 2 * pad), bool)
        big[pad:pad + H, pad:pad + W] = masks[c].numpy()
        ref = (np.minimum(ndimage.distance_transform_edt(~big), cost.tau) / cost.tau
               if big.any() else np.ones_like(big, dtype=float))
        ref = ref[pad + y0:pad + y0 + cost.roi_height, pad + x0:pad + x0 + cost.roi_width]
        np.testing.assert_allclose(dist[c], ref, atol=1e-6, rtol=0)


def test_image_to_model_term_equals_brute_force(walk_seq):
    cost = SilhouetteCost.from_sequence(walk_seq, 0, levels=3)
    x = walk_seq.ground_truth.poses[0:1].float() + 0.06 * torch.randn(
        2, walk_seq.skeleton.pose_dim, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        _, i2m = cost.terms(x)
        uv = cost.project(x).numpy()
    nblk, k = cost.blocks.offsets.shape[:2]
    splat = np.zeros((nblk, k), bool)
    splat[:, :cost.splat] = True
    splat = splat.reshape(-1)
    roi, s = cost.roi.numpy(), cost.cell
    Hr, Wr = cost.roi_height, cost.roi_width
    masks = walk_seq.silhouettes[0].numpy()
    for c in range(masks.shape[0]):
        ys, xs = np.nonzero(masks[c])
        oc = np.stack([(ys - roi[c, 1]) // s, (xs - roi[c, 0]) // s], 1)    # observed cells
        for b in range(x.shape[0]):
            q = uv[b, c][splat]
            # nearest pixel inside the ROI (points outside are clamped to its border)
            px = np.clip(np.floor(q - roi[c] + 0.5), 0, [Wr - 1, Hr - 1]).astype(int)
            mc = np.unique(np.stack([px[:, 1] // s, px[:, 0] // s], 1), axis=0)
            cheb = np.abs(oc[:, None] - mc[None]).max(-1).min(1)            # cells to the model
            covered = np.mean([(cheb <= lv).mean() for lv in range(cost.levels)])
            assert abs(float(i2m[b, c]) - (1 - covered)) < 1e-5


def test_gradients_finite_and_match_finite_differences(walk_seq):
    cost = SilhouetteCost.from_sequence(walk_seq, 0).double()
    D = walk_seq.skeleton.pose_dim
    x = walk_seq.ground_truth.poses[0:1].double().repeat(3, 1)
    x[1] += 0.05 * torch.randn(D, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    x[2, 3:6] = 0                                                       # zero root rotation
    x.requires_grad_(True)
    m2i, _ = cost.terms(x)
    g, = torch.autograd.grad(m2i.sum(), x)
    assert bool(torch.isfinite(g).all()) and float(g.abs().max()) > 0
    # central differences of the (piecewise bilinear) model → image term, with a step small
    # enough that no sample crosses a pixel border (float64)
    for i in (0, 2, 5, 6 + 13, 6 + 16):
        e = torch.zeros_like(x)
        e[:, i] = 1e-7
        with torch.enable_grad():
            hi = cost.terms((x + e).detach().requires_grad_(True))[0].sum(1)
            lo = cost.terms((x - e).detach().requires_grad_(True))[0].sum(1)
        torch.testing.assert_close(g[:, i], (hi - lo).detach() / 2e-7, atol=1e-6, rtol=1e-5)


def test_grad_and_fast_paths_agree(walk_seq):
    cost = SilhouetteCost.from_sequence(walk_seq, 0)
    x = walk_seq.ground_truth.poses[0:1].float() + 0.05 * torch.randn(
        5, walk_seq.skeleton.pose_dim, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        fast = cost(x)
    slow = cost(x.clone().requires_grad_(True)).detach()
    # nearest vs bilinear lookups differ by at most half a pixel per sample: 0.5/τ
    assert float((fast - slow).abs().max()) <= 0.5 * 0.5 / cost.tau + 1e-6


def test_cost_range_and_terms(walk_seq):
    cost = SilhouetteCost.from_sequence(walk_seq, 0)
    x = walk_seq.ground_truth.poses[0:1].float()
    far = x.clone()
    far[0, 2] += 4.0                                                    # 4 m up: nothing overlaps
    with torch.no_grad():
        m2i, i2m = cost.terms(torch.cat([x, far]))
        c = cost(torch.cat([x, far]))
    assert float(c[0]) < 0.05 and float(c[1]) > 0.9
    assert bool(((m2i >= 0) & (m2i <= 1) & (i2m >= 0) & (i2m <= 1)).all())
    torch.testing.assert_close(m2i[1], torch.ones(8), atol=2e-3, rtol=0)
    torch.testing.assert_close(i2m[1], torch.ones(8), atol=1e-6, rtol=0)


def test_set_masks_and_chunking(walk_seq):
    cost = SilhouetteCost.from_sequence(walk_seq, 0, chunk_samples=1 << 13)    # 2 per chunk
    x = torch.cat([walk_seq.ground_truth.poses[:2].float(), walk_seq.ground_truth.poses[:3].float()
                   + 0.03])                                            # 5: chunks of 2, 2, 1
    with torch.no_grad():
        small_chunks = cost(x)
        cost.chunk_samples = 1 << 22
        torch.testing.assert_close(cost(x), small_chunks)
        cost.set_masks(walk_seq.silhouettes[1])
        c1 = cost(x)
    assert float(c1[1]) < float(c1[0])          # frame 1's pose fits frame 1's masks better


def test_rigid_samples_input(walk_seq):
    body = BodyMesh(walk_seq.skeleton)
    smp = body.surface_samples(400, 3)
    cost = SilhouetteCost((KinematicChain(walk_seq.skeleton), smp), walk_seq.cameras,
                          walk_seq.silhouettes[0])
    x = walk_seq.ground_truth.poses[0:1].float()
    with torch.no_grad():
        c = cost(torch.cat([x, x + 0.1]))
    assert float(c[0]) < float(c[1])


def test_bad_input_raises(walk_seq):
    body = BodyMesh(walk_seq.skeleton)
    masks = walk_seq.silhouettes[0]
    with pytest.raises(ShapeError):
        SilhouetteCost(body, walk_seq.cameras, masks[:3])
    with pytest.raises(ShapeError):
        SilhouetteCost(body, walk_seq.cameras, torch.zeros_like(masks))
    with pytest.raises(ShapeError):
        SilhouetteCost(body, walk_seq.cameras, masks, weights=(0, 0))
    with pytest.raises(ShapeError):
        SilhouetteCost("body", walk_seq.cameras, masks)
    cost = SilhouetteCost(body, walk_seq.cameras, masks)
    with pytest.raises(ShapeError):
        cost(torch.zeros(2, 5))
    with pytest.raises(ShapeError):
        cost(torch.full((1, walk_seq.skeleton.pose_dim), float("nan")))


def test_empty_camera_is_ignored(walk_seq):
    masks = walk_seq.silhouettes[0].clone()
    masks[2] = False
    cost = SilhouetteCost.from_sequence(walk_seq, 0)
    cost.set_masks(masks)
    assert float(cost.cam_w[2]) == 0 and abs(float(cost.cam_w.sum()) - 1) < 1e-6
    with torch.no_grad():
        assert float(cost(walk_seq.ground_truth.poses[0:1].float())[0]) < 0.05


# --------------------------------------------------------------------------- appearance
def test_appearance_cost_prefers_ground_truth():
    sk = thesis31()
    body, rig = BodyMesh(sk), indoor_rig(seed=1)
    x = procedural_motion("walking", seconds=0.5).poses[5:6].float()
    v = body.posed_vertices(x, skinning=True)[0]
    bg = make_background((320, 240), 0, len(rig))
    img = render_colour(v, body.faces, body.part_colors()[body.face_bone.numpy()], rig, bg)
    app = AppearanceCost(body, rig, img, x[0], background=bg, n_samples=600)
    chain = KinematicChain(sk)
    xp, _ = _perturbations(chain, x[0], 60, seed=3)
    with torch.no_grad():
        c_gt, c = app(x)[0], app(xp)
    assert 0 <= float(c_gt) < 0.5 and float((c > c_gt).float().mean()) >= 0.9
    # the silhouette of the same frame agrees on the ranking of the clear cases
    masks = render_silhouettes(v, body.faces, rig)
    sil = SilhouetteCost(body, rig, masks)
    with torch.no_grad():
        s = sil(xp)
    worst = torch.argsort(s)[-10:]
    assert bool((c[worst] > c_gt).all())
