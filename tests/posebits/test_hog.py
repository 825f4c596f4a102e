"""Spatial-pyramid HOG (thesis §6.3.2, §6.7.1) against ``skimage.feature.hog``.

Every level is compared with skimage at the same cell/block/bin settings
(grayscale, and colour with ``channel_axis=-1``), on random and structured
images, on images built so that gradients lie within 1e-9 … 1e-4 degrees of a
bin edge, with several image sizes (non-multiples of the cell size), bin
counts and block normalisations. Also: batch = per image, uint8 = float/255,
autograd (gradcheck against finite differences, finite at flat images), and
the errors for bad input.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skimage.feature import hog as sk_hog

from posenet_hybrid.errors import ConfigError, ShapeError
from posenet_hybrid.posebits import hog as hog_module
from posenet_hybrid.posebits.hog import (
    SpatialPyramidHOG,
    cell_sums,
    hog,
    hog_feature_dim,
    normalize_blocks,
    orientation_bins,
)

TOL = 1e-5   # the bound on the max abs difference to skimage


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _sk(images, cell=8, orientations=9, block=2, block_norm="L2-Hys", colour=False):
    """skimage's HOG of each image of a numpy batch, stacked ``(B, d)``."""
    cell = (cell, cell) if isinstance(cell, int) else cell
    block = (block, block) if isinstance(block, int) else block
    return np.stack([
        sk_hog(im, orientations=orientations, pixels_per_cell=cell, cells_per_block=block,
               block_norm=block_norm, feature_vector=True, channel_axis=-1 if colour else None)
        for im in images])


def _max_diff(ours: torch.Tensor, ref: np.ndarray) -> float:
    assert tuple(ours.shape) == ref.shape
    return float(np.abs(ours.double().numpy() - ref).max())


