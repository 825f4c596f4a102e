"""Outdoor silhouette noise and illumination: the BENCHMARK.md ranges, checked with scipy.ndimage
(morphology, distance transforms, connected components) as the independent reference."""

import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.noise import (
    BROKEN_MODES,
    SilhouetteNoise,
    apply_illumination,
    break_mask,
    corrupt_mask,
    corrupt_silhouettes,
    illumination_gains,
    shadow_polygon,
)
from posenet_hybrid.data.render import render_silhouettes
from posenet_hybrid.data.rigs import outdoor_rig
from posenet_hybrid.errors import ShapeError


@pytest.fixture(scope="module")
def scene():
    """A few frames of real body silhouettes in the outdoor rig, and the rig."""
    mesh = BodyMesh(thesis31())
    rig = outdoor_rig(seed=4)
    gen = torch.Generator().manual_seed(0)
    x = torch.zeros(6, 31)
    x[:, 6:] = 0.3 * torch.rand(6, 25, generator=gen)
    sil = render_silhouettes(mesh.posed_vertices(x), mesh.faces, rig)
    return sil.numpy(), rig


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def cv2_disk(r):
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)).astype(bool)


# --------------------------------------------------------------------------- one mask
def test_morphology_is_erosion_or_dilation_of_1_to_3_px(scene):
    masks, _ = scene
    only = SilhouetteNoise(hole_fraction=0.0, clutter_count=(0, 0), shadow=False)
    radii = set()
    for k in range(24):
        m = masks[k % 6, k % 4]
        out, info = corrupt_mask(m, np.random.default_rng(k), only)
        r = info["morph"]
        assert 1 <= abs(r) <= 3
        radii.add(r)
        op = ndimage.binary_dilation if r > 0 else ndimage.binary_erosion
        ref = op(m, structure=cv2_disk(abs(r)), border_value=0)
        assert np.array_equal(out, ref)
    assert any(r > 0 for r in radii) and any(r < 0 for r in radii)


def test_holes_cover_about_5_percent(scene):
    masks, _ = scene
    holes = SilhouetteNoise(morph_px=(0, 0), clutter_count=(0, 0), shadow=False)
    for k in range(12):
        m = masks[k % 6, k % 4]
        assert m.sum() > 500
        out, info = corrupt_mask(m, np.random.default_rng(k), holes)
        assert not (out & ~m).any()  # holes only remove
        frac = 1 - out.sum() / m.sum()
        assert frac == pytest.approx(info["hole_fraction"])
        assert 0.04 <= frac <= 0.06


def test_clutter_blobs_sizes_counts_and_nearness(scene):
    masks, _ = scene
    clutter = SilhouetteNoise(morph_px=(0, 0), hole_fraction=0.0, shadow=False)
    counts = []
    for k in range(16):
        m = masks[k % 6, k % 4]
        out, info = corrupt_mask(m, np.random.default_rng(100 + k), clutter)
        n = len(info["clutter_areas"])
        counts.append(n)
        assert 2 <= n <= 5
        assert all(100 <= a <= 800 for a in info["clutter_areas"])
        assert all(0 <= g <= 8 for g in info["clutter_gaps"])
        added = out & ~m
        assert m.sum() + added.sum() == out.sum() and not (m & ~out).any()
        assert 0 < added.sum() <= sum(info["clutter_areas"])
        # every added piece (8-connected component) is touching or within 8 px of the body
        dist = ndimage.distance_transform_edt(~m)
        lab, nlab = ndimage.label(added, structure=np.ones((3, 3)))
        assert nlab >= 1
        # blobs apart from the body are whole blobs: at most n of them
        lab_all, n_all = ndimage.label(out, structure=np.ones((3, 3)))
        assert len(set(np.unique(lab_all[added])) - set(np.unique(lab_all[m]))) <= n
        for i in range(1, nlab + 1):
            assert dist[lab == i].min() <= 8 + 1e-9
    assert len(set(counts)) > 1


def test_shadow_fills_the_ground_polygon(scene):
    masks, rig = scene
    sh = shadow_polygon(np.zeros((1, 3)), rig, sun_azimuth=0.4)
    assert sh.shape == (1, 4, 24, 2) and np.isfinite(sh).all()
    from matplotlib.path import Path as MplPath

    shadow_only = SilhouetteNoise(morph_px=(0, 0), hole_fraction=0.0, clutter_count=(0, 0))
    for c in range(4):
        m = masks[0, c]
        out, info = corrupt_mask(m, np.random.default_rng(c), shadow_only, shadow=sh[0, c])
        added = out & ~m
        assert info["shadow_area"] == added.sum() > 5
        H, W = m.shape
        yy, xx = np.mgrid[:H, :W]
        inside = MplPath(sh[0, c]).contains_points(np.stack([xx.ravel(), yy.ravel()], 1))
        inside = inside.reshape(H, W)
        # the filled polygon agrees with matplotlib's point-in-polygon test except on its rim
        rim = ndimage.binary_dilation(inside) & ~ndimage.binary_erosion(inside)
        assert not (added & ~inside & ~rim).any()
        assert not (inside & ~rim & ~out).any()
        # at the feet: the shadow touches the lowest body rows
        low = np.nonzero(m.any(1))[0].max()
        assert np.nonzero(added.any(1))[0].min() <= low + 2


