"""The inverse-kinematics sampling tracker (thesis ch. 5, Alg. 2) and the global video-only baseline.

Per frame: the particles of the previous frame are drifted to the AR(3)
prediction (§5.4.4, :mod:`.dynamics`) and projected onto the manifold of poses
that satisfy the IMU orientations with ``g`` (Eq. 5.8); interacting simulated
annealing (:mod:`.annealing`, Eq. 5.37–5.39) then searches the 16 active
coordinates only: every particle is mapped back to a full pose with a fresh
sample of the sensor noise (von Mises-Fisher, Eq. 5.34, or the ``gaussian`` /
``none`` ablations) and ``g⁻¹`` (Paden-Kahan IK, Eq. 5.9–5.32), and weighted
by the rendering-free silhouette cost (:class:`~posenet_hybrid.observations.
likelihoods.SilhouetteCost`, the ``λ1 E_silh`` term of Eq. 5.36; the optional
appearance term is not used).

The same annealer gives the global baselines of §5.5 (``method``): ``video-global``
(G, all 31 parameters, image term only), ``global-sensor-cost`` (GS, all 31
parameters, the piecewise-linear sensor term added to the energy) and
``rejection`` (RS, all 31 parameters, every particle redrawn until each tracking
sensor is within 10°, with a time budget per frame); see :mod:`.baselines`.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import ClassVar

import torch

from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh
from ..errors import ConfigError, ShapeError
from ..geometry import quaternion
from ..geometry.camera import CameraRig
from ..observations.likelihoods import SilhouetteCost
from ..sensors import imu as imu_mod
from ..settings import YAMLSettings
from .annealing import AnnealingConfig, anneal, diffuse
from .baselines import accept_within, global_sensor_energy, rejection_sample, sensor_angle_errors
from .dynamics import predict
from .local import TrackResult
from .manifold import ManifoldMap

METHODS = ("ikst", "video-global", "global-sensor-cost", "rejection")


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
        samples: surface samples per camera of the silhouette cost.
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
    samples: int = 500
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
        if not 0 <= self.sensor_weight <= 1:
            raise ConfigError(f"sensor_weight must be in [0, 1], got {self.sensor_weight}")
        if not (self.rejection_tol_deg > 0 and self.rejection_budget_s > 0):
            raise ConfigError("rejection_tol_deg and rejection_budget_s must be > 0")

    @property
    def use_sensors(self) -> bool:
        """Whether the method reads the IMUs (all but G)."""
        return self.method != "video-global"

    def annealing(self) -> AnnealingConfig:
        return AnnealingConfig(n_particles=self.n_particles, n_layers=self.n_layers, alpha=self.alpha,
                               survival=self.survival, resampling=self.resampling,
                               schedule=self.schedule)


class IKSamplingTracker:
    """Global tracking with particles on the IMU manifold (Alg. 2), or in the full space (G).

    Args:
        body: the subject's :class:`BodyMesh`.
        cameras: the :class:`CameraRig` given to the tracker.
        imu_rig: :class:`~posenet_hybrid.sensors.imu.IMURig` of the tracking sensors.
        config: :class:`IKSTConfig`.
    """

    def __init__(self, body: BodyMesh, cameras: CameraRig, imu_rig=None,
                 config: IKSTConfig | None = None):
        self.cfg = config or IKSTConfig()
        if self.cfg.use_sensors and imu_rig is None:
            raise ConfigError(f"method {self.cfg.method!r} needs an IMU rig (video-global does not)")
        self.body, self.skeleton, self.cameras, self.imu_rig = body, body.skeleton, cameras, imu_rig
        self.manifold: ManifoldMap | None = None
        self.cost: SilhouetteCost | None = None
        self.gen = torch.Generator().manual_seed(self.cfg.seed)

    def _fill_dropouts(self, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``q (S, 4)`` (w, x, y, z) with lost (NaN) samples replaced by ``R_TB(x) R_BS`` of the pose
        ``x (D,)`` (the prediction), so that no NaN reaches ``g⁻¹`` or the sensor costs."""
        R = imu_mod.sensor_orientations(self.chain, x[None], self.bones, self.R_BS)[0]
        return torch.where(torch.isnan(q).any(-1, keepdim=True), quaternion.from_matrix(R).to(q), q)

    def _angles(self, x, quats):
        """Angles ``(B, S)`` between the poses' and the measured tracking sensors (GS, RS)."""
        return sensor_angle_errors(self.chain, x, self.bones, self.R_BS, quats)

    def _energy_fn(self, quats):
        """``particles -> (energies, full poses)`` for the annealer."""
        cfg = self.cfg

        def full_space(x):
            x = self.skeleton.clamp_to_limits(x)
            return self.cost(x.float()).double(), x

        def sensor_cost(x):  # GS: µ1 E_im + µ2 E2_sens
            x = self.skeleton.clamp_to_limits(x)
            e_sens = global_sensor_energy(self._angles(x, quats), cfg.sensor_knee_deg, cfg.sensor_slope)
            return (1 - cfg.sensor_weight) * self.cost(x.float()).double() + cfg.sensor_weight * e_sens, x

        def manifold_space(xa):
            x = self.manifold.sample_manifold(xa, quats, model=cfg.noise, kappa=cfg.kappa,
                                              sigma=cfg.sigma, generator=self.gen, limits=True)
            x = torch.nan_to_num(x.double())
            return self.cost(x.float()).double(), x

        return {"ikst": manifold_space, "global-sensor-cost": sensor_cost}.get(cfg.method, full_space)

    def _rejection(self, quats, stats: list):
        """RS: ``propose -> constrained proposals`` and the diffusion that redraws rejected ones.

        All rejection sampling of one frame shares ``rejection_budget_s``; once it is spent,
        every later call proposes once and keeps what it gets.
        """
        cfg = self.cfg
        deadline = time.perf_counter() + cfg.rejection_budget_s

        def accept(x):
            return accept_within(self._angles(self.skeleton.clamp_to_limits(x), quats), cfg.rejection_tol_deg)

        def constrained(propose, x):
            left = max(deadline - time.perf_counter(), 1e-9)
            out, _, st = rejection_sample(propose, accept, x, left, generator=self.gen)
            stats.append(st)
            return out

        def diffusion(x, cov):
            return constrained(lambda s: diffuse(s, cov, self.gen), x)

        return constrained, diffusion

    def track(self, sequence, x0: torch.Tensor | None = None, frames: int | None = None,
              progress: bool = True) -> TrackResult:
        """Track a sequence (see :meth:`LocalHybridTracker.track` for the fields used)."""
        from tqdm import tqdm

        sil = sequence.silhouettes
        T = sil.shape[0] if frames is None else min(frames, sil.shape[0])
        x = (sequence.ground_truth.poses[0] if x0 is None else torch.as_tensor(x0)).double()
        if x.dim() != 1:
            raise ShapeError("the sampling tracker takes one start pose (D,)")
        quats = None
        cfg = self.cfg
        if cfg.use_sensors:
            quats = sequence.imu.quats.double()
            self.chain = KinematicChain(self.skeleton, torch.float64)
            self.bones = self.imu_rig.bone_index(self.skeleton)
            self.R_BS = imu_mod.estimate_offsets(quats[0], self.chain.bone_rotations(x[None])[0, self.bones])
            if cfg.method == "ikst":
                self.manifold = ManifoldMap(self.skeleton, self.imu_rig, self.R_BS, dtype=torch.float64)
        self.cost = SilhouetteCost(self.body, self.cameras, sil[0], n_samples=self.cfg.samples,
                                   seed=self.cfg.seed)
        N, D = self.cfg.n_particles, self.skeleton.pose_dim
        particles = x[None] + self.cfg.spread * torch.randn(N, D, generator=self.gen,
                                                            dtype=torch.float64)
        out = torch.zeros(T, 1, D, dtype=torch.float64)
        energy = torch.zeros(T, 1, dtype=torch.float64)
        flagged = torch.zeros(T, dtype=torch.bool)
        secs = torch.zeros(T, dtype=torch.float64)
        out[0, 0] = x
        history = [x]
        acfg = self.cfg.annealing()
        name = cfg.method
        rs_stats: list[list] = [[] for _ in range(T)]
        for t in tqdm(range(1, T), desc=name, disable=not progress, unit="frame"):
            t0 = time.perf_counter()
            if not bool(sil[t].any()):
                flagged[t] = True
                out[t, 0] = history[-1]
                history.append(history[-1])
                continue
            self.cost.set_masks(sil[t])
            pred = predict(torch.stack(history[-31:]))
            # drift the particles to the prediction, diffuse with the prediction uncertainty
            drift = pred.mean - history[-1]
            sd = self.cfg.prediction_noise * pred.variance.sqrt().clamp_min(1e-3)

            def propose(p, drift=drift, sd=sd):
                return p + drift + sd * torch.randn(p.shape, generator=self.gen, dtype=torch.float64)

            q_t = quats[t] if quats is not None else None
            if q_t is not None and bool(torch.isnan(q_t).any()):  # IMU dropout: the prediction stands in
                q_t = self._fill_dropouts(q_t, pred.mean)
            fn = self._energy_fn(q_t)
            diffusion = None
            if cfg.method == "rejection":
                constrained, diffusion = self._rejection(q_t, rs_stats[t])
                start = constrained(propose, particles)
            else:
                start = propose(particles)
            search = self.manifold.g(start) if cfg.method == "ikst" else start
            res = anneal(fn, search, acfg, self.gen, diffusion=diffusion)
            est = res.estimate
            if not bool(torch.isfinite(est).all()):  # never emit NaN/inf: keep the prediction
                est, flagged[t] = pred.mean, True
            particles = res.poses
            out[t, 0], energy[t, 0] = est, float(res.energies.min())
            history.append(est)
            secs[t] = time.perf_counter() - t0
        fps = float((T - 1) / secs[1:].sum()) if T > 1 else float("nan")
        its = torch.full((T, 1), self.cfg.n_layers, dtype=torch.long)
        info = {"config": asdict(self.cfg)}
        if cfg.method == "rejection":
            info["rejection"] = _rejection_summary(rs_stats[1:T])
        return TrackResult(out[:, 0], out, energy, its, torch.ones(T, 1, dtype=torch.bool), flagged,
                           secs, fps, info)


def _rejection_summary(per_frame: list[list]) -> dict:
    """RS's bookkeeping: proposals, acceptance, sampling seconds, frames where the budget ran out."""
    prop = [sum(s.proposed for s in f) for f in per_frame]
    acc = [sum(s.accepted for s in f) for f in per_frame]
    secs = [sum(s.seconds for s in f) for f in per_frame]
    return {"proposed_per_frame": prop, "accepted_per_frame": acc, "sampling_seconds_per_frame": secs,
            "frames_budget_exhausted": int(sum(any(s.exhausted for s in f) for f in per_frame)),
            "acceptance_rate": (sum(acc) / sum(prop)) if sum(prop) else 0.0}