def _structured(height: int, width: int) -> np.ndarray:
    """Edges of both polarities and directions, ramps, a checkerboard, a disc, a constant."""
    yy, xx = np.mgrid[:height, :width].astype(np.float64)
    ims = [
        np.zeros((height, width)),                     # constant → all-zero features
        np.full((height, width), 0.7),
        xx > width / 3, xx < width / 3,                # vertical edges (g_row = 0, g_col ≷ 0)
        yy > height / 2, yy < height / 2,              # horizontal edges
        xx + yy > (height + width) / 3,                # 45° edge
        xx - 2 * yy > 0,
        xx / width, 1 - yy / height, (xx + yy) / (height + width),    # linear ramps
        ((xx // 8 + yy // 8) % 2),                     # checkerboard aligned with the cells
        ((xx // 5 + yy // 7) % 2),
        (xx - width / 2) ** 2 + (yy - height / 2) ** 2 < (min(height, width) / 3) ** 2,   # disc
        np.sin(xx / 3.0) * np.cos(yy / 5.0) * 0.5 + 0.5,
    ]
    return np.stack([np.asarray(im, dtype=np.float32) for im in ims])


# --------------------------------------------------------------------------- level 8 = skimage
@pytest.mark.parametrize("size", [(128, 64), (67, 45), (130, 131), (16, 16), (40, 97)])
def test_level8_equals_skimage_random_grayscale(size):
    x = torch.rand(12, *size, generator=_gen(sum(size)))
    ref = _sk(x.numpy())
    assert _max_diff(hog(x), ref) <= TOL
    # and the 8-px level of the default-style pyramid is the same vector
    pyramid = SpatialPyramidHOG(cells=(8,))
    assert _max_diff(pyramid(x), ref) <= TOL


@pytest.mark.parametrize("size", [(128, 64), (75, 61)])
def test_structured_images_equal_skimage(size):
    ims = _structured(*size)
    x = torch.from_numpy(ims)
    for cell in (8, 16):
        out = hog(x, pixels_per_cell=cell)
        assert torch.isfinite(out).all()
        assert _max_diff(out, _sk(ims, cell=cell)) <= TOL
    flat = hog(x[:2])
    assert torch.equal(flat, torch.zeros_like(flat))      # constant images: zeros, no NaN


def _near_edge_images(n_images: int, orientations: int, seed: int) -> np.ndarray:
    """16×16 linear ramps whose gradient lies 1e-9 … 1e-4 degrees from a bin edge.

    float32 rounding of the angle would put many of these pixels in the
    neighbouring bin; skimage decides in float64.
    """
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:16, :16]
    width = 180.0 / orientations
    ims = []
    for _ in range(n_images):
        edge = rng.integers(0, orientations + 1) * width
        deg = edge + rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-9, -4)
        theta = math.radians(deg) + rng.choice([0.0, math.pi])
        slope = rng.uniform(0.001, 0.03)
        im = 0.5 + slope * (math.sin(theta) * yy + math.cos(theta) * xx) / 2
        im = im.astype(np.float32)
        im += np.where(rng.random(im.shape) < 0.1, rng.uniform(-1e-6, 1e-6, im.shape), 0).astype(np.float32)
        ims.append(im)
    return np.stack(ims)


@pytest.mark.parametrize("orientations", [9, 7, 11, 13])
def test_gradients_near_bin_edges_binned_like_skimage(orientations):
    ims = _near_edge_images(600, orientations, seed=orientations)
    out = hog(torch.from_numpy(ims), orientations=orientations)
    assert _max_diff(out, _sk(ims, orientations=orientations)) <= TOL


def test_orientation_bins_reference_equals_skimage_rule():
    """The float64 bin rule: θ = deg(atan2) mod 180 in bins [(180/n)·i, (180/n)·(i+1))."""
    rng = np.random.default_rng(3)
    g_row = np.concatenate([rng.normal(size=20000), [0.0, 0.0, -0.0, 1e-30, -1e-30, 0.0]])
    g_col = np.concatenate([rng.normal(size=20000), [1.0, -1.0, -1.0, -1.0, -1.0, 0.0]])
    theta = np.rad2deg(np.arctan2(g_row, g_col)) % 180
    for n in (9, 7, 13):
        edges = (180.0 / n) * np.arange(n + 1, dtype=np.float64)
        expected = np.full(theta.shape, n)
        for i in range(n):
            expected[(theta >= edges[i]) & (theta < edges[i + 1])] = i
        got = orientation_bins(torch.from_numpy(g_row), torch.from_numpy(g_col), n)
        np.testing.assert_array_equal(got.numpy(), expected)


# --------------------------------------------------------------------------- colour
@pytest.mark.parametrize("size", [(128, 64), (45, 70)])
def test_colour_equals_skimage_channel_axis(size):
    x = torch.rand(6, *size, 3, generator=_gen(7))
    ref = _sk(x.numpy(), colour=True)
    assert _max_diff(hog(x), ref) <= TOL                                  # (B, H, W, 3)
    assert _max_diff(hog(x.permute(0, 3, 1, 2).contiguous()), ref) <= TOL  # (B, 3, H, W)
    # uint8-valued colours have many exact ties between channels: the first one wins
    u8 = torch.randint(0, 256, (6, *size, 3), generator=_gen(8), dtype=torch.uint8)
    as_float = (u8.float() / 255).numpy()
    assert _max_diff(hog(u8), _sk(as_float, colour=True)) <= TOL
    # a gray image given as colour equals the grayscale result
    gray = x[..., 0]
    assert torch.equal(hog(gray.unsqueeze(-1).expand(-1, -1, -1, 3)), hog(gray))


# --------------------------------------------------------------------------- coarser levels
@pytest.mark.parametrize("size", [(128, 128), (130, 131), (150, 140)])
def test_pyramid_levels_equal_skimage(size):
    x = torch.rand(4, *size, generator=_gen(11))
    ims = x.numpy()
    pyramid = SpatialPyramidHOG(cells=(8, 16, 32, 64))
    out = pyramid(x)
    assert out.shape == (4, pyramid.feature_dim(*size))
    ref = np.concatenate([_sk(ims, cell=c) for c in (8, 16, 32, 64)], axis=1)
    assert _max_diff(out, ref) <= TOL
    dims = pyramid.level_dims(*size)
    assert dims == [_sk(ims[:1], cell=c).shape[1] for c in (8, 16, 32, 64)]


@pytest.mark.parametrize("cells", [(6, 12, 18), (8, 12), (16, 8, 24), ((8, 4), (16, 8), (8, 12)),
                                   (5, 15), ((7, 5), (14, 10), 7)])
def test_pyramid_of_other_cell_sets_equals_skimage(cells):
    """Levels pooled from a gcd base cell, in any order; rectangular and odd cells too."""
    x = torch.rand(3, 100, 77, generator=_gen(12))
    out = SpatialPyramidHOG(cells=cells)(x)
    ref = np.concatenate([_sk(x.numpy(), cell=c) for c in cells], axis=1)
    assert _max_diff(out, ref) <= TOL


def test_structured_pyramid_equals_skimage():
    ims = _structured(128, 128)
    out = SpatialPyramidHOG()(torch.from_numpy(ims))
    ref = np.concatenate([_sk(ims, cell=c) for c in (8, 16, 32, 64)], axis=1)
    assert _max_diff(out, ref) <= TOL


# --------------------------------------------------------------------------- settings
@pytest.mark.parametrize("block_norm", ["L1", "L1-sqrt", "L2", "L2-Hys"])
@pytest.mark.parametrize("orientations,block", [(9, 2), (4, 1), (13, 3), (18, (2, 3))])
def test_block_norms_bins_and_block_sizes_equal_skimage(block_norm, orientations, block):
    x = torch.rand(3, 72, 61, generator=_gen(orientations))
    out = hog(x, pixels_per_cell=(8, 6), cells_per_block=block, orientations=orientations,
              block_norm=block_norm)
    ref = _sk(x.numpy(), cell=(8, 6), orientations=orientations, block=block, block_norm=block_norm)
    assert _max_diff(out, ref) <= TOL


def test_float64_input_equals_skimage_and_stays_float64():
    x = torch.rand(4, 64, 48, generator=_gen(5), dtype=torch.float64)
    out = SpatialPyramidHOG(cells=(8, 16))(x)
    assert out.dtype == torch.float64
    ref = np.concatenate([_sk(x.numpy(), cell=c) for c in (8, 16)], axis=1)
    assert _max_diff(out, ref) <= TOL


def test_cell_sums_are_skimage_cell_means_times_area():
    """Steps 1–3 alone: with 1×1-cell blocks and L1, skimage returns each cell's L1-normalised mean."""
    x = torch.rand(2, 32, 40, generator=_gen(9), dtype=torch.float64)
    g_row = torch.zeros_like(x)
    g_col = torch.zeros_like(x)
    g_row[:, 1:-1] = x[:, 2:] - x[:, :-2]
    g_col[:, :, 1:-1] = x[:, :, 2:] - x[:, :, :-2]
    sums = cell_sums(torch.hypot(g_row, g_col), orientation_bins(g_row, g_col), 8)
    means = sums / 64
    ours = means / (means.sum(-1, keepdim=True) + 1e-5)        # skimage's L1 with ε = 1e-5
    ref = _sk(x.numpy(), block=1, block_norm="L1").reshape(2, 4, 5, 9)
    assert np.abs(ours.numpy() - ref).max() <= TOL


def test_normalize_blocks_leaves_its_input_alone():
    hist = torch.rand(2, 4, 5, 9, generator=_gen(10))
    before = hist.clone()
    for block in (1, 2):
        out = normalize_blocks(hist, cells_per_block=block, block_norm="L2-Hys")
        assert not torch.equal(out.view(-1)[: hist.numel()], before.view(-1))
    assert torch.equal(hist, before)


def test_int64_index_path_for_very_large_images(monkeypatch):
    """Images with ≥ 2^24 / 19 cells form the scatter index in int64; same result."""
    monkeypatch.setattr(hog_module, "_FLOAT_INDEX_LIMIT", 0)
    x = torch.rand(3, 70, 50, generator=_gen(20))
    ims = x.numpy()
    out = SpatialPyramidHOG(cells=(8, 16))(x)
    assert _max_diff(out, np.concatenate([_sk(ims, cell=c) for c in (8, 16)], axis=1)) <= TOL


# --------------------------------------------------------------------------- batching and input types
def test_batch_equals_per_image_and_chunking_does_not_matter():
    x = torch.rand(9, 64, 64, generator=_gen(13))
    whole = SpatialPyramidHOG(cells=(8, 16, 32), chunk_pixels=None)(x)
    chunked = SpatialPyramidHOG(cells=(8, 16, 32), chunk_pixels=2 * 64 * 64)(x)   # chunks of 2
    single = torch.cat([SpatialPyramidHOG(cells=(8, 16, 32))(x[i:i + 1]) for i in range(9)])
    assert torch.equal(whole, chunked)
    assert torch.equal(whole, single)
    empty = SpatialPyramidHOG(cells=(8, 16, 32))(x[:0])
    assert empty.shape == (0, whole.shape[1])


def test_uint8_equals_float_over_255_and_skimage_on_raw_values():
    u8 = torch.randint(0, 256, (5, 96, 80), generator=_gen(14), dtype=torch.uint8)
    pyramid = SpatialPyramidHOG(cells=(8, 16, 32))
    out = pyramid(u8)
    assert out.dtype == torch.float32
    assert torch.equal(out, pyramid(u8.float() / 255))
    # skimage on the raw 0…255 values: the same up to ε's scale (negligible here)
    ref = np.concatenate([_sk(u8.numpy(), cell=c) for c in (8, 16, 32)], axis=1)
    assert _max_diff(out, ref) <= TOL
    half = (u8[:2].float() / 255).half()
    assert torch.equal(pyramid(half), pyramid(half.float()))    # float16 is computed in float32


# --------------------------------------------------------------------------- autograd
def test_gradcheck_against_finite_differences():
    x = torch.rand(1, 16, 16, generator=_gen(15), dtype=torch.float64) \
        .mul(0.8).add(0.1).requires_grad_()
    for block_norm in ("L2-Hys", "L1"):
        assert torch.autograd.gradcheck(
            lambda im, norm=block_norm: hog(im, pixels_per_cell=8, block_norm=norm), (x,),
            eps=1e-7, atol=1e-5)


@pytest.mark.parametrize("block_norm", ["L2-Hys", "L1-sqrt"])
def test_gradients_finite_at_flat_and_structured_images(block_norm):
    ims = _structured(48, 40)
    pyramid = SpatialPyramidHOG(cells=(8, 16), block_norm=block_norm)
    gray = torch.from_numpy(ims).requires_grad_()
    colour = torch.rand(2, 3, 48, 40, generator=_gen(16)).requires_grad_()
    for x in (gray, colour):
        out = pyramid(x)
        weights = torch.rand(out.shape, generator=_gen(17))
        (grad,) = torch.autograd.grad((out * weights).sum(), x)
        assert torch.isfinite(grad).all()
        assert grad[1:].abs().sum() > 0
        if x is gray:
            assert not grad[0].any()              # constant image: zero gradient, not NaN
            ref = np.concatenate([_sk(ims, cell=c, block_norm=block_norm) for c in (8, 16)], 1)
            assert _max_diff(out.detach(), ref) <= TOL    # the autograd path's values too


# --------------------------------------------------------------------------- API and errors
def test_feature_dim_and_image_size():
    pyramid = SpatialPyramidHOG(image_size=(128, 128))
    assert pyramid.feature_dim() == pyramid.feature_dim(128, 128) == sum(pyramid.level_dims())
    assert pyramid.level_dims() == [hog_feature_dim(128, 128, c) for c in (8, 16, 32, 64)]
    assert pyramid.level_dims() == [15 * 15 * 36, 7 * 7 * 36, 3 * 3 * 36, 1 * 1 * 36]
    x = torch.rand(2, 128, 128, generator=_gen(18))
    assert pyramid(x).shape == (2, pyramid.feature_dim())
    with pytest.raises(ShapeError, match="built for 128×128"):
        pyramid(torch.rand(2, 128, 136))


def test_levels_that_do_not_fit_are_errors():
    # 64-px cells with 2×2 blocks need 128×128 pixels; a 128×64 box only has 2×1 of them
    with pytest.raises(ConfigError, match="64×64 pixels with 2×2-cell blocks.*128×128"):
        SpatialPyramidHOG(image_size=(128, 64))
    pyramid = SpatialPyramidHOG()
    with pytest.raises(ShapeError, match="too small"):
        pyramid(torch.rand(1, 128, 64))
    with pytest.raises(ShapeError, match="too small"):
        pyramid.feature_dim(128, 64)
    with pytest.raises(ShapeError, match="too small"):
        hog(torch.rand(1, 15, 40))
    assert SpatialPyramidHOG(cells=(8, 16, 32), image_size=(128, 64)).feature_dim() == \
        sum(_sk(np.zeros((1, 128, 64), np.float32), cell=c).shape[1] for c in (8, 16, 32))


@pytest.mark.parametrize("bad", [
    torch.rand(32, 32),                       # no batch axis
    torch.rand(1, 1, 1, 32, 32),              # 5-D
    torch.rand(2, 2, 32, 32),                 # 2 channels
    torch.rand(2, 32, 32, 4),                 # 4 channels
    torch.rand(2, 3, 32, 3),                  # channel axis ambiguous
    torch.ones(2, 32, 32, dtype=torch.int32),
    torch.ones(2, 32, 32, dtype=torch.bool),
    np.zeros((2, 32, 32), np.float32),        # not a tensor
])
def test_bad_images_raise_shape_error(bad):
    with pytest.raises(ShapeError):
        SpatialPyramidHOG(cells=(8,))(bad)
    with pytest.raises(ShapeError):
        hog(bad)


@pytest.mark.parametrize("kwargs", [
    {"cells": ()}, {"cells": 8}, {"cells": (8, 0)}, {"cells": (8, 8)}, {"cells": (8, (4, 4, 4))},
    {"orientations": 0}, {"orientations": 9.0}, {"cells_per_block": (0, 2)},
    {"block_norm": "L3"}, {"image_size": (0, 10)}, {"chunk_pixels": 0},
])
def test_bad_settings_raise_config_error(kwargs):
    with pytest.raises(ConfigError):
        SpatialPyramidHOG(**kwargs)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_equals_cpu():
    x = torch.rand(16, 128, 128, generator=_gen(19))
    pyramid = SpatialPyramidHOG()
    cpu = pyramid(x)
    gpu = pyramid(x.cuda()).cpu()
    assert (gpu - cpu).abs().max() <= TOL
