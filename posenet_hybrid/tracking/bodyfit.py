"""Fit the subject's body shape and pose to the silhouettes of the first frames (autograd).

The energy is the rendering-free bidirectional silhouette distance of §2.4.1 made
smooth for gradient descent, over ``F`` frames and ``C`` cameras:

* model → image: surface samples of the shaped, posed body (:class:`~posenet_hybrid.
  body.shape.ShapeModel`) projected into every camera and looked up (bilinear) in the
  truncated distance map ``min(D, τ)/τ`` of the mask (Eq. 2.66): pulls every part inside
  the silhouette, so it shrinks a body that is too thick;
* image → model: for foreground pixels of the mask, the truncated distance to the nearest
  projected sample, ``min(d, τ)/τ`` (a chamfer term): every observed pixel must be
  explained, so it grows a body that is too thin and reaches limbs the start pose misses.

``E = w₀ E_model→image + w₁ E_image→model`` averaged over the cameras with foreground
(with clutter in the masks, the image → model term is a trimmed mean: :class:`FitSettings`
``robust``),
plus weak priors keeping the shape near the template (log-factors, Gaussian). Poses are
free per frame (joint limits by projection after every step), the shape is shared. The
optimiser is Adam over the pose vectors and the log shape factors.

With IMU orientations (``imu=``), the sensor term of Eq. (4.10) is added per frame,
``λ Σ_s ‖R_TB,s(x_f) R_BS,s − R_TS,s(f)‖²_F / (8 S)``, and the offsets ``R_BS`` (Eq. 4.9) are
fitted with the poses: one constant offset per sensor for all frames, so the IMUs tie the
frames together by their measured rotations between the frames (which do not depend on the
offset), and each frame's silhouettes constrain the offsets of all.

:func:`posenet_hybrid.evaluation.metrics.mask_iou` measures what a user looks at: the IoU
of the rendered body with the masks, per camera.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import ClassVar

import torch
import torch.nn.functional as F

from ..body.mesh import BodyMesh
from ..body.shape import BodyShape, ShapeModel
from ..errors import ConfigError, ShapeError
from ..geometry import so3
from ..geometry.camera import CameraRig
from ..observations.mask_points import silhouette_samples
from ..observations.silhouettes import distance_transform
from ..settings import YAMLSettings

__all__ = ["FitSettings", "FitResult", "SilhouetteFitEnergy", "fit_body", "masks_have_clutter"]


@dataclass
class FitSettings(YAMLSettings):
    """Settings of the body fit and start-pose search (``fit:`` section).

    Attributes:
        frames: first frames the shape is fitted on (the pose is free per frame).
        samples: surface samples of the body.
        observed: foreground pixels per camera and frame of the image → model term.
        tau_px: truncation ``τ`` of both distances (pixels).
        weights: ``(w_model→image, w_image→model)``.
        iterations: Adam steps of the joint shape + pose fit.
        lr: Adam step size (rad / m / log-factor per step).
        shape_prior: weight of the Gaussian prior on the log shape factors (σ = 0.1).
        fit_lengths: also fit the bone-length factors (else height and radii only).
        nn_every: the nearest projected sample of every observed pixel (image → model term) is
            searched anew every this many steps (ICP-like), kept in between.
        robust: ``"auto"``, ``"on"`` or ``"off"``: the robust image → model term for masks with
            clutter. On, each camera's observed pixels farthest from the model (the fraction
            ``trim``) are left out of that term (a trimmed mean), and the terms are weighted by
            ``robust_weights``: clutter blobs and shadows that touch the person then do not pull
            the body taller or thicker. ``"auto"`` turns it on where the masks hold foreground
            apart from the person (:func:`masks_have_clutter`).
        trim: see ``robust``.
        robust_weights: ``(w_model→image, w_image→model)`` of the robust term.
        robust_frames: first frames the shape is fitted on where the robust term is on (instead
            of ``frames``): each noisy mask is eroded or dilated by its own pixel or two, which
            more frames average out (outdoor v2 starts: radii 15.4 → 14.8 %, bone lengths
            4.2 → 3.3 %, height 3.9 → 2.0 % from 2 to 6 frames).
        seed: surface and pixel sampling.
    """

    SECTION: ClassVar[str] = "fit"

    frames: int = 2
    samples: int = 800
    observed: int = 200
    tau_px: float = 20.0
    weights: list[float] = field(default_factory=lambda: [0.5, 0.5])
    iterations: int = 200
    lr: float = 0.01
    shape_prior: float = 0.002
    fit_lengths: bool = True
    nn_every: int = 4
    robust: str = "auto"
    trim: float = 0.35
    robust_weights: list[float] = field(default_factory=lambda: [0.7, 0.3])
    robust_frames: int = 6
    seed: int = 0

    def __post_init__(self):
        if (self.frames < 1 or self.robust_frames < 1 or self.samples < 10 or self.observed < 10
                or self.iterations < 0 or self.nn_every < 1):
            raise ConfigError("need frames ≥ 1, robust_frames ≥ 1, samples ≥ 10, observed ≥ 10, "
                              "iterations ≥ 0, nn_every ≥ 1")
        if not (self.tau_px > 0 and self.lr > 0 and self.shape_prior >= 0 and 0 <= self.trim < 1):
            raise ConfigError("need tau_px > 0, lr > 0, shape_prior ≥ 0, 0 ≤ trim < 1")
        for name in ("weights", "robust_weights"):
            w = getattr(self, name)
            if len(w) != 2 or min(w) < 0 or sum(w) <= 0:
                raise ConfigError(f"{name} must be two non-negative numbers, got {w}")
        if self.robust not in ("auto", "on", "off"):
            raise ConfigError(f"robust must be 'auto', 'on' or 'off', got {self.robust!r}")


def masks_have_clutter(masks: torch.Tensor, fraction: float = 0.01) -> bool:
    """Whether any mask of ``masks (..., H, W)`` has more than ``fraction`` of its foreground
    outside its largest 8-connected region (clutter, shadows or noise apart from the person;
    exact masks of one person are one region)."""
    import cv2
    import numpy as np

    m = torch.as_tensor(masks).bool().reshape(-1, *masks.shape[-2:]).numpy()
    for mask in m:
        n, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        if n > 2:
            area = stats[1:, cv2.CC_STAT_AREA]
            if 1.0 - area.max() / area.sum() > fraction:
                return True
    return False


class SilhouetteFitEnergy:
    """The smooth bidirectional silhouette energy of the module docstring for ``F`` frames.

    Args:
        cameras: the calibration (``C`` cameras, one image size).
        masks: ``(F, C, H, W)`` bool silhouettes.
        observed: foreground pixels per camera and frame.
        tau_px: truncation (pixels).
        weights: ``(w_model→image, w_image→model)``.
        seed: pixel sampling.
        trim: fraction of the observed pixels of each camera farthest from the model that the
            image → model term leaves out (:class:`FitSettings`).
    """

    def __init__(self, cameras: CameraRig, masks: torch.Tensor, observed: int = 300, tau_px: float = 20.0,
                 weights=(0.5, 0.5), seed: int = 0, dtype: torch.dtype = torch.float32, trim: float = 0.0):
        m = torch.as_tensor(masks).bool()
        if m.dim() != 4 or m.shape[1] != len(cameras):
            raise ShapeError(f"masks must be (F, {len(cameras)}, H, W), got {tuple(m.shape)}")
        self.cameras = copy.deepcopy(cameras).to(dtype)   # Module.to converts in place: not the caller's
        self.F, self.C, self.H, self.W = m.shape
        self.tau = float(tau_px)
        self.keep = max(1, int(round((1.0 - float(trim)) * observed)))
        self.dt = (distance_transform(m, dtype=torch.float32).clamp(max=self.tau) / self.tau).to(dtype)
        gen = torch.Generator().manual_seed(int(seed))
        fg = torch.zeros(self.F, self.C, observed, 2, dtype=dtype)
        has = m.flatten(2).any(-1)                                   # (F, C)
        for f in range(self.F):
            for c in range(self.C):
                if bool(has[f, c]):
                    fg[f, c] = silhouette_samples(m[f, c], observed, gen, dtype)
        self.fg, self.has = fg, has.to(dtype)
        w = torch.as_tensor(weights, dtype=dtype)
        self.w = w / w.sum()

    def __call__(self, points: torch.Tensor, search: bool = True, spacing: float = 0.0,
                 per_frame: bool = False) -> torch.Tensor:
        """Energy ``(B,)`` of posed samples ``points (B, F, N, 3)`` (metres), in ``[0, 1]``.

        Args:
            points: the posed surface samples.
            search: False keeps the nearest samples of the previous call (same shape of ``points``).
            spacing: mean distance (metres) between neighbouring surface samples; each projected
                sample then covers a disc of half that size, so that an observed pixel inside the
                projected body costs nothing however sparse the samples (without it the image →
                model term rewards dense, i.e. thin, bodies).
            per_frame: return ``(B, F)``, each frame's energy averaged over its cameras, instead
                of the mean over all frames and cameras.
        """
        B, Fr, N, _ = points.shape
        if Fr != self.F:
            raise ShapeError(f"points must be (B, {self.F}, N, 3), got {tuple(points.shape)}")
        uv, z = self.cameras.project_with_depth(points.to(self.dt.dtype))   # (B, F, C, N, 2), (…, N)
        # model → image: bilinear lookup of the truncated distance map
        g = torch.stack([2 * (uv[..., 0] + 0.5) / self.W - 1, 2 * (uv[..., 1] + 0.5) / self.H - 1], -1)
        dmap = self.dt.reshape(1, self.F * self.C, self.H, self.W).expand(B, -1, -1, -1)
        look = F.grid_sample(dmap.reshape(B * self.F * self.C, 1, self.H, self.W),
                             g.reshape(B * self.F * self.C, 1, N, 2), mode="bilinear",
                             padding_mode="border", align_corners=False)
        m2i = look.reshape(B, self.F, self.C, N).mean(-1)              # (B, F, C)
        # image → model: truncated distance of observed pixels to the nearest projected sample's
        # disc; the nearest sample is found without autograd, the gradient flows through that pair
        fg = self.fg[None].expand(B, -1, -1, -1, -1).reshape(-1, self.fg.shape[2], 2)
        u = uv.reshape(-1, N, 2)
        if search or getattr(self, "_idx", None) is None or self._idx.shape[0] != u.shape[0]:
            with torch.no_grad():
                self._idx = torch.cdist(fg.float(), u.detach().float()).argmin(-1)   # (B·F·C, K)
        idx = self._idx
        nearest = u.gather(1, idx[..., None].expand(-1, -1, 2))
        d = ((fg - nearest).square().sum(-1) + 1e-12).sqrt()
        if spacing > 0:
            focal = self.cameras.K[:, 0, 0][None, None, :, None]             # (1, 1, C, 1)
            rho = (0.5 * spacing * focal / z.clamp_min(1e-3)).reshape(-1, N).gather(1, idx)
            d = torch.relu(d - rho)
        d = d.clamp(max=self.tau) / self.tau
        if self.keep < d.shape[-1]:  # trimmed mean: the farthest pixels are left out
            d = d.topk(self.keep, dim=-1, largest=False).values
        i2m = d.reshape(B, self.F, self.C, -1).mean(-1)
        e = self.w[0] * m2i + self.w[1] * i2m
        has = self.has[None]
        if per_frame:
            return (e * has).sum(2) / has.sum(2).clamp_min(1)
        return (e * has).sum((1, 2)) / has.sum((1, 2)).clamp_min(1)


@dataclass
class FitResult:
    """What :func:`fit_body` found.

    Attributes:
        shape: the fitted :class:`~posenet_hybrid.body.shape.BodyShape`.
        poses: ``(F, D)`` float64 fitted poses of the fitted frames (frame 0 first).
        energy: final energy; ``energy_start``: at the start (a pose-only fit of several frames:
            the mean of the frames' energies; the frames are then fitted independently, their
            sum is minimised).
        seconds: wall time.
        history: energy every 10 steps.
        robust: whether the robust image → model term was used (:class:`FitSettings`).
        sensor_offsets: ``(S, 3, 3)`` float64 fitted offsets ``R_BS`` (a fit with ``imu``), else None.
    """

    shape: BodyShape
    poses: torch.Tensor
    energy: float
    energy_start: float
    seconds: float
    history: list[float] = field(default_factory=list)
    robust: bool = False
    sensor_offsets: torch.Tensor | None = None


def fit_body(cameras: CameraRig, masks: torch.Tensor, x_init: torch.Tensor,
             settings: FitSettings | None = None, fit_shape: bool = True,
             shape: BodyShape | None = None, skeleton=None, imu: tuple | None = None,
             sensor_weight: float = 0.5) -> FitResult:
    """Fit pose (per frame) and, with ``fit_shape``, the body shape to silhouettes.

    Args:
        cameras: calibration (``C`` cameras).
        masks: ``(F, C, H, W)`` silhouettes of the frames to fit.
        x_init: ``(D,)`` or ``(F, D)`` start poses (a ``(D,)`` is used for every frame).
        settings: :class:`FitSettings`.
        fit_shape: optimise the shape too (else only the poses, on ``shape``).
        shape: the starting shape (default: the template).
        skeleton: joint limits are those of this skeleton (default thesis31).
        imu: optional ``(bones (S,) long, R_TS (F, S, 3, 3) float64, R_BS (S, 3, 3))``: the
            sensors' bones (``skeleton.bone_names`` indices), their measured orientations in the
            fitted frames (NaN blocks: no sample) and the offsets to start from; the sensor term
            of the module docstring is added and the offsets are fitted too.
        sensor_weight: λ of that term (0.5, as in Eq. 4.6).

    Returns:
        :class:`FitResult`.
    """
    from ..body.presets import thesis31

    cfg = settings or FitSettings()
    t0 = time.perf_counter()
    masks = torch.as_tensor(masks).bool()
    Fr = masks.shape[0]
    x = torch.as_tensor(x_init, dtype=torch.float64)
    x = (x.expand(Fr, -1) if x.dim() == 1 else x).clone()
    if x.shape[0] != Fr:
        raise ShapeError(f"x_init must be (D,) or ({Fr}, D), got {tuple(x_init.shape)}")
    skel = skeleton or thesis31()
    template = thesis31()
    tmesh = BodyMesh(template)
    model = ShapeModel(tmesh.surface_samples(cfg.samples, cfg.seed), torch.float64)
    spacing0 = math.sqrt(float(tmesh.face_geometry()[1].sum()) / cfg.samples)  # m between samples
    if shape is not None:
        with torch.no_grad():
            model.log_scale.fill_(float(torch.log(torch.tensor(shape.height_scale))))
            model.log_lengths.copy_(torch.tensor([shape.lengths.get(g, 1.0) for g in model.lgroups]).log())
            model.log_radii.copy_(torch.tensor([shape.radii.get(g, 1.0) for g in model.rgroups]).log())
    robust = cfg.robust == "on" or (cfg.robust == "auto" and masks_have_clutter(masks))
    energy = SilhouetteFitEnergy(cameras, masks, cfg.observed, cfg.tau_px,
                                 cfg.robust_weights if robust else cfg.weights, cfg.seed, torch.float64,
                                 cfg.trim if robust else 0.0)
    x = torch.nn.Parameter(x)
    params = [x]
    sensors = imu is not None
    if sensors:
        bones, R_TS, R_BS0 = (torch.as_tensor(a) for a in imu)
        R_TS = R_TS.to(torch.float64)
        if R_TS.shape[:2] != (Fr, len(bones)) or R_BS0.shape != (len(bones), 3, 3):
            raise ShapeError(f"imu must hold bones (S,), R_TS ({Fr}, S, 3, 3) and R_BS (S, 3, 3); got "
                             f"{tuple(bones.shape)}, {tuple(R_TS.shape)}, {tuple(R_BS0.shape)}")
        valid = torch.isfinite(R_TS).flatten(2).all(-1).to(torch.float64)     # (F, S)
        R_TS, R_BS0 = torch.nan_to_num(R_TS), R_BS0.to(torch.float64)
        omega = torch.nn.Parameter(torch.zeros(len(bones), 3, dtype=torch.float64))  # R_BS = R_BS0 exp(ω̂)
        params.append(omega)
    if fit_shape:
        params += [model.log_scale, model.log_radii] + ([model.log_lengths] if cfg.fit_lengths else [])
    opt = torch.optim.Adam(params, lr=cfg.lr)

    def offsets():
        return R_BS0 @ so3.exp(omega)

    def sensor_term(R_TB):  # (F,) Eq. 4.10 per frame, the mean over the sensors with a sample
        R = R_TB[:, bones] @ offsets()                                         # (F, S, 3, 3)
        e = (R - R_TS).square().sum((-1, -2)) / 8.0 * valid
        return sensor_weight * e.sum(-1) / valid.sum(-1).clamp_min(1)

    def total(search=True):
        _, pts, R_TB = model.posed_with_rotations(x)
        spacing = spacing0 * float(model.log_scale.detach().exp())
        if not fit_shape:  # independent frames: the sum of their energies, as if fitted one by one
            Ef = energy(pts[None], search, spacing, per_frame=True)[0]
            if sensors:   # frames tied by the shared offsets: the sum of the hybrid energies
                return Ef.mean(), (Ef + sensor_term(R_TB)).sum()
            return Ef.mean(), Ef.sum()
        E = energy(pts[None], search, spacing)[0]
        prior = cfg.shape_prior * ((model.log_radii / 0.1).square().mean()
                                   + (model.log_lengths / 0.05).square().mean())
        if sensors:
            prior = prior + sensor_term(R_TB).mean()
        return E, E + prior

    with torch.no_grad():
        e_start = float(total()[0])
    hist = []
    for k in range(cfg.iterations):
        opt.zero_grad()
        E, L = total(k % cfg.nn_every == 0)
        L.backward()
        opt.step()
        with torch.no_grad():
            x.copy_(skel.clamp_to_limits(x))
        if k % 10 == 0:
            hist.append(float(E.detach()))
    with torch.no_grad():
        e_end = float(total()[0])
    R_BS = offsets().detach().clone() if sensors else None
    return FitResult(model.shape(), x.detach().clone(), e_end, e_start, time.perf_counter() - t0, hist,
                     robust, R_BS)
