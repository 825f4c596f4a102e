"""Rendering-free silhouette and appearance likelihoods over particles (thesis §2.4.1, §5.4.4).

The appearance term lives in :mod:`.appearance` (:class:`AppearanceCost`, re-exported here).

The sampling tracker (ch. 5, Eq. 5.36) scores thousands of pose hypotheses per
frame, so nothing here rasterises the body. :class:`SilhouetteCost` is the
bidirectional silhouette term the thesis recommends after Eq. (2.66):

* **model → image** (Eq. 2.66): surface samples of the posed body are
  projected into every camera and looked up in the truncated distance
  transform ``min(D, τ)/τ`` of the observed silhouette (``D`` = distance to the
  nearest foreground pixel, 0 inside). Its (weighted) mean over the
  samples is 0 when the whole model projects inside the silhouette.
* **image → model**: the observed foreground pixels (or
  :func:`~.mask_points.silhouette_samples` of them) are binned once per frame
  into coarse cells of ``cell`` px; per (particle, camera) the projected
  model points are splatted into that occupancy grid and the term is the
  share of foreground pixels whose cell holds no model point, averaged over
  ``levels`` dilations of the grid (level ``l`` counts a pixel as explained
  when a model point lies within ``l`` cells). This is a truncated chessboard
  distance from each observed pixel to the projected model, in cell units,
  normalised to [0, 1]. No nearest-neighbour search: one scatter per model
  point and one gather per observed cell. It is piecewise constant in the
  pose but averaged over ~10³ cells and several cameras its steps are
  ~10⁻³, below the annealing noise; the gradient comes from the first term.

The cost is ``w₀ E_model→image + w₁ E_image→model`` (weights normalised to sum
1) averaged over the cameras whose silhouette is not empty, in ``[0, 1]``.

Speed: particles are the innermost axis of every tensor. Samples come in
*blocks* of ``k`` points moving with one bone (or one blend of bones, linear
blend skinning, Eq. 2.60); per (particle, camera, block) only the block centre
is projected exactly (Eq. 3.4) and the projection is linearised around it,
``u(d) ≈ u_c + (M₀ − u_c M₂) d / z_c`` (the exact Jacobian of the perspective
division; second-order error ``≈ f r²/z²``: for the default ~25 blocks on
both benchmark rigs 0.05 px on average, 0.3 px at the 99th percentile, 0.6
px at most). One batched GEMM then gives all ``grid_sample``
coordinates, and one nearest lookup in a map storing ``cell id + ½·min(D, τ)/τ``
gives the distance (fraction) and the occupancy cell (integer part).
Forward kinematics use the same layout
(:meth:`~posenet_hybrid.body.kinematics.KinematicChain.bone_transforms_batch_last`).

Under autograd the model → image term uses bilinear lookups in the plain
distance map (differentiable w.r.t. ``x``); the image → model term is then
only a value (zero gradient).

Backends: without gradients, on CPU float32/float64, the default ``backend="auto"``
runs a compiled C++ op (:mod:`.silhouette_compiled`, built on first use by
:func:`posenet_hybrid._ext.load`) that does all of the above, kinematics included,
per particle in one call, parallel over particles; ``"eager"`` is the torch path
(the reference the compiled one is tested equal to). Poses that require
gradients always take the eager path.
"""

from __future__ import annotations

import copy
import logging
import math
import warnings

import torch
import torch.nn.functional as F
from torch import nn

from .. import _ext
from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh, SurfaceSamples
from ..body.pose import pose_batch
from ..body.skeleton import Skeleton
from ..errors import ConfigError, PosenetWarning, ShapeError
from ..geometry.camera import CameraRig
from . import silhouette_compiled
from .appearance import AppearanceCost
from .blocks import SampleBlocks, blocks_from_samples, make_sample_blocks, rigid_groups
from .mask_points import foreground_samples
from .silhouettes import distance_transform

__all__ = ["SampleBlocks", "rigid_groups", "make_sample_blocks", "blocks_from_samples",
           "SilhouetteCost", "AppearanceCost", "BACKENDS"]

log = logging.getLogger(__name__)

#: evaluation paths of :class:`SilhouetteCost` (``"auto"``: compiled where it builds and applies)
BACKENDS = ("auto", "eager", "compiled")


