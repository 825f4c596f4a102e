"""Tests of posenet_hybrid.observations.silhouettes against scipy, OpenCV and skimage."""

from __future__ import annotations

import contextlib

import cv2
import numpy as np
import pytest
import scipy.ndimage as ndi
import scipy.stats
import torch
from skimage import measure

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.observations.silhouettes import (
    GaussianBackgroundModel,
    clean_mask,
    contour_normals,
    contour_points,
    distance_transform,
    distance_transform_with_indices,
    extract_contours,
    mog2_foreground,
    silhouette_samples,
)

DTYPES = [torch.float32, torch.float64]
BACKENDS = ["torch", "opencv", "auto"]
TOL = 1e-4      # pixels, the brief's bound against scipy (float32 and float64)


# --------------------------------------------------------------------------- masks
def _blobs(H, W, seed, count=5):
    rng = np.random.default_rng(seed)
    m = np.zeros((H, W), np.uint8)
    for _ in range(count):
        center = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        axes = (int(rng.integers(1, max(2, W // 4))), int(rng.integers(1, max(2, H // 4))))
        cv2.ellipse(m, center, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return m.astype(bool)


def _single(H, W, y, x):
    m = np.zeros((H, W), bool)
    m[y, x] = True
    return m


def _lines(H, W):
    m = np.zeros((H, W), np.uint8)
    cv2.line(m, (0, H // 3), (W - 1, H // 3), 1, 1)
    cv2.line(m, (W // 2, 0), (W // 2, H - 1), 1, 1)
    cv2.line(m, (0, 0), (W - 1, H - 1), 1, 1)
    return m.astype(bool)


def _border(H, W):
    m = np.zeros((H, W), bool)
    m[0, :] = True
    m[:, -1] = True
    return m


def _masks():
    yield "blobs", _blobs(48, 64, 0)
    yield "blobs_tall", _blobs(70, 30, 1)
    yield "blobs_wide", _blobs(17, 90, 2, count=2)
    yield "single_center", _single(31, 40, 15, 20)
    yield "single_corner", _single(40, 31, 39, 30)
    yield "full", np.ones((20, 25), bool)
    yield "thin_lines", _lines(45, 60)
    yield "border", _border(33, 47)
    yield "sparse_noise", np.random.default_rng(3).random((50, 50)) < 0.01
    yield "dense_noise", np.random.default_rng(4).random((37, 23)) < 0.6
    yield "one_row", np.random.default_rng(5).random((1, 40)) < 0.2
    yield "one_column", np.random.default_rng(6).random((40, 1)) < 0.2
    yield "one_pixel", np.ones((1, 1), bool)


MASKS = list(_masks())


def _scipy_edt(m: np.ndarray) -> np.ndarray:
    return ndi.distance_transform_edt(~m)


# --------------------------------------------------------------------------- distance transform
@pytest.mark.parametrize("name,mask", MASKS, ids=[n for n, _ in MASKS])
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_distance_transform_matches_scipy(name, mask, backend, dtype):
    d = distance_transform(torch.from_numpy(mask), backend=backend, dtype=dtype)
    assert d.dtype == dtype and d.shape == mask.shape
    np.testing.assert_allclose(d.numpy(), _scipy_edt(mask), rtol=0, atol=TOL)
    assert bool((d[torch.from_numpy(mask)] == 0).all())


@pytest.mark.parametrize("seed", range(12))
def test_distance_transform_random_masks_torch_exact(seed):
    rng = np.random.default_rng(100 + seed)
    H, W = (int(v) for v in rng.integers(1, 40, 2))
    mask = rng.random((H, W)) < rng.choice([0.005, 0.05, 0.3, 0.8])
    mask[rng.integers(H), rng.integers(W)] = True
    d = distance_transform(mask, backend="torch", dtype=torch.float64)
    np.testing.assert_allclose(d.numpy(), _scipy_edt(mask), rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_distance_transform_batched(backend, dtype):
    masks = np.stack([_blobs(36, 52, s) for s in range(6)]).reshape(2, 3, 36, 52)
    masks[1, 2] = _lines(36, 52)
    d = distance_transform(torch.from_numpy(masks), backend=backend, dtype=dtype)
    assert d.shape == (2, 3, 36, 52) and d.dtype == dtype
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(d[i, j].numpy(), _scipy_edt(masks[i, j]), atol=TOL)


@pytest.mark.parametrize("name,mask", MASKS, ids=[n for n, _ in MASKS])
def test_distance_transform_matches_opencv_precise(name, mask):
    # OpenCV documents DIST_L2 with DIST_MASK_PRECISE as exact (Felzenszwalb's algorithm)
    # computed in float32: agreement to float32 rounding of distances below 100 px.
    cv = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d = distance_transform(mask, backend="torch", dtype=torch.float32)
    np.testing.assert_allclose(d.numpy(), cv, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_distance_transform_all_background_is_finite(backend, dtype):
    masks = torch.zeros(2, 12, 17, dtype=torch.bool)
    masks[1, 3, 4] = True
    d = distance_transform(masks, backend=backend, dtype=dtype)
    assert bool(torch.isfinite(d).all())
    assert bool((d[0] == 12 + 17).all())
    assert float(d[0].min()) > float(d[1].max())        # beyond any in-image distance
    np.testing.assert_allclose(d[1].numpy(), _scipy_edt(masks[1].numpy()), atol=TOL)


def test_distance_transform_input_kinds():
    mask = _blobs(30, 40, 7)
    ref = _scipy_edt(mask)
    as_float = torch.from_numpy(mask.astype(np.float64) * 0.9)     # foreground where > 0.5
    d = distance_transform(as_float)
    assert d.dtype == torch.float64
    np.testing.assert_allclose(d.numpy(), ref, atol=TOL)
    d8 = distance_transform(mask.astype(np.uint8) * 255)            # numpy uint8 0/255
    assert d8.dtype == torch.float32
    np.testing.assert_allclose(d8.numpy(), ref, atol=TOL)
    soft = torch.from_numpy(np.where(mask, 0.6, 0.4).astype(np.float32))
    np.testing.assert_allclose(distance_transform(soft).numpy(), ref, atol=TOL)
    empty = distance_transform(torch.zeros(0, 5, 6, dtype=torch.bool))
    assert empty.shape == (0, 5, 6)


@pytest.mark.parametrize("name,mask", MASKS, ids=[n for n, _ in MASKS])
def test_distance_transform_with_indices(name, mask):
    d, near = distance_transform_with_indices(torch.from_numpy(mask), dtype=torch.float64)
    ref, ref_idx = ndi.distance_transform_edt(~mask, return_indices=True)
    np.testing.assert_allclose(d.numpy(), ref, atol=1e-12)
    assert near.shape == (*mask.shape, 2) and near.dtype == torch.int64
    x, y = near[..., 0].numpy(), near[..., 1].numpy()
    assert mask[y, x].all()                                         # a foreground pixel ...
    yy, xx = np.mgrid[: mask.shape[0], : mask.shape[1]]
    np.testing.assert_allclose(np.hypot(x - xx, y - yy), ref, atol=1e-12)   # ... at distance d
    ref_dist_of_scipy_idx = np.hypot(ref_idx[1] - xx, ref_idx[0] - yy)
    np.testing.assert_allclose(np.hypot(x - xx, y - yy), ref_dist_of_scipy_idx, atol=1e-12)


def test_distance_transform_with_indices_batched_and_empty():
    masks = np.stack([_blobs(25, 33, 11), np.zeros((25, 33), bool), _lines(25, 33)])
    d, near = distance_transform_with_indices(masks)
    assert d.shape == (3, 25, 33) and near.shape == (3, 25, 33, 2)
    assert bool((near[1] == -1).all()) and bool((d[1] == 58).all())
    for b in (0, 2):
        np.testing.assert_allclose(d[b].numpy(), _scipy_edt(masks[b]), atol=TOL)
        assert masks[b][near[b, ..., 1].numpy(), near[b, ..., 0].numpy()].all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_distance_transform_cuda_matches_scipy():
    masks = np.stack([_blobs(60, 80, s) for s in range(4)])
    d = distance_transform(torch.from_numpy(masks).cuda(), backend="auto")
    assert d.device.type == "cuda"
    for b in range(4):
        np.testing.assert_allclose(d[b].cpu().numpy(), _scipy_edt(masks[b]), atol=TOL)


def test_distance_transform_size_limit_of_torch_backend():
    mask = np.zeros((1, 21000), bool)          # 5 (H² + W²) ≥ 2³¹: packed fields too small
    mask[0, 7] = True
    with pytest.raises(ShapeError, match="opencv"):
        distance_transform(mask, backend="torch")
    d = distance_transform(mask, backend="opencv")
    np.testing.assert_allclose(d.numpy()[0, :50], np.abs(np.arange(50) - 7), atol=TOL)


def test_distance_transform_errors():
    with pytest.raises(ShapeError, match=r"\(\.\.\., H, W\)"):
        distance_transform(torch.zeros(5, dtype=torch.bool))
    with pytest.raises(ShapeError, match="backend"):
        distance_transform(torch.zeros(4, 4, dtype=torch.bool), backend="chamfer")
    with pytest.raises(ShapeError, match="non-finite"):
        distance_transform(torch.tensor([[0.0, float("nan")]]))
    with pytest.raises(ShapeError, match="real-valued"):
        distance_transform(torch.zeros(3, 3, dtype=torch.complex64))
    with pytest.raises(ShapeError, match="floating point dtype"):
        distance_transform(torch.zeros(3, 3, dtype=torch.bool), dtype=torch.int32)
    with pytest.raises(ShapeError, match="torch.Tensor or numpy"):
        distance_transform([[True, False]])


# --------------------------------------------------------------------------- background models
H_IMG, W_IMG = 96, 128


def _video(frames=8, shadow=False, noise=4.0, seed=0):
    """Static random-texture background + a moving coloured rectangle + Gaussian noise.

    Returns background-only frames (30), frames with the rectangle, and its true masks.
    """
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(rng.integers(0, 256, (H_IMG, W_IMG, 3)).astype(np.uint8), (3, 3), 0)

    def render(t=None):
        img = bg.astype(np.float64)
        true = np.zeros((H_IMG, W_IMG), bool)
        if t is not None:
            x0, y0 = 10 + 9 * t, 15 + 3 * t
            if shadow:                          # darkened background below the rectangle
                img[y0 + 35:y0 + 47, x0 - 4:x0 + 36] *= 0.6
            img[y0:y0 + 35, x0:x0 + 26] = (230, 40, 200)
            true[y0:y0 + 35, x0:x0 + 26] = True
        img = img + rng.normal(0.0, noise, img.shape)
        return np.clip(img.round(), 0, 255).astype(np.uint8), true

    background = np.stack([render()[0] for _ in range(30)])
    shots = [render(t) for t in range(frames)]
    return background, np.stack([s[0] for s in shots]), np.stack([s[1] for s in shots])


def _iou(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    axes = (-2, -1)
    return (pred & true).sum(axes) / np.maximum((pred | true).sum(axes), 1)


def test_gaussian_background_recovers_moving_rectangle():
    background, frames, truth = _video()
    model = GaussianBackgroundModel().fit(background)
    mask = model.foreground(frames)                           # batched (T, H, W, 3)
    assert mask.shape == truth.shape and mask.dtype == torch.bool
    assert _iou(mask.numpy(), truth).min() > 0.9
    single = model.foreground(torch.from_numpy(frames[3]))    # one (H, W, 3) frame
    assert torch.equal(single, mask[3])


def test_gaussian_background_statistics_match_numpy():
    background, _, _ = _video(frames=1)
    model = GaussianBackgroundModel().fit(background)
    x = background.astype(np.float64) / 255.0
    np.testing.assert_allclose(model.mean.numpy(), x.mean(0), atol=1e-6)
    var = np.maximum(x.var(0, ddof=1), (2.0 / 255.0) ** 2)
    np.testing.assert_allclose(model.var.numpy(), var, rtol=1e-4, atol=1e-9)
    frame = background[0].astype(np.float64) / 255.0
    maha = np.sqrt((((frame - x.mean(0)) ** 2) / var).sum(-1))
    np.testing.assert_allclose(model.mahalanobis(background[0]).numpy(), maha, rtol=1e-4,
                               atol=1e-4)


def test_gaussian_background_shadow_suppression():
    background, frames, truth = _video(shadow=True)
    model = GaussianBackgroundModel().fit(background)
    plain = model.foreground(frames).numpy()
    suppressed = model.foreground(frames, suppress_shadows=True).numpy()
    assert _iou(plain, truth).max() < 0.8                     # the shadow counts as foreground
    assert _iou(suppressed, truth).min() > 0.9                # ... until it is suppressed
    shadow = model.shadow(frames).numpy()
    assert shadow[~truth].sum() > 0.9 * 40 * 12 * len(frames) * 0.9
    assert shadow[truth].mean() < 0.01                        # the saturated colour is kept


def test_mog2_recovers_moving_rectangle_after_warmup():
    background, frames, truth = _video()
    mask = mog2_foreground(frames, warmup=background)
    assert mask.shape == truth.shape and mask.dtype == torch.bool
    assert _iou(mask.numpy(), truth).min() > 0.9
    cold = mog2_foreground(frames)                            # no warm-up: first frame all fg
    assert _iou(cold.numpy()[:1], truth[:1]).max() < 0.5


def test_mog2_removes_shadows():
    background, frames, truth = _video(shadow=True)
    with_shadows = mog2_foreground(frames, warmup=background, detect_shadows=False).numpy()
    removed = mog2_foreground(frames, warmup=background, detect_shadows=True).numpy()
    assert _iou(removed, truth).min() > 0.9
    assert _iou(with_shadows, truth).max() < _iou(removed, truth).min()


def test_clean_mask_opens_closes_and_drops_small_components():
    mask = np.zeros((60, 60), bool)
    mask[10:40, 10:40] = True
    mask[20, 20] = False                                      # pinhole: closed
    mask[50, 50] = True                                       # speck: opened away
    mask[45:50, 5:10] = True                                  # 25 px component
    out = clean_mask(mask, kernel_size=3, min_area=30).numpy()
    assert out[20, 20] and not out[50, 50] and not out[45:50, 5:10].any()
    assert out[11:39, 11:39].all()
    kept = clean_mask(mask, kernel_size=3, min_area=0).numpy()
    assert kept[46:49, 6:9].all()
    count = cv2.connectedComponents(out.astype(np.uint8))[0] - 1
    assert count == 1


def test_background_model_errors():
    model = GaussianBackgroundModel()
    with pytest.raises(ShapeError, match="fit"):
        model.foreground(np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(ShapeError, match=r"\(T, H, W, 3\)"):
        model.fit(np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(ShapeError, match="at least 2"):
        model.fit(np.zeros((1, 4, 5, 3), np.uint8))
    with pytest.raises(ShapeError, match="uint8 or floating"):
        model.fit(np.zeros((3, 4, 5, 3), np.int16))
    model.fit(np.zeros((3, 4, 5, 3), np.uint8))
    with pytest.raises(ShapeError, match="fitted background"):
        model.foreground(np.zeros((4, 6, 3), np.uint8))
    with pytest.raises(ShapeError, match="min_std"):
        GaussianBackgroundModel(min_std=0)
    with pytest.raises(ShapeError, match=r"\(T, H, W, 3\)"):
        mog2_foreground(np.zeros((4, 5, 3), np.uint8))


# --------------------------------------------------------------------------- contours, samples
def _disc(H=90, W=110, c=(55, 42), r=25, hole=0):
    m = np.zeros((H, W), np.uint8)
    cv2.circle(m, c, r, 1, -1)
    if hole:
        cv2.circle(m, c, hole, 0, -1)
    return m.astype(bool)


def test_disc_contour_radius_and_outward_normals():
    c, r = np.array([55.0, 42.0]), 25
    mask = _disc(c=(55, 42), r=r)
    chains = extract_contours(mask)
    assert len(chains) == 1
    pts, normals = contour_normals(mask)
    assert torch.equal(pts, chains[0]) and torch.equal(pts, contour_points(mask))
    radial = pts.numpy() - c
    dist = np.linalg.norm(radial, axis=1)
    assert np.all(np.abs(dist - r) <= 1.0)
    np.testing.assert_allclose(np.linalg.norm(normals.numpy(), axis=1), 1.0, atol=1e-5)
    assert ((normals.numpy() * radial / dist[:, None]).sum(1) > 0.9).all()


def test_annulus_hole_normals_point_into_the_hole():
    c = np.array([55.0, 42.0])
    mask = _disc(c=(55, 42), r=30, hole=12)
    chains = extract_contours(mask)
    assert len(chains) == 2
    pts, normals = contour_normals(mask, sigma=1.5)
    radial = pts.numpy() - c
    dist = np.linalg.norm(radial, axis=1)
    dots = (normals.numpy() * radial / dist[:, None]).sum(1)
    outer = dist > 21
    assert np.all(np.abs(dist[outer] - 30) <= 1) and np.all(np.abs(dist[~outer] - 12) <= 1.5)
    assert (dots[outer] > 0.9).all() and (dots[~outer] < -0.9).all()


def test_contours_match_skimage_and_are_boundary_pixels():
    mask = _blobs(70, 90, 21, count=4)
    mask[30:40, 40:50] = False                                 # maybe a hole
    pts = contour_points(mask).numpy()
    assert pts.shape[1] == 2
    x, y = pts[:, 0].astype(int), pts[:, 1].astype(int)
    assert mask[y, x].all()                                    # foreground pixels ...
    padded = np.pad(mask, 1)
    four = np.stack([padded[y, x + 1], padded[y + 2, x + 1], padded[y + 1, x],
                     padded[y + 1, x + 2]])
    assert (~four).any(0).all()                                # ... touching the background
    iso = np.concatenate(measure.find_contours(np.pad(mask, 1).astype(float), 0.5)) - 1
    gap = np.min(np.hypot(pts[:, None, 0] - iso[None, :, 1], pts[:, None, 1] - iso[None, :, 0]),
                 axis=1)
    assert gap.max() <= 0.5 + 1e-9                             # within half a pixel of skimage
    edge = mask & ~ndi.binary_erosion(mask, structure=np.ones((3, 3)), border_value=0)
    ys, xs = np.nonzero(edge & ndi.binary_dilation(~mask, border_value=1))
    assert {(a, b) for a, b in zip(xs, ys, strict=True)} <= set(zip(x, y, strict=True))


def test_contour_points_subsampling_and_empty():
    mask = _disc()
    full = contour_points(mask)
    sub = contour_points(mask, n=17)
    assert sub.shape == (17, 2)
    assert {tuple(p) for p in sub.tolist()} <= {tuple(p) for p in full.tolist()}
    pts, normals = contour_normals(mask, n=17)
    assert torch.equal(pts, sub) and normals.shape == (17, 2)
    assert contour_points(mask, n=10_000).shape == full.shape
    assert contour_points(np.zeros((5, 5), bool)).shape == (0, 2)
    p, nrm = contour_normals(np.zeros((5, 5), bool))
    assert p.shape == nrm.shape == (0, 2)
    single = np.zeros((5, 5), bool)
    single[2, 2] = True
    p, nrm = contour_normals(single)
    assert p.tolist() == [[2.0, 2.0]] and nrm.tolist() == [[0.0, 0.0]]


def test_silhouette_samples_inside_and_deterministic():
    mask = _disc(r=10, hole=4)
    a = silhouette_samples(mask, 500, torch.Generator().manual_seed(3))
    b = silhouette_samples(mask, 500, torch.Generator().manual_seed(3))
    c = silhouette_samples(mask, 500, torch.Generator().manual_seed(4))
    assert a.shape == (500, 2) and a.dtype == torch.float32
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert mask[a[:, 1].long().numpy(), a[:, 0].long().numpy()].all()
    many = silhouette_samples(mask, 40 * int(mask.sum()), torch.Generator().manual_seed(5))
    counts = np.zeros(mask.shape, int)
    np.add.at(counts, (many[:, 1].long().numpy(), many[:, 0].long().numpy()), 1)
    assert scipy.stats.chisquare(counts[mask]).pvalue > 1e-3   # uniform over the foreground
    assert silhouette_samples(np.zeros((4, 4), bool), 5, None).shape == (0, 2)


def test_contour_and_sample_errors():
    with pytest.raises(ShapeError, match=r"\(H, W\)"):
        extract_contours(np.zeros((2, 4, 4), bool))
    with pytest.raises(ShapeError, match="n must"):
        contour_points(_disc(), n=-1)
    with pytest.raises(ShapeError, match="n must"):
        silhouette_samples(_disc(), 2.5, None)
    with pytest.raises(ShapeError, match=r"\(H, W\)"):
        silhouette_samples(np.zeros((2, 4, 4), bool), 3, None)
    with pytest.raises(ShapeError, match="sigma"):
        contour_normals(_disc(), sigma=-1.0)


@pytest.mark.parametrize("path", ["compiled", "eager"])
def test_contour_normals_equal_a_per_chain_numpy_reference(path, compiled_op):
    """The normals (the compiled chain_normals op, or scipy's periodic correlate1d per chain)
    equal the definition written out in numpy: circular Gaussian smoothing, central difference
    (unsmoothed at a cusp), turned towards the background; zero for chains of < 3 points."""
    from posenet_hybrid import _ext

    if path == "compiled":
        compiled_op("contours")
    mask = _blobs(70, 90, 21, count=5)
    mask[30:40, 40:50] = False
    mask[2, 2] = True                                  # a one-pixel chain
    mask[5, 60:62] = True                              # a two-pixel chain
    mask[60:63, 5:8] = True                            # a short chain (8 < the window of sigma 2)
    for sigma in (0.0, 1.0, 2.0):
        with _ext.disabled() if path == "eager" else contextlib.nullcontext():
            pts, normals = contour_normals(mask, sigma=sigma, dtype=torch.float64)
        ref = []
        for ch in extract_contours(mask, torch.float64):
            c = ch.numpy()
            K = len(c)
            if K < 3:
                ref.append(np.zeros_like(c))
                continue
            r = max(1, int(np.ceil(3 * sigma))) if sigma > 0 else 0
            o = np.arange(-r, r + 1)
            w = np.exp(-0.5 * (o / max(sigma, 1e-6)) ** 2)
            w /= w.sum()
            sm = np.stack([(c[(i + o) % K] * w[:, None]).sum(0) for i in range(K)])
            t = np.roll(sm, -1, 0) - np.roll(sm, 1, 0)
            raw = np.roll(c, -1, 0) - np.roll(c, 1, 0)
            t = np.where(np.linalg.norm(t, axis=1, keepdims=True) > 1e-3, t, raw)
            nrm = np.stack([-t[:, 1], t[:, 0]], 1)
            ln = np.linalg.norm(nrm, axis=1, keepdims=True)
            ref.append(np.where(ln > 0, nrm / np.maximum(ln, 1e-12), 0.0))
        np.testing.assert_allclose(normals.numpy(), np.concatenate(ref), rtol=0, atol=1e-12)
        assert len(pts) == len(normals)
