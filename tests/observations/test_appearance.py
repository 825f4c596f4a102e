"""Tests of posenet_hybrid.observations.appearance (the batched appearance term E_app, Eq. 5.36)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.render import make_background, render_colour
from posenet_hybrid.data.rigs import outdoor_rig
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.observations.appearance import LOG_PB_FLAT, AppearanceCost


@pytest.fixture(scope="module")
def scene():
    """One outdoor-rig frame of the procedural walk: body, rig, pose, colour image, background,
    and 12 poses around the truth (a few cm / degrees: samples move across pixels)."""
    body, rig = BodyMesh(thesis31()), outdoor_rig(seed=2)
    x = procedural_motion("walking", seconds=0.5).poses[5].float()
    v = body.posed_vertices(x[None], skinning=True)[0]
    bg = make_background((320, 240), 1, len(rig))
    img = render_colour(v, body.faces, body.part_colors()[body.face_bone.numpy()], rig, bg)
    g = torch.Generator().manual_seed(0)
    xs = x[None] + 0.04 * torch.randn(12, x.shape[0], generator=g)
    return body, rig, x, img, bg, xs


def _cost(scene, dtype=torch.float64, **kw):
    body, rig, x, img, bg, _ = scene
    b, r = copy.deepcopy(body).to(dtype), copy.deepcopy(rig).to(dtype)
    kw.setdefault("n_samples", 300)
    return AppearanceCost(b, r, img, x.to(dtype), **kw)


@pytest.mark.parametrize("skinning", [True, False])
@pytest.mark.parametrize("with_bg", [False, True])
@pytest.mark.parametrize("chroma", [False, True])
def test_batched_equals_reference_and_per_particle(scene, skinning, with_bg, chroma):
    xs = scene[5].double()
    app = _cost(scene, skinning=skinning, background=scene[4] if with_bg else None,
                chromaticity=chroma)
    with torch.no_grad():
        batched, ref = app(xs), app.reference(xs)
        loop = torch.cat([app(xs[i]) for i in range(len(xs))])
    assert batched.shape == (len(xs),) and bool(((batched >= 0) & (batched <= 1)).all())
    torch.testing.assert_close(batched, ref, rtol=0, atol=1e-10)
    torch.testing.assert_close(batched, loop, rtol=0, atol=1e-12)
    assert float(batched.std()) > 1e-3          # the poses differ: a constant would pass too


def test_float32_batched_close_to_reference(scene):
    """float32: the atlas row coordinate (up to C·n_bones·(H+1) ≈ 2.4·10⁴ px) carries ~2·10⁻³
    px of rounding, so ρ agrees to ~10⁻⁴, not to float64's 10⁻¹⁰."""
    xs = scene[5]
    a32 = _cost(scene, torch.float32)
    with torch.no_grad():
        c32, ref = a32(xs), a32.reference(xs)
    assert c32.dtype == torch.float32
    torch.testing.assert_close(c32, ref, rtol=0, atol=2e-4)


def test_chunking_does_not_change_the_result(scene):
    xs = scene[5].double()
    app = _cost(scene)
    small = _cost(scene, chunk_points=4 * 300 * 5)          # 5 particles per chunk
    with torch.no_grad():
        torch.testing.assert_close(app(xs), small(xs), rtol=0, atol=1e-12)


def _brute_force(app: AppearanceCost, x: torch.Tensor) -> float:
    """The cost of one pose ``x (D,)`` sample by sample, camera by camera, in numpy: LBS from the
    4×4 bone transforms, ``K (R p + t)``, the facing test, ρ at the four pixels around the
    projection from the colour formula, bilinear weights."""
    body, rig = app.body, app.rig
    T = KinematicChain(body.skeleton, torch.float64)(x[None].double())[0].numpy()   # (nb, 4, 4)
    s = app.samples
    wts = (s.barycentric[..., None] * body.skin_weights[body.faces[s.face_index]]).sum(1).double()
    img = app.images.permute(0, 2, 3, 1).double().numpy()
    mu = app.part_colours.double().numpy()
    K, R, t = rig.K.double().numpy(), rig.R.double().numpy(), rig.t.double().numpy()
    H, W = rig.heights[0], rig.widths[0]
    total = 0.0
    for c in range(len(rig)):
        centre = -R[c].T @ t[c]
        acc, n_vis = 0.0, 0
        for i in range(len(s.bone_index)):
            M = np.einsum("b,bij->ij", wts[i].numpy(), T)
            p = M[:3, :3] @ s.points[i].double().numpy() + M[:3, 3]
            nrm = M[:3, :3] @ s.normals[i].double().numpy()
            pc = R[c] @ p + t[c]
            if pc[2] <= 0 or nrm @ (centre - p) <= 0:
                continue
            u, v = (K[c] @ (pc / pc[2]))[:2]
            if not (0 <= u < W and 0 <= v < H):
                continue
            n_vis += 1
            u, v = min(u, W - 1), min(v, H - 1)
            x0, y0 = int(np.floor(u)), int(np.floor(v))
            rho = 0.0
            for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
                col = img[c, min(y0 + dy, H - 1), min(x0 + dx, W - 1), :3]
                lf = -np.sum((col - mu[int(s.bone_index[i])]) ** 2) / (2 * app.sigma ** 2)
                w = (u - x0 if dx else 1 - (u - x0)) * (v - y0 if dy else 1 - (v - y0))
                rho += w / (1 + np.exp(lf - LOG_PB_FLAT))
            acc += rho
        total += acc / max(n_vis, 1)
    return total / len(rig)


