"""The inverse-kinematics sampling tracker (thesis ch. 5, Alg. 2) and the global video-only baseline.

Per frame: the particles of the previous frame are drifted to the AR(3)
prediction (§5.4.4, :mod:`.dynamics`) and projected onto the manifold of poses
that satisfy the IMU orientations with ``g`` (Eq. 5.8); interacting simulated
annealing (:mod:`.annealing`, Eq. 5.37–5.39) then searches the 16 active
coordinates only: every particle is mapped back to a full pose with a fresh
sample of the sensor noise (von Mises-Fisher, Eq. 5.34, or the ``gaussian`` /
``none`` ablations) and ``g⁻¹`` (Paden-Kahan IK, Eq. 5.9–5.32), and weighted
by the rendering-free silhouette cost (:class:`~posenet_hybrid.observations.
likelihoods.SilhouetteCost`, the ``λ1 E_silh`` term of Eq. 5.36) plus, with
``appearance_weight`` > 0, the colour term ``λ2 E_app`` (:class:`~posenet_hybrid.
observations.appearance.AppearanceCost`; part colours learnt once in the start frame at
the start pose, as the thesis learns them in the initialisation pose; each frame's
colour images then scored against them).

The same annealer gives the global baselines of §5.5 (``method``): ``video-global``
(G, all 31 parameters, image term only), ``global-sensor-cost`` (GS, all 31
parameters, the piecewise-linear sensor term added to the energy) and
``rejection`` (RS, all 31 parameters, every particle redrawn until each tracking
sensor is within 10°, with a time budget per frame); see :mod:`.baselines`.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from typing import ClassVar

import torch

from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh
from ..errors import ConfigError, PosenetWarning, ShapeError
from ..geometry import quaternion
from ..geometry.camera import CameraRig
from ..observations.appearance import AppearanceCost
from ..observations.likelihoods import BACKENDS, SilhouetteCost
from ..sensors import imu as imu_mod
from ..settings import YAMLSettings
from .annealing import AnnealingConfig, anneal
from .baselines import sensor_angle_errors
from .driver import run
from .dynamics import motion_history, predict
from .manifold import ManifoldMap
from .result import Step, TrackResult
from .strategies import STRATEGIES

METHODS = tuple(STRATEGIES)

#: method → least std per frame of the particles' diffusion, (root translation m, root rotation
#: rad, joint angles rad), at the benchmark's 40 fps. G searches all 31 parameters with its
#: particles alone: with 1e-3 it lagged a walking person from the exact start (mask IoU 0.57 →
#: 0.78, MPJPE 137 → 55 mm on indoor walking_1 with (0.02, 0.02, 0.03); RESULTS.md, session 14).
#: P gets the limbs from the IMUs, and the same floor made its validation error worse (24.3° →
#: 30.6°, four tracker seeds); P, GS and RS (not measured with it) keep the earlier 3e-4.
DIFFUSION_FLOORS = {"ikst": (3e-4, 3e-4, 3e-4), "video-global": (0.02, 0.02, 0.03),
                    "global-sensor-cost": (3e-4, 3e-4, 3e-4), "rejection": (3e-4, 3e-4, 3e-4)}


@dataclass
class IKSTConfig(YAMLSettings):
    """Settings of :class:`IKSamplingTracker` (``configs/ikst.yaml``).

    Attributes:
        method: one of :data:`METHODS`: ``ikst`` (P), ``video-global`` (G),
            ``global-sensor-cost`` (GS) or ``rejection`` (RS).
        n_particles, n_layers: 200 × 15 in the thesis.
        noise: sensor-noise model ``"vmf"`` (MFN), ``"gaussian"`` (GN) or ``"none"`` (NN).
        kappa: vMF concentration of the sensor noise (Eq. 5.34).
        sigma: std (rad) of the Gaussian noise on the passive angles (``None``: matched to κ).
        alpha, survival, resampling, schedule: annealing settings (see :class:`AnnealingConfig`).
        spread: std of the initial particle spread around the first pose (rad / m).
        prediction_noise: scale of the AR(3) prediction variance when diffusing the particles.
        diffusion_floor: the least std of that diffusion per frame, ``[root translation (m), root
            rotation (rad), joint angles (rad)]``, or None (default): the method's
            (:data:`DIFFUSION_FLOORS`). The prediction variance comes from the tracker's own
            recent estimates; a track that lags the person is smooth, so its variance
            collapses and the particles can no longer reach where the person went.
        samples: surface samples per camera of the silhouette cost.
        cost_backend: evaluation path of the silhouette cost (:data:`~posenet_hybrid.
            observations.likelihoods.BACKENDS`): ``auto`` (the compiled CPU op where it
            builds, else eager torch), ``eager`` or ``compiled``.
        appearance_weight: λ2/λ1 of Eq. (5.36): the image energy is ``E_silh + w E_app``
            (both in [0, 1]); default 0.3, the best measured of 0, 0.3 and 1 on the outdoor
            suite (RESULTS.md: lower d_quat and MPJPE than 0 on every sequence and seed tried,
            at ~3× the time per frame); 0 leaves the colour images unread. A sequence
            without colour images is tracked on its silhouettes alone (a one-line warning).
        appearance_samples, appearance_sigma, appearance_chromaticity: surface samples, colour
            noise σ and chromaticity (illumination-gain invariant) comparison of the
            appearance term (:class:`~posenet_hybrid.observations.appearance.AppearanceCost`).
        sensor_weight: µ2 of GS (the image term gets µ1 = 1 − µ2).
        sensor_knee_deg, sensor_slope: GS's piecewise-linear penalty (10°, ×5 above).
        rejection_tol_deg: RS accepts a particle when every tracking sensor is within this angle.
        rejection_budget_s: RS's time budget per frame (seconds) for all its rejection
            sampling; particles still rejected then are kept (``TrackResult.info["rejection"]``).
        seed: seeds everything random.
    """

    SECTION: ClassVar[str] = "ikst"

    method: str = "ikst"
    n_particles: int = 200
    n_layers: int = 15
    noise: str = "vmf"
    kappa: float = 1000.0
    sigma: float | None = None
    alpha: float = 0.1
    survival: float = 0.5
    resampling: str = "interacting"
    schedule: str = "adaptive"
    spread: float = 0.02
    prediction_noise: float = 0.3
    diffusion_floor: list[float] | None = None
    samples: int = 500
    cost_backend: str = "auto"
    appearance_weight: float = 0.3
    appearance_samples: int = 300
    appearance_sigma: float = 0.05
    appearance_chromaticity: bool = True
    sensor_weight: float = 0.5
    sensor_knee_deg: float = 10.0
    sensor_slope: float = 5.0
    rejection_tol_deg: float = 10.0
    rejection_budget_s: float = 2.0
    seed: int = 0

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.noise not in ("vmf", "gaussian", "none"):
            raise ConfigError(f"noise must be 'vmf', 'gaussian' or 'none', got {self.noise!r}")
        if self.cost_backend not in BACKENDS:
            raise ConfigError(f"cost_backend must be one of {', '.join(BACKENDS)}, "
                              f"got {self.cost_backend!r}")
        if not (self.appearance_weight >= 0 and self.appearance_samples >= 1
                and self.appearance_sigma > 0):
            raise ConfigError("need appearance_weight ≥ 0, appearance_samples ≥ 1 and "
                              f"appearance_sigma > 0, got {self.appearance_weight}, "
                              f"{self.appearance_samples}, {self.appearance_sigma}")
        if not 0 <= self.sensor_weight <= 1:
            raise ConfigError(f"sensor_weight must be in [0, 1], got {self.sensor_weight}")
        if not (self.rejection_tol_deg > 0 and self.rejection_budget_s > 0):
            raise ConfigError("rejection_tol_deg and rejection_budget_s must be > 0")
        if self.diffusion_floor is not None and not (
                len(self.diffusion_floor) == 3 and all(float(v) >= 0 for v in self.diffusion_floor)):
            raise ConfigError("diffusion_floor must be 3 numbers ≥ 0 (root translation m, root "
                              f"rotation rad, joint angles rad) or null, got {self.diffusion_floor!r}")

    def floor(self, pose_dim: int) -> torch.Tensor:
        """``(pose_dim,)`` float64 least diffusion std per frame (:attr:`diffusion_floor`)."""
        m, r, j = self.diffusion_floor if self.diffusion_floor is not None else DIFFUSION_FLOORS[self.method]
        f = torch.full((pose_dim,), float(j), dtype=torch.float64)
        f[:3], f[3:6] = float(m), float(r)
        return f

    @property
    def use_sensors(self) -> bool:
        """Whether the method reads the IMUs (all but G)."""
        return STRATEGIES[self.method].uses_sensors

    def annealing(self) -> AnnealingConfig:
        return AnnealingConfig(n_particles=self.n_particles, n_layers=self.n_layers, alpha=self.alpha,
                               survival=self.survival, resampling=self.resampling,
                               schedule=self.schedule)


class IKSamplingTracker:
    """Global tracking with particles on the IMU manifold (Alg. 2), or in the full space (G, GS, RS).

    The method is a search strategy (:data:`~.strategies.STRATEGIES`); everything else — the
    AR(3) prediction, the particle drift and diffusion, the annealer, the silhouette cost —
    is the same for all of them.

    Args:
        body: the subject's :class:`BodyMesh`.
        cameras: the :class:`CameraRig` given to the tracker.
        imu_rig: :class:`~posenet_hybrid.sensors.imu.IMURig` of the tracking sensors.
        config: :class:`IKSTConfig`.
    """

    def __init__(self, body: BodyMesh, cameras: CameraRig, imu_rig=None,
                 config: IKSTConfig | None = None):
        self.cfg = config or IKSTConfig()
        self.strategy = STRATEGIES[self.cfg.method]
        if self.strategy.uses_sensors and imu_rig is None:
            raise ConfigError(f"method {self.cfg.method!r} needs an IMU rig (video-global does not)")
        self.body, self.skeleton, self.cameras, self.imu_rig = body, body.skeleton, cameras, imu_rig
        self.chain = KinematicChain(self.skeleton, torch.float64)
        self.bones = imu_rig.bone_index(self.skeleton) if imu_rig is not None else None
        self.manifold: ManifoldMap | None = None
        self.cost: SilhouetteCost | None = None
        self.appearance: AppearanceCost | None = None
        self._app_on = False
        self.R_BS: torch.Tensor | None = None
        self.offset_known: torch.Tensor | None = None
        self.offset_frame: list[int | str | None] = []  # per sensor: "given", the frame, None
        self.gen = torch.Generator().manual_seed(self.cfg.seed)
        self.last_result = None

    @property
    def name(self) -> str:
        return self.cfg.method

    @property
    def uses_images(self) -> bool:
        """Whether :meth:`step` reads the colour frames (``appearance_weight`` > 0)."""
        return self.cfg.appearance_weight > 0

    def image_energy(self, x: torch.Tensor) -> torch.Tensor:
        """``E_im (B,)`` float64 of full poses ``x (B, D)`` (Eq. 5.36 with λ1 = 1): the silhouette
        cost plus ``appearance_weight`` × the appearance cost where this frame has colour images."""
        e = self.cost(x.float()).double()
        if self._app_on:
            e = e + self.cfg.appearance_weight * self.appearance(x.float()).double()
        return e

    def _fill_dropouts(self, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``q (S, 4)`` (w, x, y, z) with lost (NaN) samples replaced by ``R_TB(x) R_BS`` of the pose
        ``x (D,)`` (the prediction), so that no NaN reaches ``g⁻¹`` or the sensor costs."""
        R = imu_mod.sensor_orientations(self.chain, x[None], self.bones, self.R_BS)[0]
        return torch.where(torch.isnan(q).any(-1, keepdim=True), quaternion.from_matrix(R).to(q), q)

    def sensor_angles(self, x, quats):
        """Angles ``(B, S)`` between the poses' and the measured tracking sensors (GS, RS)."""
        return sensor_angle_errors(self.chain, x, self.bones, self.R_BS, quats)

    # ------------------------------------------------------------------ driver API
    def reset(self, sequence, x0: torch.Tensor) -> None:
        """Start on ``sequence`` from one start pose ``x0 (1, D)`` (or ``(D,)``): particles spread
        around it, sensor offsets ``R_BS`` given by the sequence (``sensor_offsets``) or from frame 0
        (Eq. 4.9; a sensor without either gets its offset in :meth:`step`, at its first sample),
        the silhouette cost built."""
        x = torch.as_tensor(x0, dtype=torch.float64)
        if x.dim() == 2:
            if x.shape[0] != 1:
                raise ShapeError("the sampling tracker takes one start pose (D,)")
            x = x[0]
        cfg = self.cfg
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self._use_imu = self.strategy.uses_sensors
        self.R_BS = self.offset_known = None
        self.offset_frame = []
        if self._use_imu:
            if sequence.imu is None:
                raise ConfigError(f"method {cfg.method!r} needs IMU data; the sequence has none")
            self.R_BS, self.offset_known, self.offset_frame = imu_mod.start_offsets(
                sequence.sensor_offsets, sequence.imu.quats[0].double(),
                self.chain.bone_rotations(x[None])[0, self.bones])
        self.strategy.prepare(self)
        self.cost = SilhouetteCost(self.body, self.cameras, sequence.silhouettes[0], n_samples=cfg.samples,
                                   seed=cfg.seed, backend=cfg.cost_backend)
        self.appearance, self._app_on = None, False
        if self.uses_images and sequence.images is None:
            warnings.warn(f"{self.name}: the sequence has no colour images; the appearance term "
                          f"(appearance_weight {cfg.appearance_weight:g}) is off, silhouettes only",
                          PosenetWarning, stacklevel=3)
        elif self.uses_images:
            # the part colours: the start frame at the start pose (thesis: the initialisation pose)
            self.appearance = AppearanceCost(
                self.body, self.cameras, sequence.images[0], x.float(),
                n_samples=cfg.appearance_samples, sigma=cfg.appearance_sigma,
                chromaticity=cfg.appearance_chromaticity, seed=cfg.seed)
        N, D = cfg.n_particles, self.skeleton.pose_dim
        self._floor = cfg.floor(D)
        self.particles = x[None] + cfg.spread * torch.randn(N, D, generator=self.gen, dtype=torch.float64)
        self.history = [x]
        self.rs_stats: list[list] = []

    def step(self, t: int, obs) -> Step:
        """One frame of Alg. 2: predict, drift and diffuse the particles, anneal, keep the best.

        A sensor whose offset is not known yet is treated as lost (filled from the prediction,
        as a dropout); when it has a sample in this frame it gets its offset from this frame's
        estimate, so its measurements count from the next frame on (event ``"sensor_offsets"``).
        """
        cfg = self.cfg
        stats: list = []
        self.rs_stats.append(stats)
        if not obs.has_silhouettes:
            self.history.append(self.history[-1])
            return Step.held(self.history[-1][None], "no silhouettes")
        self.cost.set_masks(obs.masks)
        self._app_on = self.appearance is not None and obs.images is not None
        if self._app_on:  # a frame without colour images is scored by its silhouettes alone
            self.appearance.set_images(obs.images)
        pred = predict(motion_history(self.history))
        # drift the particles to the prediction, diffuse with the prediction uncertainty
        drift = pred.mean - self.history[-1]
        sd = torch.maximum(cfg.prediction_noise * pred.variance.sqrt(), self._floor.to(pred.variance))

        def propose(p):
            return p + drift + sd * torch.randn(p.shape, generator=self.gen, dtype=torch.float64)

        q_t = q_raw = obs.imu_quats if self._use_imu else None
        pending = q_t is not None and not bool(self.offset_known.all())
        if pending:  # no offset yet: lost until this frame's estimate gives one
            q_t = q_t.masked_fill(~self.offset_known[:, None], float("nan"))
        if q_t is not None and bool(torch.isnan(q_t).any()):  # IMU dropout: the prediction stands in
            q_t = self._fill_dropouts(q_t, pred.mean)
        start, diffusion = self.strategy.start(self, propose, self.particles, q_t, stats)
        res = anneal(self.strategy.energy(self, q_t), start, cfg.annealing(), self.gen, diffusion=diffusion)
        self.last_result = res  # the last layer's particles (refined by the hybrid tracker)
        est = res.estimate
        if not bool(torch.isfinite(est).all()):  # never emit NaN/inf: keep the prediction
            self.history.append(pred.mean)
            return Step.held(pred.mean[None], "non-finite estimate")
        self.particles = res.poses
        self.history.append(est)
        events = self._new_offsets(t, q_raw, est) if pending else {}
        one = lambda v, dt: torch.full((1,), v, dtype=dt)
        return Step(est[None], one(float(res.energies.min()), torch.float64),
                    one(cfg.n_layers, torch.long), one(True, torch.bool), events=events)

    def _new_offsets(self, t: int, q: torch.Tensor, est: torch.Tensor) -> dict:
        """Offsets (Eq. 4.9) of the sensors without one that have a sample ``q (S, 4)`` in frame
        ``t``, from its estimate ``est (D,)``; the manifold map is rebuilt with them."""
        R_TB = self.chain.bone_rotations(est[None])[0, self.bones]
        self.R_BS, self.offset_known, new = imu_mod.update_offsets(
            self.R_BS, self.offset_known, q.double(), R_TB)
        if not bool(new.any()):
            return {}
        idx = new.nonzero().flatten().tolist()
        for i in idx:
            self.offset_frame[i] = t
        self.strategy.prepare(self)  # the manifold map holds R_BS
        return {"sensor_offsets": idx}

    def info(self) -> dict:
        R_BS = None if self.R_BS is None else [
            r.tolist() if bool(ok) else None for r, ok in zip(self.R_BS, self.offset_known, strict=True)]
        info = {"config": asdict(self.cfg), "R_BS": R_BS, "R_BS_frame": list(self.offset_frame)}
        if self.cfg.method == "rejection":
            info["rejection"] = _rejection_summary(self.rs_stats)
        return info

    def track(self, sequence, x0: torch.Tensor | None = None, frames: int | None = None,
              progress: bool = True) -> TrackResult:
        """:func:`~.driver.run` with this tracker: one start pose ``x0 (D,)`` (default: the
        sequence's ``start_pose``), the first ``frames`` frames."""
        return run(self, sequence, x0, frames, progress)


def _rejection_summary(per_frame: list[list]) -> dict:
    """RS's bookkeeping: proposals, acceptance, sampling seconds, frames where the budget ran out."""
    prop = [sum(s.proposed for s in f) for f in per_frame]
    acc = [sum(s.accepted for s in f) for f in per_frame]
    secs = [sum(s.seconds for s in f) for f in per_frame]
    return {"proposed_per_frame": prop, "accepted_per_frame": acc, "sampling_seconds_per_frame": secs,
            "frames_budget_exhausted": int(sum(any(s.exhausted for s in f) for f in per_frame)),
            "acceptance_rate": (sum(acc) / sum(prop)) if sum(prop) else 0.0}
