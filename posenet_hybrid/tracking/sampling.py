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
appearance term is not used). ``use_sensors=False`` is the global video-only
tracker G of §5.5 (annealing over all 31 parameters).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import ClassVar

import torch

from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh
from ..errors import ConfigError, ShapeError
from ..geometry.camera import CameraRig
from ..observations.likelihoods import SilhouetteCost
from ..sensors import imu as imu_mod
from ..settings import YAMLSettings
from .annealing import AnnealingConfig, anneal
from .dynamics import predict
from .local import TrackResult
from .manifold import ManifoldMap


@dataclass
class IKSTConfig(YAMLSettings):
    """Settings of :class:`IKSamplingTracker` (``configs/ikst.yaml``).

    Attributes:
        use_sensors: False gives the global video-only baseline (G).
        n_particles, n_layers: 200 × 15 in the thesis.
        noise: sensor-noise model ``"vmf"`` (MFN), ``"gaussian"`` (GN) or ``"none"`` (NN).
        kappa: vMF concentration of the sensor noise (Eq. 5.34).
        sigma: std (rad) of the Gaussian noise on the passive angles (``None``: matched to κ).
        alpha, survival, resampling, schedule: annealing settings (see :class:`AnnealingConfig`).
        spread: std of the initial particle spread around the first pose (rad / m).
        prediction_noise: scale of the AR(3) prediction variance when diffusing the particles.
        samples: surface samples per camera of the silhouette cost.
        seed: seeds everything random.
    """

    SECTION: ClassVar[str] = "ikst"

    use_sensors: bool = True
    n_particles: int = 200
    n_layers: int = 15
    noise: str = "vmf"
    kappa: float = 1000.0
    sigma: float | None = None
    alpha: float = 0.4
    survival: float = 0.5
    resampling: str = "interacting"
    schedule: str = "adaptive"
    spread: float = 0.02
    prediction_noise: float = 1.0
    samples: int = 500
    seed: int = 0

    def __post_init__(self):
        if self.noise not in ("vmf", "gaussian", "none"):
            raise ConfigError(f"noise must be 'vmf', 'gaussian' or 'none', got {self.noise!r}")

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
            raise ConfigError("the IK sampling tracker needs an IMU rig (use_sensors=False for G)")
        self.body, self.skeleton, self.cameras, self.imu_rig = body, body.skeleton, cameras, imu_rig
        self.manifold: ManifoldMap | None = None
        self.cost: SilhouetteCost | None = None
        self.gen = torch.Generator().manual_seed(self.cfg.seed)

    def _energy_fn(self, quats):
        """``particles -> (energies, full poses)`` for the annealer."""
        cfg = self.cfg

        def full_space(x):
            x = self.skeleton.clamp_to_limits(x)
            return self.cost(x.float()).double(), x

        def manifold_space(xa):
            x = self.manifold.sample_manifold(xa, quats, model=cfg.noise, kappa=cfg.kappa,
                                              sigma=cfg.sigma, generator=self.gen, limits=True)
            x = torch.nan_to_num(x.double())
            return self.cost(x.float()).double(), x

        return manifold_space if cfg.use_sensors else full_space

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
        if self.cfg.use_sensors:
            quats = sequence.imu.quats.double()
            chain = KinematicChain(self.skeleton, torch.float64)
            bones = self.imu_rig.bone_index(self.skeleton)
            R_BS = imu_mod.estimate_offsets(quats[0], chain.bone_rotations(x[None])[0, bones])
            self.manifold = ManifoldMap(self.skeleton, self.imu_rig, R_BS, dtype=torch.float64)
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
        name = "ikst" if self.cfg.use_sensors else "video-global"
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
            noise = torch.randn(N, D, generator=self.gen, dtype=torch.float64) * (
                self.cfg.prediction_noise * pred.variance.sqrt().clamp_min(1e-3))
            start = particles + drift + noise
            fn = self._energy_fn(quats[t] if quats is not None else None)
            search = self.manifold.g(start) if self.cfg.use_sensors else start
            res = anneal(fn, search, acfg, self.gen)
            est = res.estimate
            if not bool(torch.isfinite(est).all()):  # never emit NaN/inf: keep the prediction
                est, flagged[t] = pred.mean, True
            particles = res.poses
            out[t, 0], energy[t, 0] = est, float(res.energies.min())
            history.append(est)
            secs[t] = time.perf_counter() - t0
        fps = float((T - 1) / secs[1:].sum()) if T > 1 else float("nan")
        its = torch.full((T, 1), self.cfg.n_layers, dtype=torch.long)
        return TrackResult(out[:, 0], out, energy, its, torch.ones(T, 1, dtype=torch.bool), flagged,
                           secs, fps, {"config": asdict(self.cfg)})
