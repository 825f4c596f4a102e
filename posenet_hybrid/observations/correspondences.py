"""Occluding-contour ↔ image-contour correspondences as point-to-line residuals (§2.6.1, §4.2).

The local hybrid tracker (ch. 4) matches the occluding contour of the posed
model to the silhouette contour of every image and minimises the distance of
each model contour point ``p`` to the projection ray of its image match
(Eq. 4.3–4.5):

* occluding contour (Eq. 2.74): surface samples whose normal is perpendicular
  to the viewing ray, ``|n̂ · (p − c)/‖p − c‖| < ε``; per (hypothesis, camera)
  the ``per_camera`` samples with the smallest ``|n̂·v̂|`` below ``ε`` are kept;
* matching: for each projected contour point ``r̃`` the ``k`` nearest image
  contour points (``torch.cdist``, chunked over hypotheses) are tested in
  order of distance; the first one within ``max_distance`` px whose outward
  normal makes an angle below ``normal_angle`` with the projected model normal
  is taken (optionally also requiring that ``r̃`` is the nearest model point of
  that image point, ``mutual``);
* residual (Eq. 4.3): ``e = p × n − m`` with ``(n, m)`` the Plücker line of the
  matched pixel's ray (unit ``n``), so ``‖e‖`` is the point-to-ray distance (m);
* Jacobian: ``e`` depends on ``x`` only through ``p``, and ``p × n = −n̂ p``,
  so ``∂e/∂x = −n̂ J_p`` with ``J_p`` the pose Jacobian of Eq. (2.58)
  (:meth:`~posenet_hybrid.body.kinematics.KinematicChain.pose_jacobian`: left
  root twist increment, joint angles additive; see ``KinematicChain.retract``).

The model points move rigidly with their bones (Eq. 2.50), like the thesis'
scanned mesh. Everything is batched over hypotheses ``B`` and cameras ``C``;
a camera's ``per_camera`` slots that found no valid match have weight 0.
"""

from __future__ import annotations

import copy
import math
from typing import NamedTuple

import torch
from torch import nn

from .. import _ext
from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh, SurfaceSamples
from ..errors import ShapeError
from ..geometry import camera as cam
from ..geometry import so3
from ..geometry.camera import CameraRig
from .mask_points import contour_normals

__all__ = ["ContourCorrespondences", "ContourMatcher", "occluding_contour_score",
           "match_contour_points", "point_to_line_jacobian"]


class ContourCorrespondences(NamedTuple):
    """Point-to-line correspondences of ``B`` hypotheses, ready for Levenberg–Marquardt.

    Attributes:
        residuals: ``(B, M, 3)`` ``p × n − m`` (metres; Eq. 4.3), 0 where invalid.
        jacobian: ``(B, M, 3, D)`` ``∂e/∂x = −n̂ J_p`` (Eq. 2.58) w.r.t. the
            increment of ``KinematicChain.retract``; 0 where invalid (``None`` from
            ``forward(x, jacobian=False)``).
        weights: ``(B, M)`` 1 for a valid match, 0 for an empty slot.
        camera: ``(M,)`` camera of each slot (``per_camera`` consecutive slots per camera).
        sample: ``(B, M)`` index of the model surface sample (−1 where invalid).
        model_uv: ``(B, M, 2)`` projected model contour points (pixels).
        image_uv: ``(B, M, 2)`` matched image contour points (pixels).
        rays: ``(n, m)``, each ``(B, M, 3)``: the Plücker lines (world frame, unit ``n``) of the
            pixels ``image_uv`` (:func:`~posenet_hybrid.geometry.camera.pixel_rays`).
    """

    residuals: torch.Tensor
    jacobian: torch.Tensor | None
    weights: torch.Tensor
    camera: torch.Tensor
    sample: torch.Tensor
    model_uv: torch.Tensor
    image_uv: torch.Tensor
    rays: tuple[torch.Tensor, torch.Tensor] | None = None


def occluding_contour_score(points: torch.Tensor, normals: torch.Tensor, centers: torch.Tensor
                            ) -> torch.Tensor:
    """``|n̂ · (p − c)/‖p − c‖|`` of every point in every camera (Eq. 2.74): ``(..., C, N)``.

    Args:
        points: ``(..., N, 3)`` world points (metres).
        normals: ``(..., N, 3)`` unit outward normals.
        centers: ``(C, 3)`` camera centres.

    0 on the occluding contour (normal perpendicular to the viewing ray), 1
    where the surface faces the camera or turns straight away from it.
    """
    if points.shape != normals.shape or points.shape[-1:] != (3,) or centers.shape[-1:] != (3,):
        raise ShapeError(f"points and normals must be (..., N, 3) and centers (C, 3), got "
                         f"{tuple(points.shape)}, {tuple(normals.shape)}, {tuple(centers.shape)}")
    ray = points.unsqueeze(-3) - centers[:, None]                         # (..., C, N, 3)
    dist = ray.norm(dim=-1).clamp_min(torch.finfo(ray.dtype).tiny ** 0.5)
    return ((normals.unsqueeze(-3) * ray).sum(-1) / dist).abs()