def test_equals_brute_force(scene):
    app = _cost(scene, n_samples=120)
    xs = scene[5][:2].double()
    with torch.no_grad():
        got = app(xs)
    want = torch.tensor([_brute_force(app, x) for x in xs], dtype=torch.float64)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-9)


def test_truth_scores_below_perturbed_poses(scene):
    app = _cost(scene, torch.float32, n_samples=600)
    body, rig, x, img, bg, xs = scene
    far = x[None] + 0.15 * torch.randn(30, x.shape[0], generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        c0, c = app(x)[0], app(far)
    assert float(c0) < 0.35 and float((c > c0).float().mean()) >= 0.9


def test_gradients_finite_and_informative(scene):
    app = _cost(scene)
    xs = scene[5][:4].double().clone().requires_grad_(True)
    app(xs).sum().backward()
    g = xs.grad
    assert bool(torch.isfinite(g).all()) and float(g.abs().sum()) > 0
    # a finite-difference check of one root coordinate (bilinear reads: piecewise smooth)
    e = torch.zeros_like(xs[0])
    e[3] = 1e-6
    with torch.no_grad():
        fd = (app(xs[0] + e) - app(xs[0] - e)) / 2e-6
    torch.testing.assert_close(float(g[0, 3]), float(fd[0]), rtol=1e-3, atol=1e-5)


def test_chromaticity_is_invariant_to_a_global_gain(scene):
    img = torch.as_tensor(scene[3]).double() / 255
    app_c = _cost(scene, chromaticity=True)
    app_rgb = _cost(scene, chromaticity=False)
    xs = scene[5].double()
    with torch.no_grad():
        before_c, before_rgb = app_c(xs), app_rgb(xs)
        app_c.set_images(0.75 * img)
        app_rgb.set_images(0.75 * img)
        after_c, after_rgb = app_c(xs), app_rgb(xs)
    # pixels darker than the 1e-3 clamp of r+g+b are the only ones allowed to change
    torch.testing.assert_close(after_c, before_c, rtol=0, atol=1e-6)
    assert float((after_rgb - before_rgb).abs().max()) > 1e-2


def test_ratio_maps_in_unit_interval_and_background_matters(scene):
    app = _cost(scene, background=scene[4])
    rho = app.ratio_maps()
    C, nb = len(scene[1]), scene[0].skeleton.n_bones
    assert rho.shape == (C, nb, 240, 320) and bool(((rho >= 0) & (rho <= 1)).all())
    # on pure background pixels (image == background), the background model wins: ρ > 1/2
    same = (torch.as_tensor(scene[3]) == torch.as_tensor(scene[4])).all(-1)     # (C, H, W)
    assert float(rho.permute(0, 2, 3, 1)[same].mean()) > 0.5


def test_bad_input(scene):
    body, rig, x, img, bg, xs = scene
    with pytest.raises(ShapeError):
        AppearanceCost(body, rig, img[:, :100], x)
    app = _cost(scene, torch.float32, n_samples=50)
    with pytest.raises(ShapeError):
        app(torch.zeros(3, 5))
    with pytest.raises(ShapeError):
        app(torch.full_like(x, float("nan")))
    with pytest.raises(ShapeError):
        app.set_images(np.zeros((2, 240, 320, 3), np.uint8))
    with pytest.raises(ShapeError):
        AppearanceCost(body, rig, img, x, sigma=0)
