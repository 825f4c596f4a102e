"""The local hybrid tracker (thesis ch. 4): silhouette contours + IMU orientations, Levenberg-Marquardt.

Per frame:

0. the start of the frame's search: the motion prediction of §5.4.4
   (:func:`~.dynamics.predict` over the tracked frames, never the start pose's correction;
   :meth:`LocalHybridTracker.start_of_frame`), so that a body that moves fast (a jump's
   take-off, up to 80 mm a frame at 40 fps) starts where its motion says it went. Then the
   joint angles above each sensor whose predicted orientation is more than
   ``sensor_fit_min_deg`` from its measurement are moved to it by the sensor term alone
   (Eq. 4.10 with a prior ``μ‖θ − θ_pred‖²``, the root held:
   :meth:`LocalHybridTracker.fit_to_sensors`): a limb that turned fast starts where its IMU
   says it is; the other sensors, whose difference is noise, hold their bones;
1. occluding-contour correspondences of the model with the image contours of
   every camera (:class:`~posenet_hybrid.observations.correspondences.ContourMatcher`);
2. the joint energy of Eq. (4.6)–(4.7), ``E = E_video + λ E_sens`` with λ = 0.5,
   both terms normalised to ``[0, 1]``: ``E_video`` is the mean of the
   Geman–McClure kernel ``d²/(d² + s²)`` of the point-to-line distances ``d``
   (Eq. 4.3–4.5; the kernel makes each term lie in ``[0, 1)`` and down-weights
   outlier correspondences), ``E_sens`` the mean over sensors of
   ``‖R̂_TS(x) − R_TS(t)‖²_F / 8`` (Eq. 4.10, whose maximum is 8), with the 9
   residuals per sensor of Eq. (4.25)–(4.28);
3. Levenberg-Marquardt steps (Eq. 2.81, :func:`~.lm.levenberg_marquardt`) on
   the stacked system of Eq. (4.8) (IRLS weights for the kernel), root updates
   composed in the tangent space (``KinematicChain.retract``), joint limits by
   projection (§2.7.1); then new correspondences (ICP-like) until the pose
   stops changing. The first correspondence rounds use a wider kernel (``s`` from
   ``kernel_scale_start_m`` down to ``kernel_scale_m``, geometric over ``kernel_anneal_rounds``):
   a match ``d ≫ s`` away has IRLS weight ``≈ s⁴/d⁴`` and would not pull, so a body off by more
   than ``s`` is first pulled by the wide kernel, then fitted by the narrow one (graduated
   non-convexity); the pose may stop changing only once the scale is the final one.

The Jacobians are the analytic twist Jacobians (Eq. 2.58, 4.26–4.28) by default;
``jacobian="autograd"`` takes them from autograd (``torch.func.jacfwd`` of the
residuals of ``retract(x, dx)`` at ``dx = 0``) — tests check both are equal on the
tracker's real residuals. ``use_sensors=False`` is the video-only tracker of
the thesis (``video-local``). A NaN sensor quaternion removes that sensor's
rows for that frame; a frame without silhouettes keeps the prediction and is
flagged. A sensor without a sample in frame 0 gets its offset (Eq. 4.9) from the
estimate of the first tracked frame where it has one (its rows dropped until then and
in that frame). Several hypotheses ``x0 (B, D)`` run in one call through the same code.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass
from typing import ClassVar

import torch

from .. import _ext
from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh
from ..errors import ConfigError, ShapeError
from ..geometry import quaternion
from ..geometry.camera import CameraRig
from ..geometry.distances import geodesic
from ..observations.correspondences import ContourMatcher
from ..sensors import imu as imu_mod
from ..settings import YAMLSettings
from .driver import run
from .dynamics import motion_history, predict
from .lm import LinearSystem, levenberg_marquardt
from .result import Step, TrackResult


@dataclass
class LHTConfig(YAMLSettings):
    """Settings of :class:`LocalHybridTracker` (``configs/lht.yaml``).

    Attributes:
        lambda_sensor: λ of Eq. (4.6); 0.5 in the thesis.
        use_sensors: False gives the video-only local tracker (``video-local``).
        icp_rounds: correspondence searches per frame (maximum).
        lm_iterations: Levenberg-Marquardt iterations per correspondence set.
        samples: surface samples of the body model.
        per_camera: occluding-contour points per camera.
        max_distance_px: largest image distance of a contour match (pixels).
        kernel_scale_m: ``s`` of the Geman–McClure kernel (metres).
        jacobian: ``"analytic"`` (default, the faster route) or ``"autograd"`` (tests check both
            give the same Jacobian).
        damping: initial Levenberg-Marquardt damping.
        pose_tol: stop the ICP rounds when the largest step is below this (rad / m).
        seed: seed of the surface samples.
        motion_prediction: start each frame from the motion prediction (:mod:`.dynamics`)
            instead of the previous estimate.
        sensor_prior: ``μ`` of the IMU fit at the start of a frame (the joint angles moved to
            this frame's sensor orientations, ``E_sens + μ‖θ − θ_pred‖²``, Eq. 4.10); 0 = off.
        sensor_fit_iterations: Levenberg-Marquardt iterations of that fit.
        sensor_fit_min_deg: the fit moves only the sensors whose predicted orientation lies
            more than this from the measured one (the others are held where they are: their
            difference is noise, and fitting it would turn the joints above them).
        kernel_scale_start_m: ``s`` of the first correspondence round (metres; ≤
            ``kernel_scale_m`` = no annealing).
        kernel_anneal_rounds: rounds over which ``s`` goes geometrically from
            ``kernel_scale_start_m`` to ``kernel_scale_m`` (at most ``icp_rounds − 1``: the
            last round always has the final scale).
    """

    SECTION: ClassVar[str] = "lht"

    lambda_sensor: float = 0.5
    use_sensors: bool = True
    icp_rounds: int = 5
    lm_iterations: int = 3
    samples: int = 3000
    per_camera: int = 80
    max_distance_px: float = 25.0
    kernel_scale_m: float = 0.05
    jacobian: str = "analytic"
    damping: float = 1e-3
    pose_tol: float = 1e-3
    seed: int = 0
    motion_prediction: bool = True
    sensor_prior: float = 0.05
    sensor_fit_iterations: int = 3
    sensor_fit_min_deg: float = 5.0
    kernel_scale_start_m: float = 0.15
    kernel_anneal_rounds: int = 3

    def __post_init__(self):
        if self.jacobian not in ("autograd", "analytic"):
            raise ConfigError(f"jacobian must be 'autograd' or 'analytic', got {self.jacobian!r}")
        if self.lambda_sensor < 0 or self.icp_rounds < 1 or self.lm_iterations < 1:
            raise ConfigError("need lambda_sensor ≥ 0, icp_rounds ≥ 1, lm_iterations ≥ 1")
        if self.sensor_prior < 0 or self.sensor_fit_iterations < 1 or self.sensor_fit_min_deg < 0:
            raise ConfigError("need sensor_prior ≥ 0 (0 = off), sensor_fit_iterations ≥ 1 and "
                              "sensor_fit_min_deg ≥ 0")
        if self.kernel_scale_m <= 0 or self.kernel_scale_start_m < 0 or self.kernel_anneal_rounds < 0:
            raise ConfigError("need kernel_scale_m > 0, kernel_scale_start_m ≥ 0 and "
                              "kernel_anneal_rounds ≥ 0")

    def kernel_scales(self) -> list[float]:
        """``s`` of each correspondence round (metres): geometric from ``kernel_scale_start_m``
        to ``kernel_scale_m`` over ``kernel_anneal_rounds`` (at most ``icp_rounds − 1``), then
        ``kernel_scale_m``."""
        s0, s1 = self.kernel_scale_start_m, self.kernel_scale_m
        A = min(self.kernel_anneal_rounds, self.icp_rounds - 1) if s0 > s1 else 0
        return [s0 * (s1 / s0) ** (r / A) if r < A else s1 for r in range(self.icp_rounds)]


class LocalHybridTracker:
    """Local tracking from silhouettes and IMU orientations (ch. 4).

    Args:
        body: the :class:`BodyMesh` of the subject (the tracker knows the body).
        cameras: calibrated :class:`CameraRig`.
        imu_rig: the :class:`~posenet_hybrid.sensors.imu.IMURig` of the tracking sensors
            (``None`` for video only).
        config: :class:`LHTConfig`.
    """

    def __init__(self, body: BodyMesh, cameras: CameraRig, imu_rig=None,
                 config: LHTConfig | None = None):
        self.cfg = config or LHTConfig()
        self.body = body
        self.skeleton = body.skeleton
        self.chain = KinematicChain(self.skeleton, torch.float64)
        # a float64 copy: Module.double() converts in place, and the caller's rig is shared (other
        # trackers on the same sequence would run on float64 cameras after this one)
        self.cameras = copy.deepcopy(cameras).double() if cameras.K.dtype != torch.float64 else cameras
        self.matcher = ContourMatcher((self.chain, body.surface_samples(self.cfg.samples,
                                                                        self.cfg.seed)),
                                      self.cameras, per_camera=self.cfg.per_camera,
                                      max_distance=self.cfg.max_distance_px)
        self.imu_rig = imu_rig
        self.sensor_bones = (imu_rig.bone_index(self.skeleton) if imu_rig is not None else None)
        self.R_BS: torch.Tensor | None = None
        self.offset_known: torch.Tensor | None = None
        self.offset_frame: list[int | str | None] = []  # per sensor: "given", the frame, None
        self.last = None

    # ----------------------------------------------------------------- energies
    def _video_terms(self, x, sample, n, m, valid, G=None, with_points=False):
        """Point-to-line residuals ``(B, M, 3)`` of fixed correspondences at poses ``x``
        (``G``: the bone transforms ``chain(x)`` where the caller has them); with
        ``with_points`` also the posed samples ``(B, M, 3)``."""
        G = self.chain(x) if G is None else G  # (B, n_bones, 4, 4)
        ops = _ext.load_for("normal_equations", G, n, m)
        if ops is not None:   # the same residuals and posed samples in one compiled pass
            e, p = ops.line_residuals(G, self.matcher.points, self.matcher.bone_index, sample,
                                      n, m, valid)
            return (e, p) if with_points else e
        pts = self.matcher.points[sample.clamp_min(0)]  # (B, M, 3)
        bone = self.matcher.bone_index[sample.clamp_min(0)]
        Gs = G.gather(1, bone[..., None, None].expand(-1, -1, 4, 4))
        p = (Gs[..., :3, :3] @ pts[..., None])[..., 0] + Gs[..., :3, 3]
        e = (torch.cross(p, n, dim=-1) - m) * valid[..., None]
        return (e, p) if with_points else e

    def _sensor_terms(self, x, R_meas, G=None, with_orientations=False):
        """Orientation residuals ``(B, S, 9)`` (Eq. 4.25); with ``with_orientations`` also the
        predicted tracking orientations ``R̂_TS(x) (B, S, 3, 3)``."""
        R_pred = imu_mod.sensor_orientations(self.chain, x, self.sensor_bones, self.R_BS,
                                             bone_rotations=None if G is None else G[..., :3, :3])
        e = imu_mod.orientation_residual(R_pred, R_meas)  # (B, S, 9)
        return (e, R_pred) if with_orientations else e

    def _weights(self, d2_video, n_valid, sensor_ok, scale=None):
        """Row weights of the stacked system (IRLS for the kernel of scale ``scale`` (metres;
        default ``kernel_scale_m``), Eq. 4.7 normalisation)."""
        s2 = (scale or self.cfg.kernel_scale_m) ** 2
        wv = s2 * s2 / (d2_video + s2) ** 2 / (s2 * n_valid.clamp_min(1)[:, None])  # (B, M)
        ws = None
        if sensor_ok is not None:
            S_ok = sensor_ok.sum().clamp_min(1)
            ws = self.cfg.lambda_sensor * sensor_ok.double() / (8.0 * S_ok)  # (S,)
        return wv, ws

    def _video_energy(self, d2, valid, scale=None) -> torch.Tensor:
        """``E_video (B,)``: the mean Geman–McClure kernel ``d²/(d² + s²)`` of the squared
        point-to-line distances ``d2 (B, M)`` over the ``valid`` matches (Eq. 4.3–4.7); ``s``
        is ``scale`` (metres), default ``kernel_scale_m``."""
        s2 = (scale or self.cfg.kernel_scale_m) ** 2
        return (valid * d2 / (d2 + s2)).sum(-1) / valid.sum(-1).clamp_min(1)

    @staticmethod
    def _sensor_energy(r, sensor_ok) -> torch.Tensor:
        """``E_sens (B,)``: the mean of ``‖R̂_TS − R_TS‖²_F / 8`` (Eq. 4.10) over the sensors
        ``sensor_ok (S,)``, from the residuals ``r (B, S, 9)`` of Eq. (4.25)."""
        return (r.square().sum(-1) * sensor_ok).sum(-1) / (8.0 * sensor_ok.sum().clamp_min(1))

    def energy_terms(self, x, corr, R_meas, sensor_ok, scale=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(E_video, E_sens)``, each ``(B,)`` in [0, 1] (Eq. 4.7, 4.10) at poses ``x (B, D)``;
        ``E_sens`` is 0 without sensors (``sensor_ok`` None); ``scale``: the kernel's ``s``
        (metres, default ``kernel_scale_m``)."""
        sample, n, m, valid = corr
        G = self.chain(x)                                   # one FK for both terms
        e = self._video_terms(x, sample, n, m, valid, G)
        E_video = self._video_energy(e.square().sum(-1), valid, scale)
        if sensor_ok is None:
            return E_video, torch.zeros_like(E_video)
        return E_video, self.sensor_energy(x, R_meas, sensor_ok, G)

    def sensor_energy(self, x, R_meas, sensor_ok, G=None) -> torch.Tensor:
        """``E_sens (B,)`` in [0, 1]: the mean over the sensors ``sensor_ok (S,)`` of
        ``‖R̂_TS(x) − R_TS‖²_F / 8`` (Eq. 4.10) for measured rotations ``R_meas (S, 3, 3)``
        (``G``: the bone transforms ``chain(x)`` where the caller has them)."""
        return self._sensor_energy(self._sensor_terms(x, R_meas, G), sensor_ok)

    def energy(self, x, corr, R_meas, sensor_ok, scale=None) -> torch.Tensor:
        """``E = E_video + λ E_sens`` (Eq. 4.6–4.7, both in [0, 1]) at poses ``(B, D)``
        (``scale``: the kernel's ``s``, metres, default ``kernel_scale_m``)."""
        E_video, E_sens = self.energy_terms(x, corr, R_meas, sensor_ok, scale)
        return E_video + self.cfg.lambda_sensor * E_sens

    def _residuals_of_step(self, dx, x, corr, R_meas, use_sensors):
        """Stacked residual vector at ``retract(x, dx)`` for one hypothesis (for autograd)."""
        sample, n, m, valid = corr
        y = self.chain.retract(x[None], dx[None])
        parts = [self._video_terms(y, sample[None], n[None], m[None], valid[None]).reshape(-1)]
        if use_sensors:
            parts.append(self._sensor_terms(y, R_meas).reshape(-1))
        return torch.cat(parts)

    def linearize(self, x, corr, R_meas, sensor_ok, scale=None) -> LinearSystem:
        """Stacked system of Eq. (4.8) at ``x (B, D)`` with IRLS weights (``scale``: the
        kernel's ``s``, metres, default ``kernel_scale_m``)."""
        sample, n, m, valid = corr
        use_s = sensor_ok is not None
        G = self.chain(x)                                   # one FK for both terms
        e_v, p = self._video_terms(x, sample, n, m, valid, G, with_points=True)
        d2 = e_v.square().sum(-1)
        wv, ws = self._weights(d2, valid.sum(-1), sensor_ok, scale)
        B, M = sample.shape
        r = [e_v.reshape(B, -1)]
        w = [(wv * valid)[..., None].expand(B, M, 3).reshape(B, -1)]
        e_s = R_pred = None
        E_video = self._video_energy(d2, valid, scale)
        E_sens = torch.zeros_like(E_video)
        if use_s:
            e_s, R_pred = self._sensor_terms(x, R_meas, G, with_orientations=True)
            r.append(e_s.reshape(B, -1))
            w.append(ws[None, :, None].expand(B, -1, 9).reshape(B, -1))
            E_sens = self._sensor_energy(e_s, sensor_ok)
        r, w = torch.cat(r, 1), torch.cat(w, 1)
        objective = E_video + self.cfg.lambda_sensor * E_sens  # = energy(x), bit for bit
        if self.cfg.jacobian == "autograd":
            f = torch.func.jacfwd(self._residuals_of_step)
            J = torch.stack([f(torch.zeros_like(x[b]), x[b], (sample[b], n[b], m[b], valid[b]),
                               R_meas, use_s) for b in range(B)])
            return LinearSystem(r, J, w, objective=objective)
        ops = _ext.load_for("normal_equations", x, p, n)
        if ops is not None:  # the analytic rows summed into JᵀWJ, JᵀWe without the dense J
            st = self.chain.state(x)
            joint = self.chain.bone_joints[self.matcher.bone_index[sample.clamp_min(0)]]
            if use_s:
                sjoint = self.chain.bone_joints[self.sensor_bones]
            else:
                R_pred, e_s = x.new_zeros(B, 0, 3, 3), x.new_zeros(B, 0, 9)
                ws, sjoint = x.new_zeros(0), sample.new_zeros(0)
            normal = ops.twist_rows(p, n, e_v, wv * valid, joint, R_pred, e_s, ws, sjoint,
                                    st.positions[:, self.chain.dof_joint], st.axes,
                                    self.chain.ancestor)
            return LinearSystem(r, None, w, normal=normal, objective=objective)
        return LinearSystem(r, self.analytic_jacobian(x, corr, use_s, G), w, objective=objective)

    def analytic_jacobian(self, x, corr, use_sensors: bool, G=None) -> torch.Tensor:
        """Twist Jacobians: ``−n̂ J_p`` (Eq. 2.58, 4.4) and the sensor blocks (Eq. 4.26–4.28)
        (``G``: the bone transforms ``chain(x)`` where the caller has them)."""
        sample, n, m, valid = corr
        B, M = sample.shape
        idx = sample.clamp_min(0)
        # −n̂ J_p (Eq. 4.4, 2.58) of the matched samples only
        Jv = self.chain.line_jacobian(x, self.matcher.points[idx], self.matcher.bone_index[idx], n, valid)
        D = Jv.shape[-1]
        parts = [Jv.reshape(B, M * 3, D)]
        if use_sensors:
            Js = imu_mod.orientation_residual_jacobian(
                self.chain, x, self.sensor_bones, self.R_BS,
                bone_rotations=None if G is None else G[..., :3, :3])
            parts.append(Js.reshape(B, -1, D))
        return torch.cat(parts, 1)

    # ------------------------------------------------------------------- frames
    def correspondences(self, x):
        """Current contour correspondences as ``(sample, n, m, valid)`` tensors ``(B, M, …)``."""
        c = self.matcher(x, jacobian=False)  # linearize() builds its own Jacobian
        n, m = c.rays                        # each slot's ray is the one of its camera
        return c.sample, n, m, c.weights > 0

    def measured_rotations(self, sensor_quats: torch.Tensor | None):
        """``(R_meas (S, 3, 3), ok (S,))`` of one frame's tracking-sensor quaternions ``(S, 4)``
        (w, x, y, z; NaN = lost, its rotation set to the identity and ``ok`` False), or
        ``(None, None)`` when the sensor term is off (video only, no offsets, every sensor lost)."""
        if not (self.cfg.use_sensors and sensor_quats is not None and self.R_BS is not None):
            return None, None
        ok = ~torch.isnan(sensor_quats).any(-1)
        if not bool(ok.any()):
            return None, None
        q = torch.where(ok[:, None], sensor_quats, quaternion.identity(len(ok), dtype=sensor_quats.dtype))
        return quaternion.to_matrix(q.to(torch.float64)), ok

    def fit_to_sensors(self, x: torch.Tensor, R_meas: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        """The joint angles of ``x (B, D)`` moved to the measured orientations ``R_meas (S, 3, 3)``
        of the sensors ``ok (S,)``: ``min_θ Σ_s ‖R̂_TS(x) − R_s‖²_F + μ‖θ − θ_x‖²`` (Eq. 4.10
        with the prior ``μ`` = ``sensor_prior``), the root held (the IMUs carry no translation,
        and a root rotated about the world origin would move the body). ``R_s`` is the
        measurement for a sensor more than ``sensor_fit_min_deg`` from ``R̂_TS(x)``, else
        ``R̂_TS(x)`` itself (held). Levenberg-Marquardt with the twist Jacobians of
        Eq. (4.26)–(4.28), joint limits by projection; ``(B, D)``, ``x`` itself where no sensor
        moved that far.
        """
        B, D = x.shape
        mu = self.cfg.sensor_prior
        w = ok.to(x.dtype)[:, None]                      # (S, 1): lost sensors drop out
        theta0 = x[:, 6:]
        eye = torch.eye(D - 6, dtype=x.dtype, device=x.device).expand(B, -1, -1)
        R_x = imu_mod.sensor_orientations(self.chain, x, self.sensor_bones, self.R_BS)  # (B, S, 3, 3)
        moved = geodesic(R_x, R_meas) > math.radians(self.cfg.sensor_fit_min_deg)     # (B, S)
        moved &= ok
        if not bool(moved.any()):
            return x
        target = torch.where(moved[..., None, None], R_meas.to(R_x), R_x)

        def residuals(y, G=None):
            e = self._sensor_terms(y, target, G) * w     # (B, S, 9)
            return torch.cat([e.reshape(B, -1), mu ** 0.5 * (y[:, 6:] - theta0)], 1)

        def linearize(y):
            G = self.chain(y)                            # one FK for the residuals and the Jacobian
            J = imu_mod.orientation_residual_jacobian(self.chain, y, self.sensor_bones, self.R_BS,
                                                      bone_rotations=G[..., :3, :3])
            J = (J[..., 6:] * w[..., None]).reshape(B, -1, D - 6)  # the joint-angle columns
            return LinearSystem(residuals(y, G), torch.cat([J, mu ** 0.5 * eye], 1))

        def joint_step(y, d):                            # a step of the joint angles only
            return torch.cat([y[:, :6], y[:, 6:] + d], 1)

        return levenberg_marquardt(x, linearize, lambda y: residuals(y).square().sum(-1), joint_step,
                                   self.skeleton.clamp_to_limits,
                                   max_iter=self.cfg.sensor_fit_iterations, damping=self.cfg.damping).x

    def track_frame(self, x: torch.Tensor, masks: torch.Tensor, sensor_quats: torch.Tensor | None):
        """Refine poses ``x (B, D)`` for one frame; returns ``(x, energy, iterations, converged)``.

        With sensors and ``sensor_prior > 0`` the joint angles are first moved to this frame's
        orientations (:meth:`fit_to_sensors`). ``self.last`` keeps ``(corr, R_meas, ok)`` of
        the last correspondence round (the loss detector of :mod:`.hybrid` reads its matched
        fraction and energy terms), whose kernel scale is always ``kernel_scale_m``."""
        self.matcher.set_masks(masks)
        R_meas, ok = self.measured_rotations(sensor_quats)
        use_s = ok is not None
        if use_s and self.cfg.sensor_prior > 0:
            x = self.fit_to_sensors(x, R_meas, ok)
        iters = torch.zeros(x.shape[0], dtype=torch.long)
        conv = torch.zeros(x.shape[0], dtype=torch.bool)
        E = None
        scales = self.cfg.kernel_scales()
        for scale in scales:
            corr = self.correspondences(x)
            sok = ok if use_s else None
            res = levenberg_marquardt(
                x, lambda y, c=corr, s=sok, k=scale: self.linearize(y, c, R_meas, s, k),
                lambda y, c=corr, s=sok, k=scale: self.energy(y, c, R_meas, s, k),
                self.chain.retract, self.skeleton.clamp_to_limits,
                max_iter=self.cfg.lm_iterations, damping=self.cfg.damping)
            step = (res.x - x).abs().amax(-1)
            x, E = res.x, res.cost
            iters += res.iterations
            conv = step < self.cfg.pose_tol
            if bool(conv.all()) and scale == scales[-1]:  # stop only at the final scale
                break
        self.last = (corr, R_meas, ok)
        return x, E, iters, conv

    # ------------------------------------------------------------------ driver API
    @property
    def name(self) -> str:
        return "lht" if self.cfg.use_sensors else "video-local"

    uses_images = False

    def reset(self, sequence, x0: torch.Tensor) -> None:
        """Start on ``sequence`` (a :class:`~posenet_hybrid.data.types.Sequence`) from ``x0 (B, D)``.

        The sensor-to-bone offsets ``R_BS`` (Eq. 4.9) are the sequence's ``sensor_offsets``
        where it has them (estimated before tracking, :func:`~.init.prepare`), else they come
        from the IMU samples of frame 0 and the first start hypothesis; a sensor without
        either gets its offset in :meth:`step`, at its first sample
        (:func:`~posenet_hybrid.sensors.imu.start_offsets`, ``update_offsets``).
        """
        self.x = torch.as_tensor(x0, dtype=torch.float64).reshape(-1, self.skeleton.pose_dim).clone()
        self.history = [self.x]  # the start pose, then every tracked estimate (the prediction's)
        self.R_BS = self.offset_known = None
        self.offset_frame = []
        self._use_imu = self.cfg.use_sensors and self.imu_rig is not None and sequence.imu is not None
        if self._use_imu:
            quats = sequence.imu.quats
            if quats.shape[1] != len(self.sensor_bones):
                raise ShapeError(f"the IMU stream has {quats.shape[1]} sensors, the rig "
                                 f"{len(self.sensor_bones)}")
            R_TB0 = self.chain.bone_rotations(self.x[:1])[0, self.sensor_bones]
            self.R_BS, self.offset_known, self.offset_frame = imu_mod.start_offsets(  # Eq. 4.9
                sequence.sensor_offsets, quats[0].to(torch.float64), R_TB0)

    def start_of_frame(self) -> torch.Tensor:
        """Where the next frame's search starts, ``(B, D)``: with ``motion_prediction`` the
        prediction of :func:`~.dynamics.predict` from each hypothesis' tracked estimates
        (:func:`~.dynamics.motion_history`: the start pose's correction is never
        extrapolated; joint limits by projection), else the last estimate."""
        # the last estimate is self.x, also where a caller replaced it (the hybrid's recovery)
        self.history[-1] = self.x
        if not self.cfg.motion_prediction or len(self.history) < 3:
            return self.x
        pred = [predict(motion_history([h[b] for h in self.history])).mean
                for b in range(self.x.shape[0])]
        return self.skeleton.clamp_to_limits(torch.stack(pred))

    def usable_quats(self, obs) -> torch.Tensor | None:
        """The tracking-sensor quaternions ``(S, 4)`` (w, x, y, z) of ``obs`` this tracker can use:
        NaN (lost) for a sensor whose offset (Eq. 4.9) is not known yet; None without IMUs."""
        q = obs.imu_quats if self._use_imu else None
        if q is None or bool(self.offset_known.all()):
            return q
        return q.masked_fill(~self.offset_known[:, None], float("nan"))

    def step(self, t: int, obs) -> Step:
        """Refine the previous estimate on frame ``t`` (:class:`~posenet_hybrid.data.types.Observation`).

        Sensors whose offset is not known yet are treated as lost (their rows dropped); one
        that has a sample in this frame gets its offset from this frame's estimate, so its
        term counts from the next frame on (event ``"sensor_offsets"``).
        """
        if not obs.has_silhouettes:  # no estimate of this frame: offsets wait for the next
            return Step.held(self.x, "no silhouettes")
        q = obs.imu_quats if self._use_imu else None
        pending = q is not None and not bool(self.offset_known.all())
        self.x, E, k, c = self.track_frame(self.start_of_frame(), obs.masks, self.usable_quats(obs))
        self.history = self.history[-31:] + [self.x]
        events = {}
        if pending:
            R_TB = self.chain.bone_rotations(self.x[:1])[0, self.sensor_bones]
            self.R_BS, self.offset_known, new = imu_mod.update_offsets(
                self.R_BS, self.offset_known, q.to(torch.float64), R_TB)
            if bool(new.any()):
                idx = new.nonzero().flatten().tolist()
                for i in idx:
                    self.offset_frame[i] = t
                events["sensor_offsets"] = idx
        return Step(self.x, E, k, c, events=events)

    def info(self) -> dict:
        """Settings, offsets ``R_BS`` (None for a sensor that never had a sample) and the frame
        each offset was estimated at (``R_BS_frame``; ``"given"``: the sequence's ``sensor_offsets``)."""
        R_BS = None if self.R_BS is None else [
            r.tolist() if bool(ok) else None for r, ok in zip(self.R_BS, self.offset_known, strict=True)]
        return {"config": asdict(self.cfg), "R_BS": R_BS, "R_BS_frame": list(self.offset_frame)}

    def track(self, sequence, x0: torch.Tensor | None = None, frames: int | None = None,
              progress: bool = True) -> TrackResult:
        """:func:`~.driver.run` with this tracker: ``x0 (D,)`` or ``(B, D)`` (default: the
        sequence's ``start_pose``), the first ``frames`` frames."""
        return run(self, sequence, x0, frames, progress)