def _frame_maps(masks: torch.Tensor, rig: CameraRig, tau: float, cell: int, levels: int,
                n_observed: int | None, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Lookup maps, normalised projections and observed cells of one frame (module docstring).

    Every camera gets a region of interest (ROI) of one common size ``Hr × Wr``
    around its silhouette, ``margin ≥ max(τ, (levels+1)·cell)`` px wider on
    each side: everything outside it has the saturated distance ``τ`` and is
    more than ``levels`` cells from any observed pixel.
    """
    C, H, W = masks.shape
    m = int(math.ceil(max(tau, (levels + 1) * cell))) + 2
    valid = masks.reshape(C, -1).any(1)
    if not bool(valid.any()):
        raise ShapeError("no camera has a foreground pixel: the silhouette cost is undefined")
    boxes, fgs = [], [torch.nonzero(masks[c]) for c in range(C)]     # (F, 2) rows (y, x)
    for c in range(C):
        lo, hi = (fgs[c].amin(0).tolist(), fgs[c].amax(0).tolist()) if valid[c] else (
            [H // 2, W // 2], [H // 2, W // 2])
        boxes.append((lo[0], hi[0], lo[1], hi[1]))
    Hr = max(b[1] - b[0] for b in boxes) + 1 + 2 * m
    Wr = max(b[3] - b[2] for b in boxes) + 1 + 2 * m
    Hc, Wc = -(-Hr // cell), -(-Wr // cell)
    NC = (Hc + 2) * (Wc + 2)                     # cells per camera, with a border ring
    if C * NC >= 1 << 17:
        raise ShapeError(f"{C * NC} occupancy cells do not fit the map encoding; use a larger cell")
    local = ((torch.arange(Hr)[:, None] // cell + 1) * (Wc + 2)
             + torch.arange(Wr)[None, :] // cell + 1).double()
    window = torch.zeros(C, Hr, Wr, dtype=torch.bool)          # each camera's mask in its ROI
    P_all = rig.projection_matrices.detach().cpu().double()
    proj, roi, obs_ids, obs_w = [], [], [], []
    for c, (y_lo, y_hi, x_lo, x_hi) in enumerate(boxes):
        y0 = y_lo - m - (Hr - (y_hi - y_lo + 1 + 2 * m)) // 2     # ROI origin (image pixels)
        x0 = x_lo - m - (Wr - (x_hi - x_lo + 1 + 2 * m)) // 2
        cy, cx = slice(max(0, y0), min(H, y0 + Hr)), slice(max(0, x0), min(W, x0 + Wr))
        window[c, cy.start - y0:cy.stop - y0, cx.start - x0:cx.stop - x0] = masks[c, cy, cx]
        N = torch.tensor([[2 / (Wr - 1), 0, -2 * x0 / (Wr - 1) - 1],
                          [0, 2 / (Hr - 1), -2 * y0 / (Hr - 1) - 1], [0, 0, 1]], dtype=torch.float64)
        proj.append(N @ P_all[c])
        roi.append([x0, y0])
        if n_observed is None:
            ys, xs = fgs[c].unbind(1)
        else:
            smp = foreground_samples(fgs[c], int(n_observed), generator, torch.float64).long()
            xs, ys = smp[:, 0], smp[:, 1]
        cnt = torch.bincount(((ys - y0) // cell + 1) * (Wc + 2) + (xs - x0) // cell + 1,
                             minlength=NC)
        keep = torch.nonzero(cnt).squeeze(1)
        obs_ids.append(keep + c * NC)
        obs_w.append(cnt[keep].double() / cnt.sum().clamp_min(1))
    M = max(1, max(len(i) for i in obs_ids))
    obs = torch.zeros(C, M, dtype=torch.long)                          # padding: cell 0 (empty)
    w = torch.zeros(C, M, dtype=torch.float64)
    for c in range(C):
        obs[c, :len(obs_ids[c])], w[c, :len(obs_ids[c])] = obs_ids[c], obs_w[c]
    # exact EDT of the ROI windows only (each holds all of its camera's foreground: the same
    # distances as over the whole image, up to OpenCV's float32 rounding; half the time of
    # the padded image's); float32 lets it run through OpenCV on the CPU (~100× faster than
    # the torch algorithm here); a camera without foreground gets Hr + Wr > τ, i.e. 1 everywhere
    dist = distance_transform(window, dtype=torch.float32).double().clamp_max(tau) / tau
    code = local + torch.arange(C, dtype=torch.float64)[:, None, None] * NC + 0.5 * dist
    return {"code": code[:, None], "dist": dist[:, None], "proj": torch.stack(proj),
            "obs": obs.reshape(-1), "obs_w": w, "cam_w": valid.double() / valid.sum(),
            "roi": torch.tensor(roi, dtype=torch.float64), "shape": torch.tensor([Hc, Wc, Hr, Wr])}


# --------------------------------------------------------------------------- the cost
class SilhouetteCost(nn.Module):
    """Rendering-free bidirectional silhouette cost of pose particles (Eq. 2.66, §5.4.4).

    See the module docstring for the two terms and the evaluation scheme.

    Args:
        body: a :class:`~posenet_hybrid.body.mesh.BodyMesh` (samples drawn from
            its surface), or ``(skeleton_or_chain, samples)`` with ``samples`` a
            :class:`SampleBlocks`, a :class:`~posenet_hybrid.body.mesh.SurfaceSamples`
            or ``(points (N, 3), bone_index (N,))`` rest-pose samples (rigid).
        rig: the :class:`~posenet_hybrid.geometry.camera.CameraRig` (``C`` cameras).
        masks: ``(C, H, W)`` observed silhouettes (bool, or > 0.5 is foreground).
        n_samples: surface samples per camera (about; rounded to whole blocks).
        block_size: samples per block ``k`` (default ``n_samples / 25``: about 25 blocks
            of at most ~19 cm radius whatever ``n_samples``).
        skinning: blocks follow linear blend skinning (Eq. 2.60), as the
            synthetic benchmark renders; else rigid bones (Eq. 2.50).
        tau: distance (px) at which the model → image term saturates.
        cell: occupancy cell size (px) of the image → model term.
        levels: dilation levels of the image → model term (≥ 1).
        weights: ``(w_model→image, w_image→model)``, normalised to sum 1.
        n_observed: observed silhouette samples per camera
            (:func:`~.mask_points.silhouette_samples`); ``None``: every foreground pixel.
        splat: samples per block splatted into the occupancy grid.
        chunk_samples: projected samples per chunk of the eager path (sets the particles
            per chunk).
        seed: seeds the surface and silhouette sampling.
        backend: ``"auto"`` (default: the compiled C++ op for CPU float32/float64 poses
            without gradients, when it builds; else eager), ``"eager"`` (torch ops only) or
            ``"compiled"`` (as auto, but a one-line warning when the compiled op cannot
            run). Whichever path runs, results agree within float rounding.

    ``forward(x (B, D)) -> (B,)`` in ``[0, 1]``; :meth:`terms` gives both terms
    per camera. :meth:`set_masks` swaps in the next frame's silhouettes.
    """

    def __init__(self, body, rig: CameraRig, masks, n_samples: int = 500, *,
                 block_size: int | None = None, skinning: bool = True, tau: float = 16.0, cell: int = 8,
                 levels: int = 2, weights=(0.7, 0.3), n_observed: int | None = None,
                 splat: int = 5, chunk_samples: int = 1 << 20, seed: int = 0,
                 backend: str = "auto"):
        super().__init__()
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.backend = backend
        self._tables: dict | None = None              # compiled-op tables (lazily built)
        self._said: set[str] = set()                  # path messages already given
        if not isinstance(rig, CameraRig):
            raise ShapeError(f"rig must be a CameraRig, got {type(rig).__name__}")
        if not (tau > 0 and int(cell) >= 1 and int(levels) >= 1 and int(splat) >= 1):
            raise ShapeError(f"need tau > 0, cell ≥ 1, levels ≥ 1, splat ≥ 1; got {tau}, {cell}, "
                             f"{levels}, {splat}")
        w = torch.as_tensor(weights, dtype=torch.float64)
        if w.shape != (2,) or bool((w < 0).any()) or float(w.sum()) <= 0:
            raise ShapeError(f"weights must be two non-negative numbers, not both 0, got {weights}")
        dtype = rig.K.dtype
        gen = torch.Generator().manual_seed(int(seed))
        block_size = max(4, round(n_samples / 25)) if block_size is None else int(block_size)
        if isinstance(body, BodyMesh):
            skeleton = body.skeleton
            blocks = make_sample_blocks(body, n_samples, block_size, skinning, gen)
        else:
            try:
                source, samples = body
            except (TypeError, ValueError):
                raise ShapeError("body must be a BodyMesh or a (skeleton or chain, samples) pair"
                                 ) from None
            skeleton = getattr(source, "skeleton", source)
            if not isinstance(skeleton, Skeleton):
                raise ShapeError(f"expected a Skeleton or KinematicChain, got {type(source).__name__}")
            if isinstance(samples, SampleBlocks):
                blocks = samples
            else:
                pts, bone = ((samples.points, samples.bone_index)
                             if isinstance(samples, SurfaceSamples) else samples)
                blocks = blocks_from_samples(pts, bone, skeleton.n_bones, block_size)
        self.skeleton = skeleton
        self.fk = KinematicChain(skeleton, dtype)
        self.blocks = blocks.to(dtype)
        self.rig = copy.deepcopy(rig)          # .to()/.double() must not change the caller's rig
        self.tau, self.cell, self.levels = float(tau), int(cell), int(levels)
        self.splat = min(int(splat), self.blocks.offsets.shape[1])
        self.n_observed = n_observed
        self.chunk_samples = int(chunk_samples)
        self.register_buffer("term_weights", (w / w.sum()).to(dtype))
        self._gen = gen
        self._ones = None
        self.set_masks(masks)

    @classmethod
    def from_sequence(cls, sequence, frame: int, body: BodyMesh | None = None, **kwargs
                      ) -> SilhouetteCost:
        """The cost of frame ``frame`` of a :class:`~posenet_hybrid.data.sequence.SyntheticSequence`.

        Uses the tracker's calibration ``sequence.cameras``, the frame's
        silhouettes and ``BodyMesh(sequence.skeleton)`` (the subject's body),
        with ``skinning`` as the sequence was rendered unless given.
        """
        if not -sequence.n_frames <= frame < sequence.n_frames:
            raise ShapeError(f"frame {frame} out of range for {sequence.n_frames} frames")
        body = BodyMesh(sequence.skeleton) if body is None else body
        kwargs.setdefault("skinning", bool(sequence.meta.get("body", {}).get("skinning", True)))
        return cls(body, sequence.cameras, sequence.silhouettes[frame], **kwargs)

    def set_masks(self, masks) -> None:
        """Use new observed silhouettes ``(C, H, W)`` (same rig), e.g. the next frame's."""
        m, C = torch.as_tensor(masks), len(self.rig)
        if m.shape != (C, self.rig.heights[0], self.rig.widths[0]) or len(set(self.rig.widths)) > 1:
            raise ShapeError(f"masks must have shape ({C}, {self.rig.heights[0]}, "
                             f"{self.rig.widths[0]}) (one image size), got {tuple(m.shape)}")
        if m.is_floating_point() and not bool(torch.isfinite(m).all()):
            raise ShapeError("masks have non-finite values")
        m = (m if m.dtype == torch.bool else m > 0.5).cpu()
        maps = _frame_maps(m, self.rig, self.tau, self.cell, self.levels, self.n_observed,
                           self._gen)
        dtype, dev = self.rig.K.dtype, self.rig.K.device
        Hc, Wc, self.roi_height, self.roi_width = (int(v) for v in maps.pop("shape"))
        self.grid_shape = (Hc, Wc)
        for name, t in maps.items():
            t = t.to(dev, dtype if t.is_floating_point() else t.dtype)
            if name in self._buffers:
                setattr(self, name, t)
            else:
                self.register_buffer(name, t)
        if self._tables is not None:
            self._tables.update(self._frame_tables())

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        self._tables = None                           # dtype/device changed: rebuild
        return self

    # ------------------------------------------------------------------ compiled path
    def _say(self, key: str, msg: str, warn: bool) -> None:
        """Say once per cost (per reason and kind) which path runs: a warning where the compiled
        path was asked for, else an info log line."""
        key = f"{key}:{warn}"
        if key not in self._said:
            self._said.add(key)
            if warn:
                warnings.warn(msg, PosenetWarning, stacklevel=4)
            else:
                log.info(msg)

    def _compiled(self, x: torch.Tensor):
        """The compiled op if it runs for poses ``x``, else ``None`` (eager), saying why once."""
        if self.backend == "eager" or (torch.is_grad_enabled() and x.requires_grad):
            return None
        explicit = self.backend == "compiled"
        if x.device.type != "cpu" or self.code.device.type != "cpu" or x.dtype not in (
                torch.float32, torch.float64):
            self._say("input", f"SilhouetteCost: no compiled path for {x.dtype} tensors on "
                      f"{x.device}; running the eager torch path", explicit)
            return None
        ops = _ext.load("silhouette_cost")           # warns once per process if it fails
        if ops is None:
            self._say("build", "SilhouetteCost: running the eager torch path (compiled op "
                      f"unavailable: {_ext.load_error('silhouette_cost')})", explicit)
            return None
        if self._tables is None:
            blocks = silhouette_compiled.block_tables(self.blocks)
            if blocks is None:
                self._say("blocks", "SilhouetteCost: sample offsets are not homogeneous; "
                          "running the eager torch path", explicit)
                return None
            self._tables = {**silhouette_compiled.kinematic_tables(self.fk), **blocks,
                            **self._frame_tables()}
        return ops.silhouette_terms

    def _frame_tables(self) -> dict:
        """The compiled op's tables that change with the masks (ROI projections, maps)."""
        return {"proj": self.proj.detach().cpu().double().contiguous(),
                **silhouette_compiled.map_tables(self.code, self.obs, self.obs_w, self.grid_shape)}

    # ------------------------------------------------------------------ evaluation
    def _block_transforms(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Block transforms ``(nblk, 3, 4, B)`` and posed block centres ``(nblk, 3, B)``."""
        G = self.fk.bone_transforms_batch_last(x)
        nb, B = G.shape[0], G.shape[-1]
        Gb = (self.blocks.blend @ G.reshape(nb, -1)).view(-1, 3, 4, B)
        c = self.blocks.centers[:, None, :3, None]
        Xc = (Gb[:, :, :3] * c).sum(2) + Gb[:, :, 3]
        return Gb, Xc

    def _grid(self, Gb: torch.Tensor, Xc: torch.Tensor) -> torch.Tensor:
        """``grid_sample`` coordinates ``(C, S, P, 2)`` of all samples (linearised projection)."""
        C, (nblk, k) = self.proj.shape[0], self.blocks.offsets.shape[:2]
        P = Gb.shape[-1]
        P3 = self.proj[:, :, :3].reshape(C * 3, 3)
        MR = (P3 @ Gb[:, :, :3].permute(1, 0, 2, 3).reshape(3, -1)).view(C, 3, nblk, 3, P)
        h = (P3 @ Xc.permute(1, 0, 2).reshape(3, -1)).view(C, 3, nblk, P) + self.proj[:, :, 3, None, None]
        ih = h[:, 2].clamp_min(0.05).reciprocal()
        uc, vc = h[:, 0] * ih, h[:, 1] * ih
        ihb = ih[:, :, None]
        if torch.is_grad_enabled() and Gb.requires_grad:
            a0 = torch.cat([MR[:, 0] * ihb - (uc * ih)[:, :, None] * MR[:, 2], uc[:, :, None]], 2)
            a1 = torch.cat([MR[:, 1] * ihb - (vc * ih)[:, :, None] * MR[:, 2], vc[:, :, None]], 2)
            A = torch.stack([a0, a1], -1)
        else:
            A = torch.empty(2, C, nblk, 4, P, dtype=Gb.dtype, device=Gb.device)
            for r, c in ((0, uc), (1, vc)):
                torch.mul(MR[:, r], ihb, out=A[r, :, :, :3])
                A[r, :, :, :3].addcmul_((c * ih)[:, :, None], MR[:, 2], value=-1)
                A[r, :, :, 3] = c
            A = torch.view_as_real(torch.complex(A[0], A[1]))           # interleave (u, v)
        return torch.matmul(self.blocks.offsets, A.view(C, nblk, 4, 2 * P)).view(C, nblk * k, P, 2)

    def _coverage(self, code: torch.Tensor) -> torch.Tensor:
        """Image → model term ``(C, P)`` from the looked-up codes ``(C, S, P)`` (no grad)."""
        C, S, P = code.shape
        nblk, k = self.blocks.offsets.shape[:2]
        Hc, Wc = self.grid_shape
        cells = code.view(C, nblk, k, P)[:, :, :self.splat].long().view(-1, P)
        if self._ones is None or self._ones.shape != cells.shape or self._ones.device != cells.device:
            self._ones = torch.ones(cells.shape, dtype=torch.uint8, device=code.device)
        occ = torch.zeros(C * (Hc + 2) * (Wc + 2), P, dtype=torch.uint8, device=code.device)
        occ.scatter_(0, cells, self._ones)
        count = occ.index_select(0, self.obs)
        o = occ.view(C, Hc + 2, Wc + 2, P)
        for _ in range(1, self.levels):
            row = torch.maximum(torch.maximum(o[:, :, :-2], o[:, :, 1:-1]), o[:, :, 2:])
            o = torch.zeros_like(o)
            torch.maximum(torch.maximum(row[:, :-2], row[:, 1:-1]), row[:, 2:],
                          out=o[:, 1:-1, 1:-1])
            count += o.view(-1, P).index_select(0, self.obs)
        covered = torch.bmm(self.obs_w[:, None], count.view(C, -1, P).to(code.dtype))[:, 0]
        return (1 - covered / self.levels).clamp_(0, 1)

    def _chunk_terms(self, Gb: torch.Tensor, Xc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        grid = self._grid(Gb, Xc)
        w = self.blocks.weights
        if torch.is_grad_enabled() and grid.requires_grad:
            d = F.grid_sample(self.dist, grid, mode="bilinear", padding_mode="border",
                              align_corners=True)[:, 0]
            m2i = torch.matmul(w, d)
            with torch.no_grad():
                code = F.grid_sample(self.code, grid.detach(), mode="nearest",
                                     padding_mode="border", align_corners=True)[:, 0]
                return m2i, self._coverage(code)
        code = F.grid_sample(self.code, grid, mode="nearest", padding_mode="border",
                             align_corners=True)[:, 0]
        return (2 * torch.matmul(w, torch.frac(code))).clamp_(0, 1), self._coverage(code)

    def _poses(self, x) -> torch.Tensor:
        return pose_batch(x, self.skeleton.pose_dim, self.proj.dtype)

    def project(self, x: torch.Tensor) -> torch.Tensor:
        """Pixels ``(B, C, S, 2)`` of all surface samples as the cost sees them (linearised
        projection of :meth:`_grid`), in image coordinates ``(u, v)``."""
        Gb, Xc = self._block_transforms(self._poses(x))
        g = self._grid(Gb, Xc).permute(2, 0, 1, 3)                             # (B, C, S, 2)
        size = torch.tensor([self.roi_width - 1, self.roi_height - 1], dtype=g.dtype,
                            device=g.device)
        return (g + 1) / 2 * size + self.roi[:, None]

    def terms(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-camera terms ``(model→image (B, C), image→model (B, C))``, each in ``[0, 1]``.

        Args:
            x: ``(B, D)`` poses (root twist, joint angles; Eq. 2.54), or ``(D,)``.
        """
        x = self._poses(x)
        op = self._compiled(x)
        if op is not None:
            return silhouette_compiled.silhouette_terms(op, x, self._tables, self.splat,
                                                        self.levels)
        B, C = x.shape[0], self.proj.shape[0]
        S = self.blocks.offsets.shape[0] * self.blocks.offsets.shape[1]
        P = max(1, self.chunk_samples // (C * S))
        Gb, Xc = self._block_transforms(x)
        parts = [self._chunk_terms(Gb[..., s:s + P], Xc[..., s:s + P]) for s in range(0, B, P)]
        m2i = torch.cat([p[0] for p in parts], 1).t()
        i2m = torch.cat([p[1] for p in parts], 1).t()
        return m2i, i2m

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Cost ``(B,)`` in ``[0, 1]`` of poses ``x (B, D)`` (0: both silhouettes agree)."""
        m2i, i2m = self.terms(x)
        wm, wi = self.term_weights
        return (wm * m2i + wi * i2m) @ self.cam_w