def test_fallback_shadow_sits_under_the_feet(scene):
    masks, _ = scene
    shadow_only = SilhouetteNoise(morph_px=(0, 0), hole_fraction=0.0, clutter_count=(0, 0))
    m = masks[1, 2]
    out, info = corrupt_mask(m, np.random.default_rng(0), shadow_only)
    added = out & ~m
    rows = np.nonzero(m.any(1))[0]
    assert info["shadow_area"] > 0
    assert np.nonzero(added.any(1))[0].min() >= rows.max() - 0.1 * (rows.max() - rows.min())


@pytest.mark.parametrize("k", range(9))
def test_break_mask_is_bad(scene, k):
    masks, _ = scene
    m = masks[k % 6, k % 4]
    out, mode = break_mask(m, np.random.default_rng(k))
    assert mode in BROKEN_MODES
    assert iou(out, m) <= 0.6


def test_break_mask_uses_every_mode(scene):
    masks, _ = scene
    modes = {break_mask(masks[0, 0], np.random.default_rng(s))[1] for s in range(30)}
    assert modes == set(BROKEN_MODES)


# --------------------------------------------------------------------------- sequences
def test_corrupt_silhouettes_sequence_statistics(scene):
    masks, _ = scene
    T = 100
    seq = np.repeat(masks, 17, axis=0)[:T]
    out, rep = corrupt_silhouettes(seq, seed=11)
    assert out.shape == seq.shape and out.dtype == torch.bool
    assert len(rep.broken) == 2  # 2 % of 100 frames
    ts = [t for t, _, _ in rep.broken]
    assert len(set(ts)) == 2
    broken = {(t, c) for t, c, _ in rep.broken}
    # the same seed without broken frames: identical elsewhere, far from it where broken
    regular, _ = corrupt_silhouettes(seq, seed=11, cfg=SilhouetteNoise(broken_fraction=0.0))
    o, r = out.numpy(), regular.numpy()
    for t in range(T):
        for c in range(4):
            if (t, c) in broken:
                assert iou(o[t, c], r[t, c]) <= 0.6
            else:
                assert np.array_equal(o[t, c], r[t, c])
    assert 0.04 <= rep.hole_fraction.mean() <= 0.06
    assert set(np.abs(rep.morph).ravel().tolist()) == {1, 2, 3}
    n_blobs = np.array([len(rep.clutter_areas[t][c]) for t in range(T) for c in range(4)])
    assert n_blobs.min() >= 2 and n_blobs.max() <= 5 and n_blobs.mean() > 3
    s = rep.summary()
    assert s["broken"] == [[t, c, m] for t, c, m in rep.broken]


def test_corrupt_silhouettes_is_deterministic(scene):
    masks, _ = scene
    a, ra = corrupt_silhouettes(masks, seed=5)
    b, rb = corrupt_silhouettes(torch.from_numpy(masks), seed=5)
    c, _ = corrupt_silhouettes(masks, seed=6)
    assert torch.equal(a, b) and ra.broken == rb.broken
    assert not torch.equal(a, c)


def test_corrupt_silhouettes_errors(scene):
    masks, _ = scene
    with pytest.raises(ShapeError):
        corrupt_silhouettes(masks.astype(np.uint8))
    with pytest.raises(ShapeError):
        corrupt_silhouettes(masks[0])
    with pytest.raises(ShapeError):
        corrupt_silhouettes(masks, shadows=np.zeros((2, 4, 5, 2)))


# --------------------------------------------------------------------------- illumination
def test_illumination_gains_range_and_smoothness():
    g = illumination_gains(400, 40.0, seed=2)
    assert g.shape == (400,)
    assert np.abs(g - 1).max() == pytest.approx(0.25)
    assert g.min() >= 0.75 - 1e-12 and g.max() <= 1.25 + 1e-12
    assert np.abs(np.diff(g)).max() < 0.25 * 2 * math.pi * 3 / (3.0 * 40.0)  # slow changes
    assert np.array_equal(g, illumination_gains(400, 40.0, seed=2))
    assert not np.array_equal(g, illumination_gains(400, 40.0, seed=3))
    assert np.array_equal(illumination_gains(1, 40.0), [1.0])


def test_apply_illumination_matches_reference():
    rng = np.random.default_rng(0)
    im = rng.integers(0, 256, (3, 2, 4, 5, 3), dtype=np.uint8)
    g = np.array([0.8, 1.0, 1.25])
    ref = np.clip(np.round(im.astype(np.float64) * g[:, None, None, None, None]), 0, 255)
    assert np.array_equal(apply_illumination(im, g), ref.astype(np.uint8))
    with pytest.raises(ShapeError):
        apply_illumination(im.astype(np.float32), g)
