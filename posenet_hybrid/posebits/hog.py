"""Spatial-pyramid HOG features of a person's bounding box (thesis §6.3.2, §6.7.1).

The posebit classifiers of ch. 6 read "spatial pyramid features, which are
spatially localized HOG (Histogram of Oriented Gradients) over increasing cells
of sizes 8, 16, 32 and 64 pixels" (§6.3.2; the same setting in §6.7.1). The
thesis gives no equation for them; each level here is Dalal & Triggs' HOG
exactly as ``skimage.feature.hog`` computes it, and the pyramid is the
concatenation of the levels:

1. gradients with the kernel ``[-1, 0, 1]`` along rows and columns, zero on
   the outermost rows/columns; for colour images, per pixel, the gradient of
   the channel with the largest magnitude (the first one on ties);
2. unsigned orientation ``θ = deg(atan2(g_row, g_col)) mod 180`` in
   ``[0°, 180°)``; each pixel votes its magnitude into ONE of ``orientations``
   equal bins ``[i·180/n, (i+1)·180/n)`` (no interpolation, no spatial
   weighting; the edges are skimage's float64 products ``(180/n)·i``);
3. cell histograms: the mean of the votes over the ``r × c`` pixels of each
   whole cell, cells tiling the image from its top-left corner (pixels past
   the last whole cell are ignored);
4. blocks of ``cells_per_block`` cells at a stride of one cell, each
   normalised (``L1``, ``L1-sqrt``, ``L2`` or ``L2-Hys``: L2, clip at 0.2, L2
   again; ``ε = 1e-5``);
5. the feature vector lists blocks row-major, and inside a block the cells
   row-major, each with its ``orientations`` bins:
   ``(n_blocks_row, n_blocks_col, block_rows, block_cols, orientations)``.

Speed: gradients, magnitudes and orientation bins are computed once; the
finest cells (gcd of the level sizes) are summed by one ``scatter_add``, and
each coarser level sums k × k cells of a finer one (exact: skimage's cells tile
from the corner) before dividing by its own cell area. Bins come from float32
arithmetic; the few pixels within 1e-4 bins of an edge are binned again in
float64 as skimage does, so every pixel lands in skimage's bin. Magnitudes and
histograms stay in the input's precision (float32 by default). CPU batches go
in chunks of about ``chunk_pixels`` pixels (a loop over chunks, not images) so
that the per-pixel temporaries stay in cache.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from fractions import Fraction

import torch
from torch import nn

from ..errors import ConfigError, ShapeError

__all__ = [
    "BLOCK_NORMS",
    "EPS",
    "SpatialPyramidHOG",
    "cell_sums",
    "hog",
    "hog_feature_dim",
    "image_gradients",
    "normalize_blocks",
    "orientation_bins",
    "pool_cell_sums",
]

BLOCK_NORMS = ("L1", "L1-sqrt", "L2", "L2-Hys")
EPS = 1e-5                   # skimage's ε of the block normalisation
_HYS_CLIP = 0.2              # L2-Hys clipping value
_CHUNK_PIXELS = 1 << 20      # ≈ 4 MiB per float32 per-pixel temporary
_RAD2DEG = 180.0 / math.pi   # the constant of numpy's rad2deg


# --------------------------------------------------------------------------- argument checks
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _pair(value, name: str) -> tuple[int, int]:
    """``value`` (int or pair of ints, all ≥ 1) as ``(rows, cols)``; ConfigError otherwise."""
    pair = (value, value) if _is_int(value) else value
    if not (isinstance(pair, Sequence) and len(pair) == 2 and all(_is_int(v) and v >= 1 for v in pair)):
        raise ConfigError(f"{name} must be an int ≥ 1 or a pair of them, got {value!r}")
    return tuple(pair)


def _check_orientations(orientations) -> int:
    if not (_is_int(orientations) and orientations >= 1):
        raise ConfigError(f"orientations must be an int ≥ 1, got {orientations!r}")
    return orientations


def _check_block_norm(block_norm) -> str:
    if block_norm not in BLOCK_NORMS:
        raise ConfigError(f"block_norm must be one of {BLOCK_NORMS}, got {block_norm!r}")
    return block_norm


def _as_images(images) -> torch.Tensor:
    """Checked images as a ``(B, C, H, W)`` view, C ∈ {1, 3}, dtype unchanged.

    Accepts ``(B, H, W)`` grayscale, ``(B, 1|3, H, W)`` or ``(B, H, W, 1|3)``,
    uint8 or floating point.
    """
    if not isinstance(images, torch.Tensor):
        raise ShapeError(f"images must be a torch.Tensor, got {type(images).__name__}")
    if images.dtype != torch.uint8 and not images.is_floating_point():
        raise ShapeError(f"images must be uint8 or floating point, got dtype {images.dtype}")
    shape = tuple(images.shape)
    if images.ndim == 3:
        return images.unsqueeze(1)
    if images.ndim == 4:
        first, last = shape[1] in (1, 3), shape[3] in (1, 3)
        if first and not last:
            return images
        if last and not first:
            return images.permute(0, 3, 1, 2)
        if first and last:
            raise ShapeError(f"images of shape {shape} are ambiguous: is the channel axis 1 or 3?")
    raise ShapeError("images must have shape (B, H, W) (grayscale), (B, 3, H, W) or (B, H, W, 3) "
                     f"(colour), got {shape}")


def _to_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 → float32 in [0, 1] (``/ 255``), float16/bfloat16 → float32, float32/64 kept."""
    if images.dtype == torch.uint8:
        return torch.div(images, 255.0)           # float32, as images.float() / 255
    if images.dtype in (torch.float32, torch.float64):
        return images
    return images.to(torch.float32)


