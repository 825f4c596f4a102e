"""Per-part colour likelihood of pose particles, the appearance term ``E_app`` of Eq. (5.36).

Foreground model (§2.4.1, Eq. 2.63–2.64): one colour ``μ_b`` per bone, the
median of the reference image colours at the bone's visible surface samples in
the reference pose ("learnt from pixels where the model projects in an
initialization pose"). For a pose ``x`` every surface sample facing camera
``c`` (``n·(c − p) > 0``), in front of it and inside its image reads the
colour ``I`` there (bilinear) and scores ``ρ = p_B / (p_F + p_B)`` with
``p_F ∝ exp(−‖I − μ_b‖²/2σ²)`` and ``p_B ∝ exp(−‖I − B‖²/2σ_B²)`` (``B``: a
background image; without one ``p_B`` is the 3σ level ``exp(−4.5)``): the
likelihood ratio of Eq. (2.64) over the model's pixels, normalised to
``[0, 1]``. The cost is the mean ``ρ`` over the visible samples of each camera,
averaged over the cameras (a camera without a visible sample adds 0).
Self-occlusion by other parts is not modelled.

Evaluation is batched over particles. :meth:`AppearanceCost.set_images` turns each
new frame into per-part ratio maps ``ρ_{c,b}(pixel)`` (:meth:`AppearanceCost.ratio_maps`,
the thesis' Fig. 2.10 as a ratio; ``C · n_bones`` maps, stacked into one atlas image).
:meth:`AppearanceCost.forward` then takes, for all particles at once and particles last
in every tensor: one FK call (:meth:`~posenet_hybrid.body.kinematics.KinematicChain.
bone_transforms_batch_last`), one GEMM blending the bone transforms per sample (linear
blend skinning, Eq. 2.60, or one-hot rigid weights, Eq. 2.50), one GEMM projecting
all samples into all cameras (Eq. 3.4), one for the facing test, and one bilinear
``grid_sample`` of each sample's own part map in the atlas. ``ρ`` is thus interpolated
bilinearly between the four pixels around a projection (the ratio of the interpolated
colour is not the same thing; both are 0 … 1 and equal at pixel centres).
:meth:`AppearanceCost.reference` computes the same cost without maps or GEMMs: samples
posed by :meth:`~posenet_hybrid.body.mesh.BodyMesh.pose_samples`, projected by
:meth:`~posenet_hybrid.geometry.camera.CameraRig.project_with_depth`, ``ρ`` of the four
neighbouring pixels' colours weighted by hand — the reference the batched path is
tested equal to.

Poses ``x (B, D)``: root twist ``(v, ω)`` then joint angles (Eq. 2.54), metres and
radians; no quaternions here.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh
from ..body.pose import pose_batch
from ..errors import ShapeError
from ..geometry.camera import CameraRig

__all__ = ["AppearanceCost"]

#: log p_B without a background image: the foreground's 3σ level
LOG_PB_FLAT = -4.5


class AppearanceCost(nn.Module):
    """Per-part colour likelihood ratio of projected surface samples (Eq. 2.63–2.64, §5.4.4).

    See the module docstring.

    Args:
        body: the :class:`~posenet_hybrid.body.mesh.BodyMesh`; rig: the ``C`` cameras
            (:class:`~posenet_hybrid.geometry.camera.CameraRig`, one image size).
        images: ``(C, H, W, 3)`` colour frames (uint8, or floats in [0, 1]) of the frame scored.
        reference_pose: ``(D,)`` pose (root twist, joint angles; Eq. 2.54) seen in
            ``reference_images`` (default ``images``): the part colours are learnt there.
        background: optional ``(C, H, W, 3)`` background frames (per-pixel ``p_B``).
        n_samples: surface samples (area-weighted, :meth:`BodyMesh.surface_samples`).
        sigma, sigma_background: colour noise of ``p_F`` and ``p_B`` (in [0, 1] colour units,
            or chromaticity units).
        chromaticity: compare ``rgb / (r + g + b)`` (invariant to a global illumination gain,
            the outdoor suite's ±25 %).
        skinning: samples follow linear blend skinning (Eq. 2.60), else their bone rigidly.
        chunk_points: sample·camera reads per chunk of particles (bounds the memory).
        seed: seeds the surface samples.

    ``forward(x (B, D)) -> (B,)`` in ``[0, 1]`` (0: every visible sample has its part's
    colour); differentiable w.r.t. ``x`` (bilinear reads). :meth:`set_images` swaps in the
    next frame's colour images; the part colours stay those of the reference (the thesis
    learns them once, in the initialisation pose).
    """

    def __init__(self, body: BodyMesh, rig: CameraRig, images, reference_pose, *,
                 reference_images=None, background=None, n_samples: int = 1000,
                 sigma: float = 0.1, sigma_background: float = 0.1, chromaticity: bool = False,
                 skinning: bool = True, chunk_points: int = 1 << 20, seed: int = 0):
        super().__init__()
        if not isinstance(rig, CameraRig):
            raise ShapeError(f"rig must be a CameraRig, got {type(rig).__name__}")
        if len(set(rig.widths)) > 1 or len(set(rig.heights)) > 1:
            raise ShapeError("AppearanceCost needs one image size for all cameras")
        if not (sigma > 0 and sigma_background > 0 and int(n_samples) >= 1):
            raise ShapeError(f"need sigma > 0, sigma_background > 0, n_samples ≥ 1; got {sigma}, "
                             f"{sigma_background}, {n_samples}")
        self.body, self.rig = copy.deepcopy(body), copy.deepcopy(rig)
        self.skinning, self.chromaticity = bool(skinning), bool(chromaticity)
        self.sigma, self.sigma_bg = float(sigma), float(sigma_background)
        self.chunk_points = int(chunk_points)
        self.register_buffer("images", None)                                # (C, ch, H, W)
        self.register_buffer("atlas", None)                                 # (1, 1, C·nb·(H+1), W)
        dtype = rig.K.dtype
        self.fk = KinematicChain(body.skeleton, dtype)
        s = self.samples = body.surface_samples(int(n_samples), int(seed))
        nb = body.skeleton.n_bones
        if self.skinning:
            blend = (s.barycentric[..., None] * body.skin_weights[body.faces[s.face_index]]).sum(1)
        else:
            blend = torch.zeros(len(s.bone_index), nb, dtype=s.points.dtype)
            blend[torch.arange(len(s.bone_index)), s.bone_index] = 1
        self.register_buffer("blend", blend.to(dtype))                      # (N, n_bones)
        self.register_buffer("points", s.points.to(dtype))                  # (N, 3) rest pose
        self.register_buffer("normals", s.normals.to(dtype))                # (N, 3)
        self.register_buffer("proj", rig.projection_matrices.detach().to(dtype))   # (C, 3, 4)
        self.register_buffer("centres", rig.centers.detach().to(dtype))     # (C, 3)
        ref = self._frames(images if reference_images is None else reference_images)
        x_ref = torch.as_tensor(reference_pose, dtype=dtype).reshape(1, -1)
        self._poses(x_ref)
        mu = torch.full((nb, 3), 0.5, dtype=ref.dtype)
        with torch.no_grad():
            col, _, vis = self._read_reference(ref, x_ref)
        for b in range(nb):
            sel = (s.bone_index == b)[None, None] & vis
            if bool(sel.any()):
                mu[b] = col[sel].median(0).values
        self.register_buffer("part_colours", mu)                            # (n_bones, 3)
        # first atlas row of the ratio map of (camera c, bone of sample n), (C, N)
        H = rig.heights[0]
        self.register_buffer("map_row", ((torch.arange(len(rig))[:, None] * nb + s.bone_index[None])
                                         * (H + 1)).to(dtype))
        self.set_images(images, background)

    # ------------------------------------------------------------------ inputs
    def _frames(self, images) -> torch.Tensor:
        """``(C, H, W, 3)`` uint8 or [0, 1] floats → ``(C, 3, H, W)`` in the rig's dtype."""
        x = torch.as_tensor(images)
        C, H, W = len(self.rig), self.rig.heights[0], self.rig.widths[0]
        if x.shape != (C, H, W, 3):
            raise ShapeError(f"images must have shape ({C}, {H}, {W}, 3), got {tuple(x.shape)}")
        if x.dtype == torch.uint8:
            x = x.to(self.rig.K) / 255.0
        else:
            x = x.to(self.rig.K)
            if not bool(torch.isfinite(x).all()):
                raise ShapeError("images have non-finite values")
        if self.chromaticity:
            x = x / x.sum(-1, keepdim=True).clamp_min(1e-3)
        return x.permute(0, 3, 1, 2).contiguous()

    def set_images(self, images, background=None) -> None:
        """Use new colour frames ``(C, H, W, 3)`` (and optionally background frames): rebuilds
        the per-part ratio maps (:meth:`ratio_maps`)."""
        img = self._frames(images)
        self.images = img if background is None else torch.cat([img, self._frames(background)], 1)
        C, H, W = img.shape[0], img.shape[2], img.shape[3]
        nb = self.part_colours.shape[0]
        # one atlas image: map (c, b) in rows [(c·nb + b)(H + 1), … + H], its last row repeated
        # below it so that a bilinear read at v ∈ (H − 1, H) stays inside the map
        atlas = torch.empty(C, nb, H + 1, W, dtype=img.dtype, device=img.device)
        self.ratio_maps(out=atlas[:, :, :H])
        atlas[:, :, H] = atlas[:, :, H - 1]
        self.atlas = atlas.view(1, 1, C * nb * (H + 1), W)

    def ratio_maps(self, out: torch.Tensor | None = None) -> torch.Tensor:
        """``ρ = p_B / (p_F + p_B)`` of every pixel under every part's colour model,
        ``(C, n_bones, H, W)`` in ``[0, 1]`` (the thesis' Fig. 2.10, as a ratio), written into
        ``out`` if given."""
        fg = self.images[:, :3]                                             # (C, 3, H, W)
        C, _, H, W = fg.shape
        mu = self.part_colours.to(fg)
        nb = mu.shape[0]
        if out is None:
            out = torch.empty(C, nb, H, W, dtype=fg.dtype, device=fg.device)
        # ‖I − μ_b‖² / 2σ² = (‖I‖² − 2 μ_b·I + ‖μ_b‖²) / 2σ²; ρ = sigmoid(log p_B − log p_F)
        torch.matmul(mu, fg.reshape(C, 3, H * W), out=out.view(C, nb, H * W))
        if self.images.shape[1] == 3:
            lb = torch.full_like(fg[:, :1], LOG_PB_FLAT)
        else:
            lb = -(fg - self.images[:, 3:]).square().sum(1, keepdim=True) / (2 * self.sigma_bg ** 2)
        k = 1 / (2 * self.sigma ** 2)
        add = fg.square().sum(1, keepdim=True) * k + lb                    # (C, 1, H, W)
        out.mul_(-2 * k).add_(add).add_((mu.square().sum(1) * k)[None, :, None, None])
        return out.clamp_min_(lb).sigmoid_()

    def _poses(self, x) -> torch.Tensor:
        return pose_batch(x, self.body.skeleton.pose_dim, self.proj.dtype)

    # ------------------------------------------------------------------ batched path
    def _chunk(self, x: torch.Tensor) -> torch.Tensor:
        """Cost ``(B,)`` of one chunk of poses ``x (B, D)``; every tensor has particles last."""
        N, C = self.points.shape[0], self.proj.shape[0]
        G = self.fk.bone_transforms_batch_last(x)                           # (nb, 3, 4, B)
        nb, B = G.shape[0], G.shape[-1]
        Gs = (self.blend @ G.reshape(nb, -1)).view(N, 3, 4, B)             # per-sample [R | t]
        p = Gs[:, :, 3] + Gs[:, :, 0] * self.points[:, None, 0:1]          # (N, 3, B) posed
        n = Gs[:, :, 0] * self.normals[:, None, 0:1]                        # (N, 3, B) normals
        for j in (1, 2):
            p = p + Gs[:, :, j] * self.points[:, None, j:j + 1]
            n = n + Gs[:, :, j] * self.normals[:, None, j:j + 1]
        p3, n3 = p.transpose(0, 1).reshape(3, -1), n.transpose(0, 1).reshape(3, -1)
        h = (self.proj[:, :, :3].reshape(3 * C, 3) @ p3).view(C, 3, N, B) \
            + self.proj[:, :, 3, None, None]
        z = h[:, 2]
        zs = torch.where(z > 1e-6, z, torch.ones_like(z))                  # finite where z ≤ 0
        u, v = h[:, 0] / zs, h[:, 1] / zs                                   # (C, N, B) pixels
        facing = (self.centres @ n3).view(C, N, B) > (p * n).sum(1)        # n·(c − p) > 0
        W, H = self.rig.widths[0], self.rig.heights[0]
        vis = facing & (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        A = self.atlas.shape[2]
        row = v + self.map_row[:, :, None]                                  # atlas row
        grid = torch.stack([u * (2 / (W - 1)) - 1, row * (2 / (A - 1)) - 1], -1)
        rho = F.grid_sample(self.atlas, grid.view(1, C * N, B, 2), mode="bilinear",
                            padding_mode="border", align_corners=True).view(C, N, B)
        visf = vis.to(rho.dtype)
        return ((rho * visf).sum(1) / visf.sum(1).clamp_min(1)).mean(0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Cost ``(B,)`` in ``[0, 1]`` of poses ``x (B, D)`` (or ``(D,)``), all in one pass
        (chunks of ``chunk_points // (C·N)`` particles)."""
        x = self._poses(x)
        P = max(1, self.chunk_points // (self.proj.shape[0] * self.points.shape[0]))
        return torch.cat([self._chunk(x[s:s + P]) for s in range(0, x.shape[0], P)])

    # ------------------------------------------------------------------ reference path
    def _read_reference(self, img: torch.Tensor, x: torch.Tensor):
        """Colours ``(B, C, N, ch)`` at the projected samples (bilinear), their pixels
        ``(B, C, N, 2)`` and visibility ``(B, C, N)``, through :meth:`BodyMesh.pose_samples`
        and :meth:`CameraRig.project_with_depth`."""
        p, n = self.body.pose_samples(self.samples, x, skinning=self.skinning)
        p, n = p.to(self.rig.K.dtype), n.to(self.rig.K.dtype)  # a fitted body may be float64
        uv, z = self.rig.project_with_depth(p)                              # (B, C, N, 2)
        view = self.rig.centers[None, :, None] - p[:, None]
        vis = ((n[:, None] * view).sum(-1) > 0) & (z > 0) & self.rig.in_image(uv)
        half = torch.tensor([self.rig.widths[0] - 1, self.rig.heights[0] - 1]).to(uv) / 2
        col = F.grid_sample(img, uv.transpose(0, 1) / half - 1, mode="bilinear",
                            padding_mode="border", align_corners=True)     # (C, ch, B, N)
        return col.permute(2, 0, 3, 1), uv, vis

    def reference(self, x: torch.Tensor) -> torch.Tensor:
        """The cost of :meth:`forward` the slow way (for tests and benchmarks): samples posed
        one by one (:meth:`BodyMesh.pose_samples`), ``ρ`` computed from the colours of the
        four pixels around each projection and interpolated bilinearly (no ratio maps):
        ``(B, D) -> (B,)``."""
        x = self._poses(x)
        W, H = self.rig.widths[0], self.rig.heights[0]
        mu = self.part_colours[self.samples.bone_index]                     # (N, 3)
        img = self.images.permute(0, 2, 3, 1)                               # (C, H, W, ch)
        cam = torch.arange(len(self.rig))[None, :, None]
        out = []
        for s in range(0, x.shape[0], 64):
            _, uv, vis = self._read_reference(self.images, x[s:s + 64])
            uv = torch.stack([uv[..., 0].clamp(0, W - 1), uv[..., 1].clamp(0, H - 1)], -1)
            i0 = uv.floor().long()
            f = uv - i0
            rho = 0
            for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
                xi, yi = (i0[..., 0] + dx).clamp_max(W - 1), (i0[..., 1] + dy).clamp_max(H - 1)
                c = img[cam, yi, xi]                                        # (B, C, N, ch)
                lf = -(c[..., :3] - mu).square().sum(-1) / (2 * self.sigma ** 2)
                lb = (torch.full_like(lf, LOG_PB_FLAT) if c.shape[-1] == 3 else
                      -(c[..., :3] - c[..., 3:]).square().sum(-1) / (2 * self.sigma_bg ** 2))
                wx = f[..., 0] if dx else 1 - f[..., 0]
                wy = f[..., 1] if dy else 1 - f[..., 1]
                rho = rho + wx * wy * torch.sigmoid(lb - lf)
            visf = vis.to(rho.dtype)
            out.append(((rho * visf).sum(-1) / visf.sum(-1).clamp_min(1)).mean(-1))
        return torch.cat(out)