def point_to_line_jacobian(directions: torch.Tensor, point_jacobian: torch.Tensor) -> torch.Tensor:
    """Jacobian of ``e = p × n − m`` from ``J_p = ∂p/∂x``: ``−n̂ J_p`` (Eq. 4.3–4.4).

    Args:
        directions: ``(..., 3)`` line directions ``n`` (fixed).
        point_jacobian: ``(..., 3, D)``.

    Returns:
        ``(..., 3, D)``.
    """
    return -so3.hat(directions) @ point_jacobian


def match_contour_points(model_uv: torch.Tensor, model_normals: torch.Tensor, valid: torch.Tensor,
                         image_uv: torch.Tensor, image_normals: torch.Tensor,
                         image_valid: torch.Tensor, max_distance: float = 20.0,
                         normal_angle: float = math.radians(60.0), k: int = 5,
                         mutual: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Match projected model contour points to image contour points, per camera (§2.6.1).

    Args:
        model_uv: ``(B, C, K, 2)`` projected model contour points (pixels).
        model_normals: ``(B, C, K, 2)`` their unit 2D outward normals.
        valid: ``(B, C, K)`` which model points take part.
        image_uv: ``(C, L, 2)`` image contour points (padded per camera).
        image_normals: ``(C, L, 2)`` their unit outward normals.
        image_valid: ``(C, L)`` which image points are real (not padding).
        max_distance: largest accepted 2D distance (pixels).
        normal_angle: largest accepted angle between the two normals (radians).
        k: nearest image points tested per model point.
        mutual: also require the model point to be the nearest valid model point
            of its image match (mutual nearest neighbours).

    Returns:
        ``index (B, C, K)`` into the ``L`` image points (0 where unmatched) and
        ``matched (B, C, K)`` bool.

    On the CPU without ``mutual`` the compiled op (``_ext/contours.cpp``: a running list of the
    ``k`` nearest per model point) computes it; the eager path below is its tested reference.
    """
    B, C, K, _ = model_uv.shape
    L = image_uv.shape[1]
    if L == 0:
        return torch.zeros(B, C, K, dtype=torch.long), torch.zeros(B, C, K, dtype=torch.bool)
    k = min(int(k), L)
    cos_min = math.cos(normal_angle)
    inputs = (model_uv.detach(), model_normals.detach(), valid, image_uv.detach(), image_normals.detach(),
              image_valid)  # no gradient flows through a match
    ops = (_ext.load_for("contours", *inputs)
           if not mutual and 1 <= k <= 32 and model_uv.dtype in (torch.float32, torch.float64) else None)
    if ops is not None:
        return tuple(ops.match(*inputs, float(max_distance), cos_min, k))
    index = torch.zeros(B, C, K, dtype=torch.long, device=model_uv.device)
    matched = torch.zeros(B, C, K, dtype=torch.bool, device=model_uv.device)
    step = max(1, (1 << 22) // max(1, C * K * L))
    far = torch.where(image_valid, 0.0, float("inf")).to(model_uv.dtype)   # (C, L)
    for s in range(0, B, step):
        q = model_uv[s:s + step].transpose(0, 1)                          # (C, b, K, 2)
        b = q.shape[1]
        d = torch.cdist(q.reshape(C, b * K, 2), image_uv) + far[:, None]  # (C, bK, L)
        dk, ik = d.topk(k, dim=-1, largest=False)                         # (C, bK, k)
        nrm = image_normals.gather(1, ik.reshape(C, -1, 1).expand(-1, -1, 2)).view(C, b * K, k, 2)
        mn = model_normals[s:s + step].transpose(0, 1).reshape(C, b * K, 1, 2)
        ok = (dk <= max_distance) & ((nrm * mn).sum(-1) >= cos_min)
        first = torch.where(ok, torch.arange(k, device=ok.device), k).min(-1).values  # (C, bK)
        hit = first < k
        idx = ik.gather(-1, first.clamp_max(k - 1)[..., None])[..., 0]
        hit = hit & valid[s:s + step].transpose(0, 1).reshape(C, b * K)
        if mutual:
            dm = torch.cdist(image_uv[:, None].expand(C, b, L, 2).reshape(C * b, L, 2),
                             q.reshape(C * b, K, 2))                       # (Cb, L, K)
            dm = dm + torch.where(valid[s:s + step].transpose(0, 1).reshape(C * b, 1, K), 0.0,
                                  float("inf"))
            nn_model = dm.argmin(-1).view(C, b, L)                         # nearest model point
            back = nn_model.gather(2, idx.view(C, b, K))
            hit = hit & (back == torch.arange(K, device=back.device)).view(C, b * K)
        index[s:s + step] = idx.view(C, b, K).transpose(0, 1)
        matched[s:s + step] = hit.view(C, b, K).transpose(0, 1)
    return torch.where(matched, index, 0), matched


class ContourMatcher(nn.Module):
    """Contour correspondences of pose hypotheses against observed silhouettes (§2.6.1, §4.2).

    Args:
        body: a :class:`~posenet_hybrid.body.mesh.BodyMesh` (``n_samples``
            surface samples are drawn), or ``(chain, samples)`` with a
            :class:`~posenet_hybrid.body.kinematics.KinematicChain` and
            :class:`~posenet_hybrid.body.mesh.SurfaceSamples`.
        rig: the :class:`~posenet_hybrid.geometry.camera.CameraRig`.
        masks: ``(C, H, W)`` observed silhouettes (or ``None``: call :meth:`set_masks`).
        threshold: ``ε`` of the contour test ``|n̂·v̂| < ε``.
        per_camera: contour slots per camera ``K`` (``M = C·K``).
        max_distance, normal_angle, k, mutual: see :func:`match_contour_points`.
        contour_points: image contour points per camera (subsampled evenly; ``None``: all).
        normal_sigma: smoothing (px) of the image contour normals.

    ``forward(x (B, D)) -> ContourCorrespondences``.
    """

    def __init__(self, body, rig: CameraRig, masks=None, n_samples: int = 4000, *,
                 threshold: float = 0.1, per_camera: int = 200, max_distance: float = 20.0,
                 normal_angle: float = math.radians(60.0), k: int = 5, mutual: bool = False,
                 contour_points: int | None = None, normal_sigma: float = 2.0, seed: int = 0):
        super().__init__()
        if isinstance(body, BodyMesh):
            chain, samples = body.chain, body.surface_samples(n_samples, seed)
        else:
            try:
                chain, samples = body
            except (TypeError, ValueError):
                raise ShapeError("body must be a BodyMesh or a (KinematicChain, SurfaceSamples) "
                                 "pair") from None
            if not isinstance(chain, KinematicChain) or not isinstance(samples, SurfaceSamples):
                raise ShapeError("body must be a BodyMesh or a (KinematicChain, SurfaceSamples) "
                                 "pair")
        if not 0 < threshold <= 1 or per_camera < 1:
            raise ShapeError(f"need 0 < threshold ≤ 1 and per_camera ≥ 1, got {threshold}, "
                             f"{per_camera}")
        self.chain, self.rig = copy.deepcopy(chain), copy.deepcopy(rig)   # .to() stays local
        dtype = rig.K.dtype
        self.register_buffer("points", samples.points.to(dtype))
        self.register_buffer("normals", samples.normals.to(dtype))
        self.register_buffer("bone_index", samples.bone_index)
        self.threshold, self.per_camera = float(threshold), int(per_camera)
        self.max_distance, self.normal_angle = float(max_distance), float(normal_angle)
        self.k, self.mutual = int(k), bool(mutual)
        self.contour_points, self.normal_sigma = contour_points, float(normal_sigma)
        if masks is not None:
            self.set_masks(masks)

    def set_masks(self, masks) -> None:
        """Extract the image contours and normals (:func:`~.mask_points.contour_normals`)."""
        m = torch.as_tensor(masks)
        C = len(self.rig)
        if m.dim() != 3 or m.shape[0] != C:
            raise ShapeError(f"masks must have shape ({C}, H, W), got {tuple(m.shape)}")
        pts, nrm = zip(*[contour_normals(mc, self.contour_points, self.normal_sigma,
                                         self.rig.K.dtype) for mc in m], strict=True)
        L = max(1, max(p.shape[0] for p in pts))
        uv = torch.zeros(C, L, 2, dtype=self.rig.K.dtype)
        nn_ = torch.zeros(C, L, 2, dtype=self.rig.K.dtype)
        ok = torch.zeros(C, L, dtype=torch.bool)
        for c, (p, n) in enumerate(zip(pts, nrm, strict=True)):
            uv[c, :len(p)], nn_[c, :len(p)], ok[c, :len(p)] = p, n, True
        ok &= nn_.norm(dim=-1) > 0.5                     # chains of < 3 pixels have no normal
        for name, t in (("image_uv", uv), ("image_normals", nn_), ("image_valid", ok)):
            t = t.to(self.points.device)
            if name in self._buffers:
                setattr(self, name, t)
            else:
                self.register_buffer(name, t)

    def _rigid(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posed sample points and normals ``(B, N, 3)`` (rigid, Eq. 2.50)."""
        G = self.chain(x)[:, self.bone_index]                              # (B, N, 4, 4)
        R = G[..., :3, :3]
        p = (R @ self.points[..., None])[..., 0] + G[..., :3, 3]
        return p, (R @ self.normals[..., None])[..., 0]

    def contour(self, x: torch.Tensor):
        """Occluding-contour samples per (hypothesis, camera) (Eq. 2.74).

        Returns ``sample (B, C, K)`` indices, ``valid (B, C, K)``, posed points
        ``(B, C, K, 3)``, their pixels ``(B, C, K, 2)`` and unit 2D outward normals.
        """
        ops = _ext.load_for("contours", x, self.points)
        if ops is not None:   # the same posed samples and scores in one compiled pass
            p, n, score = ops.posed_contour_scores(self.chain(x), self.points, self.normals,
                                                   self.bone_index, self.rig.centers)
        else:
            p, n = self._rigid(x)
            score = occluding_contour_score(p, n, self.rig.centers)         # (B, C, N)
        K = min(self.per_camera, score.shape[-1])
        val, idx = score.topk(K, dim=-1, largest=False)
        valid = val < self.threshold
        B, C = idx.shape[:2]
        g = idx.reshape(B, C * K, 1).expand(-1, -1, 3)
        pc = p.gather(1, g).view(B, C, K, 3)
        nc = n.gather(1, g).view(B, C, K, 3)
        K_, R_, t_ = self.rig.K[:, None], self.rig.R[:, None], self.rig.t[:, None]
        uv, z = cam.project_with_depth(K_, R_, t_, pc)
        d2 = (cam.projection_jacobian(K_, R_, t_, pc) @ nc[..., None])[..., 0]
        n2 = d2 / d2.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return idx, valid & (z > 0), pc, uv, n2

    def forward(self, x: torch.Tensor, jacobian: bool = True) -> ContourCorrespondences:
        """Correspondences of poses ``x (B, D)`` (or ``(D,)``) with the current silhouettes
        (``jacobian=False``: without the Jacobian, for callers that linearise themselves)."""
        if "image_uv" not in self._buffers:
            raise ShapeError("ContourMatcher.set_masks must be called before matching")
        x = torch.as_tensor(x, dtype=self.rig.K.dtype)
        x = x.reshape(-1, x.shape[-1])
        with torch.no_grad():
            idx, valid, pc, uv, n2 = self.contour(x)
            j, ok = match_contour_points(uv, n2, valid, self.image_uv, self.image_normals,
                                         self.image_valid, self.max_distance, self.normal_angle,
                                         self.k, self.mutual)
        B, C, K = idx.shape
        q = self.image_uv.gather(1, j.transpose(0, 1).reshape(C, -1, 1).expand(-1, -1, 2))
        q = q.view(C, B, K, 2).transpose(0, 1)                               # (B, C, K, 2)
        n_ray, m_ray = self.rig.pixel_rays(q)
        w = ok.to(x.dtype)
        res = cam.point_to_line_residual(pc, n_ray, m_ray) * w[..., None]
        J = self._jacobian(x, idx, ok, n_ray, w) if jacobian else None
        return ContourCorrespondences(
            res.reshape(B, C * K, 3), J, w.reshape(B, C * K),
            torch.arange(C, device=x.device).repeat_interleave(K),
            torch.where(ok, idx, -1).reshape(B, C * K), uv.reshape(B, C * K, 2),
            q.reshape(B, C * K, 2), (n_ray.reshape(B, C * K, 3), m_ray.reshape(B, C * K, 3)))

    def _jacobian(self, x, idx, ok, n_ray, w) -> torch.Tensor:
        """``−n̂ J_p`` ``(B, C·K, 3, D)`` of the matched slots, 0 elsewhere
        (:meth:`~posenet_hybrid.body.kinematics.KinematicChain.line_jacobian`)."""
        B, C, K = idx.shape
        slot = torch.where(ok, idx, 0).reshape(B, C * K)  # unmatched slots: any sample, weight 0
        return self.chain.line_jacobian(x, self.points[slot], self.bone_index[slot],
                                        n_ray.reshape(B, C * K, 3), w.reshape(B, C * K))