# --------------------------------------------------------------------------- per-pixel stage
def _needs_grad(*tensors: torch.Tensor) -> bool:
    return torch.is_grad_enabled() and any(t.requires_grad for t in tensors)


def image_gradients(images: torch.Tensor, rows: int | None = None, cols: int | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Central differences ``[-1, 0, 1]`` along rows and columns, zero on the border (step 1).

    Args:
        images: ``(..., H, W)`` float intensities.
        rows, cols: keep only the top-left ``rows × cols`` pixels of the result
            (default ``H × W``); the differences still use the pixels beyond.

    Returns:
        ``(g_row, g_col)``, each ``(..., rows, cols)``, contiguous:
        ``g_row[i, j] = I[i+1, j] − I[i−1, j]`` for ``0 < i < H−1`` and 0 on the
        first and last image row; ``g_col`` likewise along columns (skimage's
        ``_hog_channel_gradient``).
    """
    height, width = images.shape[-2:]
    rows = height if rows is None else rows
    cols = width if cols is None else cols
    shape = (*images.shape[:-2], rows, cols)
    g_row, g_col = images.new_empty(shape), images.new_empty(shape)
    r1, c1 = min(rows, height - 1), min(cols, width - 1)     # interior: 1 … r1−1, 1 … c1−1
    for g in (g_row[..., :1, :], g_row[..., max(r1, 1):, :], g_col[..., :, :1], g_col[..., :, max(c1, 1):]):
        g.zero_()
    pairs = [(g_row[..., 1:r1, :], images[..., 2:r1 + 1, :cols], images[..., :r1 - 1, :cols]),
             (g_col[..., :, 1:c1], images[..., :rows, 2:c1 + 1], images[..., :rows, :c1 - 1])]
    for (out, ahead, behind), size in zip(pairs, (r1, c1), strict=True):
        if size <= 1:
            continue
        if _needs_grad(images):
            out.copy_(ahead - behind)
        else:
            torch.sub(ahead, behind, out=out)
    return g_row, g_col


def _dominant_channel(g_row: torch.Tensor, g_col: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(B, C, H, W)`` gradients → ``(B, H, W)``: per pixel the channel of largest magnitude.

    Magnitudes are compared after rounding to the gradients' dtype, as skimage's
    ``np.hypot`` rounds them (``torch.hypot`` agrees with it on every uint8-derived
    gradient pair tested), so exact and rounded ties pick the first channel, as
    ``argmax`` does: the channel is the last c with ``m_c > max(m_0 … m_(c−1))``
    (built from comparisons: ``argmax``/``where`` over channels are slow on CPU).
    """
    if g_row.shape[1] == 1:
        return g_row[:, 0], g_col[:, 0]
    with torch.no_grad():
        magnitude = torch.hypot(g_row.detach(), g_col.detach())
        best, choice = magnitude[:, 0], None
        for c in range(1, g_row.shape[1]):
            record = (magnitude[:, c] > best).long().mul_(c)
            choice = record if choice is None else torch.maximum(choice, record)
            best = torch.maximum(best, magnitude[:, c])
        choice = choice.unsqueeze(1)
    return g_row.gather(1, choice)[:, 0], g_col.gather(1, choice)[:, 0]


def _safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """``√x`` for x ≥ 0 with gradient 0 (not inf/NaN) at 0."""
    positive = x > 0
    return torch.where(positive, torch.where(positive, x, 1.0).sqrt(), 0.0)


def _magnitude(g_row: torch.Tensor, g_col: torch.Tensor) -> torch.Tensor:
    """``hypot(g_row, g_col)``; its gradient is 0 (not NaN) where both are 0."""
    if not _needs_grad(g_row, g_col):
        return torch.hypot(g_row, g_col)
    return _safe_sqrt(g_row.square() + g_col.square())


def _bin_edges(n: int) -> tuple[float, bool, torch.Tensor]:
    """skimage's bin width ``w = 180/n``, whether all edges ``w·i`` are exact (then the bin
    is ``floor(θ/w)``; n = 9: 0, 20, …, 180), and the float64 edges ``w·i``, i ≤ n, then +inf."""
    width = 180.0 / n
    products = [width * i for i in range(n + 1)]
    exact = Fraction(width) == Fraction(180, n) and \
        all(Fraction(p) == Fraction(width) * i for i, p in enumerate(products))
    return width, exact, torch.tensor([*products, math.inf], dtype=torch.float64)


def orientation_bins(g_row: torch.Tensor, g_col: torch.Tensor, orientations: int = 9) -> torch.Tensor:
    """Orientation bin of each pixel, as skimage's ``_hoghistogram`` assigns it (step 2).

    The float64 reference (the pyramid's float32 path re-bins near-edge pixels with it).

    Args:
        g_row, g_col: ``(...)`` gradients along rows and columns.
        orientations: number n of bins over ``[0°, 180°)``.

    Returns:
        ``(...)`` int64 bins in ``0 … n``: bin i holds ``b_i ≤ θ < b_(i+1)``,
        ``θ = deg(atan2(g_row, g_col)) mod 180``, ``b_i = (180/n)·i``, all in float64
        as skimage computes them; n marks a pixel in no bin (θ rounded to 180, or
        ``θ ≥ b_n`` where ``b_n < 180``), which skimage skips. Piecewise constant.
    """
    width, exact, edges = _bin_edges(orientations)
    with torch.no_grad():
        theta = torch.atan2(g_row.detach().double(), g_col.detach().double())
        theta.mul_(_RAD2DEG).remainder_(180.0)
        if exact:
            return theta.div_(width).long()
        edges = edges.to(theta.device)
        k = theta.div(width).long().clamp_(0, orientations - 1)
        return k - (theta < edges[k]).long() + (theta >= edges[k + 1]).long()


def _cell_slots(shape: tuple[int, int], cell: tuple[int, int], slots: int, device) -> torch.Tensor:
    """``(ny·r, nx·c)`` int64: ``slots ×`` the row-major index of the cell holding each pixel."""
    (ny, nx), (r, c) = shape, cell
    rows = torch.arange(ny * r, device=device) // r
    cols = torch.arange(nx * c, device=device) // c
    return (rows[:, None] * nx + cols[None, :]) * slots


def _scatter_cells(magnitude: torch.Tensor, index: torch.Tensor, n_cells: tuple[int, int],
                   slots: int) -> torch.Tensor:
    """``(B, h, w)`` votes into ``(B, ny, nx, slots)`` at the flat ``index`` ``(B, h, w)``."""
    batch = magnitude.shape[0]
    sums = magnitude.new_zeros(batch, n_cells[0] * n_cells[1] * slots)
    sums = sums.scatter_add(1, index.reshape(batch, -1), magnitude.reshape(batch, -1))
    return sums.view(batch, n_cells[0], n_cells[1], slots)


def cell_sums(magnitude: torch.Tensor, bins: torch.Tensor, pixels_per_cell, orientations: int = 9
              ) -> torch.Tensor:
    """Sum of the gradient magnitudes per whole cell and orientation bin (step 3, before the mean).

    Args:
        magnitude: ``(B, H, W)`` gradient magnitudes.
        bins: ``(B, H, W)`` int64 bins from :func:`orientation_bins` (value n: no bin).
        pixels_per_cell: ``(r, c)`` or an int.
        orientations: n.

    Returns:
        ``(B, H // r, W // c, n)``; pixels past the last whole cell are ignored.
        Differentiable w.r.t. ``magnitude``.
    """
    r, c = _pair(pixels_per_cell, "pixels_per_cell")
    _, height, width = magnitude.shape
    ny, nx = height // r, width // c
    slots = orientations + 1                     # the extra slot collects "no bin"
    index = bins[:, : ny * r, : nx * c] + _cell_slots((ny, nx), (r, c), slots, magnitude.device)
    return _scatter_cells(magnitude[:, : ny * r, : nx * c], index, (ny, nx), slots)[..., :orientations]


_NEAR_EDGE = 1e-4   # pixels this close to a bin edge (in bins) are binned again in float64
_FLOAT_INDEX_LIMIT = 1 << 24   # scatter indices below this are formed in float32 (exact)


def _nonzero_bool(mask: torch.Tensor) -> torch.Tensor:
    """Flat indices of the True entries of a bool tensor; for sparse masks on CPU, this
    scans 8 entries at a time as int64 words (``torch.nonzero`` costs ~3–10 ns per entry)."""
    flat = mask.reshape(-1)
    size = flat.numel()
    head = size - size % 8
    if flat.device.type != "cpu" or head == 0 or flat.storage_offset() % 8:
        return flat.nonzero().squeeze(1)
    words = flat[:head].view(torch.int64).nonzero().squeeze(1)
    found = (words[:, None] * 8 + torch.arange(8, device=flat.device)).reshape(-1)
    found = found[flat[found]]
    if head < size:
        found = torch.cat([found, flat[head:].nonzero().squeeze(1) + head])
    return found


def _base_cell_sums(g_row: torch.Tensor, g_col: torch.Tensor, cell: tuple[int, int],
                    orientations: int) -> torch.Tensor:
    """Cell sums ``(B, ny, nx, n)`` of contiguous ``(B, ny·r, nx·c)`` gradients (steps 2–3), fast.

    float32: since θ is taken mod 180°, ``θ/180 · n ≡ t = n/π · atan(g_row / g_col)``
    (mod n) and the bin is ``floor(t) mod n``, all in float32. Its error is
    below 1e-5 bins, so every pixel within ``_NEAR_EDGE`` of a bin edge (this
    covers skimage's rounded edges and its "no bin" cases) is binned again with
    the float64 :func:`orientation_bins` — except where ``g_row == 0``: θ is
    then exactly 0° (or 180°), bin 0, and ``t = ±0`` already gives it. So the
    bins are exactly skimage's. Each cell gets 2n + 1 slots: ``floor(t) + n``
    (folded mod n afterwards) and 2n for "no bin". float64 gradients use
    :func:`orientation_bins` directly.
    """
    n = orientations
    _, height, width = g_row.shape
    n_cells = (height // cell[0], width // cell[1])
    if g_row.dtype == torch.float64:
        return cell_sums(_magnitude(g_row, g_col), orientation_bins(g_row, g_col, n), cell, n)
    if _needs_grad(g_row, g_col):
        magnitude = _magnitude(g_row, g_col)
    else:   # √(g_row² + g_col²) within 1.5 ulp, three times faster than hypot on CPU
        magnitude = torch.addcmul(g_row * g_row, g_col, g_col).sqrt_()
    slots = 2 * n + 1
    cell_slot = _cell_slots(n_cells, cell, slots, g_row.device)
    with torch.no_grad():
        gr, gc = g_row.detach().reshape(-1), g_col.detach().reshape(-1)
        t = torch.div(g_row.detach(), g_col.detach())
        t = t.nan_to_num_(nan=0.0, posinf=math.inf, neginf=-math.inf).atan_().mul_(n / math.pi)
        whole = t.floor()                                          # in −⌈n/2⌉ … ⌊n/2⌋
        frac = t.sub_(whole)
        if n_cells[0] * n_cells[1] * slots < _FLOAT_INDEX_LIMIT:   # exact in float32
            index = whole.add_(cell_slot.to(whole.dtype) + n).long().view(-1)
        else:
            index = whole.long().add_(cell_slot + n).view(-1)
        near = torch.addcmul(frac, frac, frac, value=-1) < _NEAR_EDGE * (1 - _NEAR_EDGE)
        # f(1 − f) < δ(1 − δ)  ⇔  frac(t) = f < δ or f > 1 − δ
        p = _nonzero_bool(near)
        if p.numel():
            p = p[gr[p] != 0]
        if p.numel():
            exact = orientation_bins(gr[p], gc[p], n)
            slot = torch.where(exact == n, slots - 1, exact + n)
            index[p] = cell_slot.view(-1)[p % cell_slot.numel()] + slot
    sums = _scatter_cells(magnitude, index, n_cells, slots)
    return sums[..., :n] + sums[..., n:2 * n]


def pool_cell_sums(sums: torch.Tensor, factor) -> torch.Tensor:
    """Sums over ``fr × fc`` groups of cells: the cell sums of ``fr × fc`` times larger cells.

    ``sums`` ``(B, ny, nx, n)`` of ``r × c``-pixel cells → ``(B, ny // fr, nx // fc, n)``
    of ``(fr·r) × (fc·c)``-pixel cells (exact: both tile from the top-left corner).
    """
    fr, fc = _pair(factor, "factor")
    batch, ny, nx, n = sums.shape
    my, mx = ny // fr, nx // fc
    rows = sums[:, 0:my * fr:fr]
    for i in range(1, fr):                       # a few strided adds: faster than a 6-D sum
        rows = rows + sums[:, i:my * fr:fr]
    pooled = rows[:, :, 0:mx * fc:fc]
    for j in range(1, fc):
        pooled = pooled + rows[:, :, j:mx * fc:fc]
    return pooled if fr * fc > 1 else pooled.clone()


def normalize_blocks(histograms: torch.Tensor, cells_per_block=(2, 2), block_norm: str = "L2-Hys",
                     eps: float = EPS, out: torch.Tensor | None = None) -> torch.Tensor:
    """Overlapping blocks of cells, each normalised (steps 4 and 5).

    Args:
        histograms: ``(B, ny, nx, n)`` cell histograms (means over the cell).
        cells_per_block: ``(br, bc)`` or an int; blocks step by one cell.
        block_norm: ``"L1"`` (v / (‖v‖₁ + ε)), ``"L1-sqrt"`` (its square root),
            ``"L2"`` (v / √(‖v‖² + ε²)) or ``"L2-Hys"`` (L2, clip at 0.2, L2).
        eps: ε.
        out: optional ``(B, d)`` tensor (rows may be strided) to write into
            (no autograd then).

    Returns:
        ``(B, d)``, ``d = nbr · nbc · br · bc · n`` with ``nbr = ny − br + 1``,
        ``nbc = nx − bc + 1``, in skimage's order
        ``(block row, block col, cell row in block, cell col in block, bin)``.
        Finite, with finite gradients, for all-zero blocks.
    """
    br, bc = _pair(cells_per_block, "cells_per_block")
    _check_block_norm(block_norm)
    batch, ny, nx, n = histograms.shape
    if ny < br or nx < bc:
        raise ShapeError(f"{ny}×{nx} cells are fewer than one {br}×{bc}-cell block")
    nbr, nbc = ny - br + 1, nx - bc + 1
    blocks = histograms.unfold(1, br, 1).unfold(2, bc, 1).permute(0, 1, 2, 4, 5, 3)
    in_place = out is not None or not _needs_grad(histograms)
    if out is not None:
        if _needs_grad(histograms):
            raise ConfigError("normalize_blocks(out=...) does not support autograd")
        out.view(batch, nbr, nbc, br, bc, n).copy_(blocks)
        v = out.view(batch, nbr * nbc, br * bc * n)
    else:
        v = blocks.reshape(batch, nbr * nbc, br * bc * n)
        if in_place and v._is_view():             # 1×1 blocks: never scale the caller's tensor
            v = v.clone()

    def scale(v: torch.Tensor, norm: torch.Tensor) -> torch.Tensor:
        return v.div_(norm) if in_place else v / norm

    if block_norm in ("L1", "L1-sqrt"):
        v = scale(v, v.abs().sum(-1, keepdim=True).add_(eps))
        if block_norm == "L1-sqrt":
            v = v.sqrt_() if in_place else _safe_sqrt(v)
    else:
        v = scale(v, _l2_with_eps(v, eps))
        if block_norm == "L2-Hys":
            v = v.clamp_max_(_HYS_CLIP) if in_place else v.clamp_max(_HYS_CLIP)
            v = scale(v, _l2_with_eps(v, eps))
    return out if out is not None else v.reshape(batch, -1)


def _l2_with_eps(v: torch.Tensor, eps: float) -> torch.Tensor:
    """``√(‖v‖² + ε²)`` over the last axis, keepdim; gradient finite at v = 0."""
    if _needs_grad(v):
        return (v.square().sum(-1, keepdim=True) + eps * eps).sqrt()
    return torch.linalg.vector_norm(v, dim=-1, keepdim=True).square_().add_(eps * eps).sqrt_()


# --------------------------------------------------------------------------- levels
def hog_feature_dim(height: int, width: int, pixels_per_cell=(8, 8), cells_per_block=(2, 2),
                    orientations: int = 9) -> int:
    """Length of one HOG level's feature vector for an ``height × width`` image.

    Raises ShapeError if the image holds fewer than ``cells_per_block`` whole cells.
    """
    r, c = _pair(pixels_per_cell, "pixels_per_cell")
    br, bc = _pair(cells_per_block, "cells_per_block")
    _check_level_fits(height, width, (r, c), (br, bc))
    return (height // r - br + 1) * (width // c - bc + 1) * br * bc * orientations


def _check_level_fits(height: int, width: int, cell: tuple[int, int], block: tuple[int, int],
                      error=ShapeError) -> None:
    if height // cell[0] < block[0] or width // cell[1] < block[1]:
        raise error(
            f"a {height}×{width} image is too small for HOG cells of {cell[0]}×{cell[1]} pixels "
            f"with {block[0]}×{block[1]}-cell blocks: that level needs at least "
            f"{cell[0] * block[0]}×{cell[1] * block[1]} pixels (rows × cols)")


def _plan(cells: Sequence[tuple[int, int]]) -> tuple[tuple[int, int], list[tuple[int, int, int]]]:
    """Finest cell and, per level (by increasing area), ``(level, source, fr, fc)``.

    ``source`` is −1 for the finest cells (the gcd of the sizes per axis) or the
    index of the largest smaller level whose cells tile this level's cells;
    ``(fr, fc)`` is the size ratio per axis.
    """
    base = (math.gcd(*[c[0] for c in cells]), math.gcd(*[c[1] for c in cells]))
    order = sorted(range(len(cells)), key=lambda i: (cells[i][0] * cells[i][1], i))
    steps = []
    for pos, i in enumerate(order):
        source, src_cell = -1, base
        for j in order[:pos]:
            cj = cells[j]
            if cells[i][0] % cj[0] == 0 and cells[i][1] % cj[1] == 0 and \
                    cj[0] * cj[1] > src_cell[0] * src_cell[1]:
                source, src_cell = j, cj
        steps.append((i, source, cells[i][0] // src_cell[0], cells[i][1] // src_cell[1]))
    return base, steps


def _pyramid(x: torch.Tensor, cells: Sequence[tuple[int, int]], cells_per_block: tuple[int, int],
             orientations: int, block_norm: str, chunk_pixels: int | None) -> torch.Tensor:
    """HOG of every level of ``x`` ``(B, C, H, W)`` (uint8 or float), concatenated in ``cells`` order."""
    batch, _, height, width = x.shape
    dims = [hog_feature_dim(height, width, cell, cells_per_block, orientations) for cell in cells]
    base, steps = _plan(cells)
    dtype = torch.float64 if x.dtype == torch.float64 else torch.float32
    if batch == 0:
        return x.new_zeros(0, sum(dims), dtype=dtype)
    rows, cols = height // base[0] * base[0], width // base[1] * base[1]
    offsets = [sum(dims[:i]) for i in range(len(dims))]
    grad = _needs_grad(x)
    result = None if grad else x.new_empty(batch, sum(dims), dtype=dtype)

    def features(chunk: torch.Tensor, out: torch.Tensor | None) -> torch.Tensor | None:
        g_row, g_col = _dominant_channel(*image_gradients(_to_float(chunk), rows, cols))
        sums = {-1: _base_cell_sums(g_row, g_col, base, orientations)}
        parts = [None] * len(cells)
        for level, source, fr, fc in steps:
            sums[level] = pool_cell_sums(sums[source], (fr, fc)) if (fr, fc) != (1, 1) \
                else sums[source]
            hist = sums[level] / (cells[level][0] * cells[level][1])
            target = None if out is None else out[:, offsets[level]:offsets[level] + dims[level]]
            parts[level] = normalize_blocks(hist, cells_per_block, block_norm, out=target)
        return None if out is not None else torch.cat(parts, dim=1)

    step = batch
    if chunk_pixels is not None and x.device.type == "cpu":
        step = max(1, chunk_pixels // (height * width))
    if grad:
        return torch.cat([features(x[i:i + step], None) for i in range(0, batch, step)], dim=0)
    for i in range(0, batch, step):
        features(x[i:i + step], result[i:i + step])
    return result


def hog(images: torch.Tensor, pixels_per_cell=(8, 8), cells_per_block=(2, 2), orientations: int = 9,
        block_norm: str = "L2-Hys") -> torch.Tensor:
    """One HOG level of a batch (§6.3.2): per image ``skimage.feature.hog(image, orientations,
    pixels_per_cell, cells_per_block, block_norm, feature_vector=True)`` (``channel_axis=-1``
    for colour); the steps are in the module docstring.

    Args:
        images: ``(B, H, W)`` grayscale or ``(B, 3, H, W)`` / ``(B, H, W, 3)``
            colour; float (float32 or float64, nominally in ``[0, 1]``) or uint8
            (divided by 255).
        pixels_per_cell: ``(r, c)`` pixels per cell, or an int.
        cells_per_block: ``(br, bc)`` cells per block, or an int.
        orientations: number of unsigned orientation bins over 0°–180°.
        block_norm: ``"L1"``, ``"L1-sqrt"``, ``"L2"`` or ``"L2-Hys"``.

    Returns:
        ``(B, d)`` features, float64 for float64 images and float32 otherwise,
        ``d = (H//r − br + 1)(W//c − bc + 1)·br·bc·orientations``.

    Raises:
        ShapeError: bad shape or dtype, or fewer than ``cells_per_block`` whole cells.
        ConfigError: bad parameters.
    """
    cell = _pair(pixels_per_cell, "pixels_per_cell")
    block = _pair(cells_per_block, "cells_per_block")
    x = _as_images(images)
    return _pyramid(x, [cell], block, _check_orientations(orientations),
                    _check_block_norm(block_norm), _CHUNK_PIXELS)


class SpatialPyramidHOG(nn.Module):
    """Spatial-pyramid HOG: the HOG of each cell size, concatenated (§6.3.2, §6.7.1).

    The thesis' features r ∈ R^d are "spatially localized HOG over increasing
    cells of sizes 8, 16, 32 and 64 pixels". Each level equals
    ``skimage.feature.hog`` with ``pixels_per_cell=(s, s)`` (see :func:`hog`);
    gradients and orientation bins are computed once and coarser cells pool
    finer ones.

    Args:
        cells: cell sizes in pixels, each an int (square) or ``(rows, cols)``;
            the output concatenates the levels in this order.
        orientations: unsigned orientation bins over 0°–180°.
        cells_per_block: ``(br, bc)`` cells per normalisation block (an int for square).
        block_norm: ``"L1"``, ``"L1-sqrt"``, ``"L2"`` or ``"L2-Hys"``.
        image_size: optional ``(H, W)``; then every level is checked to fit at
            construction (ConfigError otherwise) and ``forward`` only accepts
            that size.
        chunk_pixels: on CPU, images are processed in chunks of about this
            many pixels (cache blocking; ``None``: the whole batch at once).

    No parameters or buffers (the float64 bin edges are made per call): the
    result's precision follows the input (float64 stays float64, all else float32).
    """

    def __init__(self, cells: Sequence = (8, 16, 32, 64), orientations: int = 9,
                 cells_per_block=(2, 2), block_norm: str = "L2-Hys", image_size=None, *,
                 chunk_pixels: int | None = _CHUNK_PIXELS):
        super().__init__()
        if isinstance(cells, (int, str)) or not isinstance(cells, Sequence) or len(cells) == 0:
            raise ConfigError(f"cells must be a non-empty sequence of cell sizes, got {cells!r}")
        self.cells = tuple(_pair(c, "cells") for c in cells)
        if len(set(self.cells)) != len(self.cells):
            raise ConfigError(f"cells has repeated sizes: {cells!r}")
        self.orientations = _check_orientations(orientations)
        self.cells_per_block = _pair(cells_per_block, "cells_per_block")
        self.block_norm = _check_block_norm(block_norm)
        if chunk_pixels is not None and (isinstance(chunk_pixels, bool) or
                                         not isinstance(chunk_pixels, int) or chunk_pixels < 1):
            raise ConfigError(f"chunk_pixels must be a positive int or None, got {chunk_pixels!r}")
        self.chunk_pixels = chunk_pixels
        self.image_size = None if image_size is None else _pair(image_size, "image_size")
        if self.image_size is not None:
            for cell in self.cells:
                _check_level_fits(*self.image_size, cell, self.cells_per_block, error=ConfigError)

    def level_dims(self, height: int | None = None, width: int | None = None) -> list[int]:
        """Feature length of each level (``cells`` order) for ``height × width`` images
        (default ``image_size``); ShapeError if a level does not fit."""
        height, width = self._size(height, width)
        return [hog_feature_dim(height, width, cell, self.cells_per_block, self.orientations)
                for cell in self.cells]

    def feature_dim(self, height: int | None = None, width: int | None = None) -> int:
        """Length d of the pyramid's feature vector for ``height × width`` images (default ``image_size``)."""
        return sum(self.level_dims(height, width))

    def _size(self, height, width) -> tuple[int, int]:
        if height is None and width is None:
            if self.image_size is None:
                raise ShapeError("feature_dim needs (height, width): no image_size was given")
            return self.image_size
        if height is None or width is None:
            raise ShapeError("give both height and width")
        return int(height), int(width)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Spatial-pyramid HOG of a batch.

        Args:
            images: ``(B, H, W)`` grayscale or ``(B, 3, H, W)`` / ``(B, H, W, 3)``
                colour, float (nominally in ``[0, 1]``) or uint8 (divided by 255).

        Returns:
            ``(B, d)`` features, d = :meth:`feature_dim`, float64 for float64
            images and float32 otherwise; differentiable w.r.t. float images
            (orientation bins are piecewise constant and pass no gradient).

        Raises:
            ShapeError: bad shape or dtype, a level that does not fit, or a size
                other than ``image_size``.
        """
        x = _as_images(images)
        size = tuple(x.shape[-2:])
        if self.image_size is not None and size != self.image_size:
            raise ShapeError(f"this SpatialPyramidHOG was built for {self.image_size[0]}×"
                             f"{self.image_size[1]} images, got {size[0]}×{size[1]}")
        return _pyramid(x, self.cells, self.cells_per_block, self.orientations, self.block_norm,
                        self.chunk_pixels)

    def extra_repr(self) -> str:
        cells = ", ".join(f"{r}×{c}" for r, c in self.cells)
        return (f"cells=({cells}), orientations={self.orientations}, "
                f"cells_per_block={self.cells_per_block}, block_norm={self.block_norm!r}, "
                f"image_size={self.image_size}")
