"""Local + global tracking: the local hybrid tracker with IK-sampling recovery (``--tracker hybrid``).

The thesis' conclusion (ch. 7) names the combination of its two trackers as future work:
the local hybrid tracker (LHT, ch. 4) is precise and fast but loses the body when it moves
more between frames than its contour matches reach (a jump's take-off: the IMUs carry no
translation); the IK sampling tracker (P, ch. 5, Alg. 2) does not lose the body but its
particles stay coarse. :class:`HybridTracker` runs them together, in one of two modes
(:attr:`HybridConfig.mode`):

``"local"`` (default)
    Every frame an LHT step (Eq. 4.6–4.8, Levenberg-Marquardt). A :class:`LossDetector`
    compares the signals the LHT already has — the fraction of matched contour points, the
    video energy ``E_video`` (Eq. 4.7), the sensor residual ``E_sens`` (Eq. 4.10) — with their
    running levels (the median over the last tracked frames), and the root's displacement
    with a plausible speed. When it fires, a **recovery**: an IK-sampling search on the
    sensor manifold (Alg. 2 with ``particles`` × ``layers``; with video only, annealing over
    the full pose), its particles drawn around the prediction and around the local estimate;
    its best ``refine`` particles and its estimate are refined by the LHT's
    Levenberg-Marquardt frame fit, and the winner among them (refined and as found) and the
    local estimate is the pose of lowest **joint energy** (:meth:`HybridTracker.joint_energy`)
    ``E_J = E_silh + λ E_sens``, with ``E_silh`` the rendering-free silhouette cost
    (:class:`~posenet_hybrid.observations.likelihoods.SilhouetteCost`, the ``λ1 E_silh`` term
    of Eq. 5.36) and ``E_sens`` of Eq. 4.10, both in [0, 1]. A recovery that finds nothing
    better keeps the local estimate and flags the frame.

    **Fallback**: when the detector has fired in more than ``fallback_rate`` of the last
    ``window`` frames (counted from ``window / 2`` frames on), the local tracker does not hold
    this recording (noisy outdoor masks, a body it cannot follow): from then on the sequence
    is tracked by the search alone with the full settings of ``ikst:`` (P: 200 × 15, the
    weighted-mean estimate of Eq. 5.39), whose particles start around the current estimate
    (event ``"fallback"``). Only where P runs (an IMU rig with the manifold map): its
    full-space stand-in GS loses the body itself (indoor jump, 400 frames: 10.0° with a
    fallback to GS at frame 175, 5.0° without).

Events in ``TrackResult.info["events"]`` (per frame): ``"loss"`` (the detector's reasons),
``"recovery"`` (``"particles"`` when a refined particle won, ``"kept local"`` when the local
estimate did); ``info["hybrid"]`` counts them. Poses ``(B, D)`` float64 (root twist, joint
angles; Eq. 2.54); quaternions (w, x, y, z).
"""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import ClassVar, NamedTuple

import torch

from ..errors import ConfigError, ShapeError
from ..settings import YAMLSettings, parse_overrides, read_settings_file
from .driver import run
from .dynamics import motion_history, predict
from .local import LHTConfig, LocalHybridTracker
from .result import Step, TrackResult
from .sampling import IKSamplingTracker, IKSTConfig

__all__ = ["HybridConfig", "HybridTracker", "LossDetector", "LossSignals", "hybrid_settings",
           "make_hybrid"]

MODES = ("local", "global")
SECTIONS = ("hybrid", "lht", "ikst")


@dataclass
class HybridConfig(YAMLSettings):
    """Settings of :class:`HybridTracker` (``configs/hybrid.yaml``, section ``hybrid:``; its
    ``lht:`` and ``ikst:`` sections set the two trackers inside).

    Attributes:
        mode: ``"local"`` (LHT every frame, IK-sampling recovery on a loss) or ``"global"``
            (few-particle IK sampling every frame, refined locally).
        particles, layers: the IK-sampling search of a recovery (or of every frame in
            ``"global"`` mode): particles × annealing layers.
        refine: best particles refined by Levenberg-Marquardt (besides the search's estimate).
        lambda_joint: λ of the joint energy ``E_silh + λ E_sens`` that chooses the winner.
        spread_m, spread_rad, spread_joint_rad: std of the recovery's particle cloud around
            its two centres: root translation (metres), root rotation and joint angles (radians;
            small: the IMUs keep the limbs, the root is what the local tracker loses).
        window: frames of the running levels of the loss detector.
        warmup: tracked frames before the relative tests of the detector apply.
        energy_ratio, energy_floor: loss when ``E_video`` > max(floor, ratio × its level).
        energy_max: loss when ``E_video`` exceeds this, whatever the level.
        matched_drop: loss when the matched fraction falls below its level − this.
        matched_min: loss when the matched fraction falls below this, whatever the level.
        sensor_ratio, sensor_floor: loss when ``E_sens`` > max(floor, ratio × its level).
        max_root_speed: loss when the root moves faster than this (m/s) between frames.
        fallback_rate: in ``"local"`` mode, track with the full search alone (P with the ``ikst``
            settings; never GS or G) once more than this fraction of the last ``window`` frames
            were losses; 1 never falls back.
        seed: seeds the particle search.
    """

    SECTION: ClassVar[str] = "hybrid"

    mode: str = "local"
    particles: int = 50
    layers: int = 5
    refine: int = 4
    lambda_joint: float = 0.5
    spread_m: float = 0.08
    spread_rad: float = 0.1
    spread_joint_rad: float = 0.02
    window: int = 20
    warmup: int = 3
    energy_ratio: float = 1.5
    energy_floor: float = 0.12
    energy_max: float = 0.2
    matched_drop: float = 0.06
    matched_min: float = 0.8
    sensor_ratio: float = 4.0
    sensor_floor: float = 0.005
    max_root_speed: float = 4.0
    fallback_rate: float = 0.5
    seed: int = 0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.particles < 2 or self.layers < 1 or self.refine < 0:
            raise ConfigError("need particles ≥ 2, layers ≥ 1, refine ≥ 0")
        if self.window < 1 or self.warmup < 0 or self.max_root_speed <= 0:
            raise ConfigError("need window ≥ 1, warmup ≥ 0, max_root_speed > 0")
        if not 0 < self.fallback_rate <= 1:
            raise ConfigError(f"fallback_rate must be in (0, 1], got {self.fallback_rate}")


def hybrid_settings(config=None, overrides=()) -> dict:
    """``{"hybrid": …, "lht": …, "ikst": …}`` settings dicts of the hybrid tracker: the
    defaults < the YAML file ``config`` (its sections ``hybrid:``, ``lht:``, ``ikst:``, each
    optional) < ``overrides`` (``key=value`` of :class:`HybridConfig`, or ``lht.key=value`` /
    ``ikst.key=value`` for the trackers inside)."""
    data = {}
    if config is not None:
        data = read_settings_file(config)
        if not isinstance(data, dict) or not set(data) <= set(SECTIONS):
            raise ConfigError(f"{config}: the hybrid settings file has sections hybrid:, lht:, "
                              f"ikst: only, got {sorted(data) if isinstance(data, dict) else data!r}")
    sets: dict[str, list] = {"hybrid": [], "lht": [], "ikst": []}
    for kv in overrides or ():
        key = str(kv).split("=", 1)[0]
        part, _, rest = key.partition(".")
        if rest and part in ("lht", "ikst"):
            sets[part].append(str(kv)[len(part) + 1:])
        else:
            sets["hybrid"].append(kv)
    out = {}
    for name, cls in (("hybrid", HybridConfig), ("lht", LHTConfig), ("ikst", IKSTConfig)):
        section = cls.check_dict(data.get(name) or {}, source=config)  # errors name the file
        out[name] = cls.from_dict({**section, **parse_overrides(cls, sets[name])},
                                  source="--set" if sets[name] else config).to_dict()
    return out


def make_hybrid(sequence, config=None) -> HybridTracker:
    """A :class:`HybridTracker` for ``sequence`` (its body, cameras, IMU rig) with settings
    ``config``: None (the defaults), a YAML file (:func:`hybrid_settings`), a dict of
    sections ``{"hybrid": {...}, "lht": {...}, "ikst": {...}}`` (each optional, naming the
    fields it changes) or a flat dict of :class:`HybridConfig` fields."""
    if config is None or isinstance(config, (str, Path)):
        parts = hybrid_settings(config)
    elif not isinstance(config, dict):
        raise ConfigError(f"hybrid settings must be a YAML path or a dict, got {type(config).__name__}")
    elif config and set(config) <= set(SECTIONS):
        parts = config
    else:
        parts = {"hybrid": config}
    return HybridTracker(sequence.body(), sequence.cameras, sequence.rig,
                         HybridConfig.from_dict(parts.get("hybrid") or {}),
                         LHTConfig.from_dict(parts.get("lht") or {}),
                         IKSTConfig.from_dict(parts.get("ikst") or {}))


def search_method(skeleton, imu_rig) -> str:
    """The search of a recovery: ``ikst`` (the manifold of Eq. 5.8) where the IMU rig admits the
    manifold map (one free ball joint per sensor branch, §5.4.1), else ``global-sensor-cost``
    (the full pose with the sensor term in the energy, §5.5); ``video-global`` without IMUs."""
    from .manifold import plan_branches

    if imu_rig is None:
        return "video-global"
    try:
        plan_branches(skeleton, imu_rig)
    except ConfigError:
        return "global-sensor-cost"
    return "ikst"


class LossSignals(NamedTuple):
    """What the LHT knows of a frame's estimate: the fraction of matched contour slots, the
    video energy (Eq. 4.7), the sensor energy (Eq. 4.10; 0 without sensors), the root's
    displacement from the previous estimate (metres)."""

    matched: float
    video: float
    sensor: float
    root_step: float


class LossDetector:
    """Whether the local tracker has lost the body, from :class:`LossSignals` per frame.

    Tests (reasons returned by :meth:`check`): the video energy above
    ``max(energy_floor, energy_ratio × level)`` or above ``energy_max``; the matched fraction
    below ``level − matched_drop`` or below ``matched_min``; the sensor energy above
    ``max(sensor_floor, sensor_ratio × level)``; the root faster than ``max_root_speed``.
    A level is the median over the last ``window`` frames :meth:`accept` was given (the
    frames judged tracked); the relative tests start after ``warmup`` of them.

    Args:
        cfg: :class:`HybridConfig`.
        fps: the sequence's frame rate (for the root speed).
    """

    def __init__(self, cfg: HybridConfig, fps: float):
        if not fps > 0:
            raise ConfigError(f"the loss detector needs fps > 0, got {fps!r}")
        self.cfg, self.fps = cfg, float(fps)
        self.levels: deque[LossSignals] = deque(maxlen=cfg.window)

    def level(self, name: str) -> float:
        """The running median of one signal (NaN before any accepted frame)."""
        vals = [getattr(s, name) for s in self.levels]
        return statistics.median(vals) if vals else float("nan")

    def check(self, s: LossSignals) -> list[str]:
        """The reasons (possibly none) why ``s`` says the body is lost."""
        c = self.cfg
        why = []
        if s.root_step > c.max_root_speed / self.fps:
            why.append("root jump")
        relative = len(self.levels) >= max(c.warmup, 1)
        if s.video > c.energy_max or (relative and s.video > max(c.energy_floor,
                                                                 c.energy_ratio * self.level("video"))):
            why.append("video energy")
        if s.matched < c.matched_min or (relative and s.matched < self.level("matched") - c.matched_drop):
            why.append("matched contour")
        if relative and s.sensor > max(c.sensor_floor, c.sensor_ratio * self.level("sensor")):
            why.append("sensor residual")
        return why

    def accept(self, s: LossSignals) -> None:
        """Count ``s`` (a frame judged tracked) into the running levels."""
        self.levels.append(s)


class HybridTracker:
    """The LHT with IK-sampling recovery (``mode="local"``) or IK sampling refined locally
    (``mode="global"``); see the module docstring.

    Args:
        body: the subject's :class:`~posenet_hybrid.body.mesh.BodyMesh`.
        cameras: the :class:`~posenet_hybrid.geometry.camera.CameraRig`.
        imu_rig: :class:`~posenet_hybrid.sensors.imu.IMURig` of the tracking sensors, or None
            (video only: the video-only LHT and the full-space annealer G).
        config: :class:`HybridConfig`.
        lht: :class:`LHTConfig` of the local tracker inside.
        ikst: :class:`IKSTConfig` of the search inside (its particles, layers and seed are
            replaced by ``config``'s, its method by :func:`search_method`'s).
    """

    name = "hybrid"
    uses_images = False

    def __init__(self, body, cameras, imu_rig=None, config: HybridConfig | None = None,
                 lht: LHTConfig | None = None, ikst: IKSTConfig | None = None):
        self.cfg = config or HybridConfig()
        lcfg = replace(lht or LHTConfig())
        if imu_rig is None:
            lcfg.use_sensors = False
        self.local = LocalHybridTracker(body, cameras, imu_rig, lcfg)
        rig = imu_rig if lcfg.use_sensors else None  # the rig the searches read
        # the hybrid reads no colour images (uses_images False): its searches score silhouettes only
        icfg = replace(ikst or IKSTConfig(), method=search_method(body.skeleton, rig),
                       appearance_weight=0.0)
        self.search = IKSamplingTracker(body, cameras, rig, replace(
            icfg, n_particles=self.cfg.particles, n_layers=self.cfg.layers, seed=self.cfg.seed))
        # the fallback: the search with the full ikst settings (P), its own particle set
        self.full = IKSamplingTracker(body, cameras, rig, icfg)
        self.chain = self.local.chain
        self.skeleton = self.local.skeleton
        self.detector: LossDetector | None = None
        self.counts = {"losses": 0, "recovered": 0, "kept_local": 0, "fallback_frame": None}
        self.recent: deque[bool] = deque(maxlen=self.cfg.window)

    # ------------------------------------------------------------------ energies
    def joint_energy(self, x: torch.Tensor, R_meas, ok) -> torch.Tensor:
        """``E_J (B,) = E_silh(x) + λ E_sens(x)`` (Eq. 5.36's silhouette term, Eq. 4.10) of poses
        ``x (B, D)`` on the current frame (the search's silhouette cost holds its masks);
        ``R_meas (S, 3, 3)`` / ``ok (S,)`` from :meth:`LocalHybridTracker.measured_rotations`
        (None: video only)."""
        E = self.search.cost(x.float()).double()
        if ok is not None:
            E = E + self.cfg.lambda_joint * self.local.sensor_energy(x, R_meas, ok)
        return E

    def signals(self, x_prev: torch.Tensor, index: int = 0) -> LossSignals:
        """:class:`LossSignals` of hypothesis ``index`` of the LHT's last frame fit
        (``self.local.last``), ``x_prev (D,)`` the previous estimate."""
        corr, R_meas, ok = self.local.last
        one = tuple(c[index:index + 1] for c in corr)
        x = self.local.x[index:index + 1]
        Ev, Es = self.local.energy_terms(x, one, R_meas, ok)
        root = self.chain.joint_positions(torch.stack([x_prev, x[0]]))[:, 0]
        return LossSignals(float(one[3].double().mean()), float(Ev[0]), float(Es[0]),
                           float((root[1] - root[0]).norm()))

    # ------------------------------------------------------------------ driver API
    def reset(self, sequence, x0: torch.Tensor) -> None:
        """Start on ``sequence`` from one start pose ``x0 (D,)`` or ``(1, D)``: both trackers
        reset (the sensor offsets of Eq. 4.9 from frame 0), the detector emptied."""
        x = torch.as_tensor(x0, dtype=torch.float64).reshape(-1, self.skeleton.pose_dim)
        if x.shape[0] != 1:
            raise ShapeError(f"the hybrid tracker takes one start pose (D,), got {x.shape[0]} hypotheses")
        self.local.reset(sequence, x)
        if sequence.imu is None and self.search.cfg.method != "video-global":  # video only: G
            for name in ("search", "full"):
                s = getattr(self, name)
                setattr(self, name, IKSamplingTracker(s.body, s.cameras, None,
                                                      replace(s.cfg, method="video-global")))
        self.search.reset(sequence, x)
        self._sequence = sequence
        self.detector = LossDetector(self.cfg, sequence.fps)
        self.gen = torch.Generator().manual_seed(self.cfg.seed)
        self.counts = {"losses": 0, "recovered": 0, "kept_local": 0, "fallback_frame": None}
        self.recent = deque(maxlen=self.cfg.window)

    def step(self, t: int, obs) -> Step:
        """Frame ``t``: see the module docstring for the two modes."""
        if not obs.has_silhouettes:
            st = Step.held(self.local.x, "no silhouettes")
            self.search.history.append(self.local.x[0].clone())
            return st
        if self.cfg.mode == "global":
            return self._global_step(t, obs)
        if self.counts["fallback_frame"] is not None:
            return self._fallback_step(t, obs)
        x_prev = self.local.x[0].clone()
        st = self.local.step(t, obs)
        sig = self.signals(x_prev)
        why = self.detector.check(sig)
        self.recent.append(bool(why))
        if (self.full.cfg.method == "ikst" and self.cfg.fallback_rate < 1
                and len(self.recent) >= max(1, self.cfg.window // 2)
                and sum(self.recent) > self.cfg.fallback_rate * len(self.recent)):
            return self._start_fallback(t, obs, x_prev, st, why)
        if not why:
            self.detector.accept(sig)
            self.search.history.append(self.local.x[0].clone())
            return st
        self.counts["losses"] += 1
        events = dict(st.events)
        events["loss"] = why
        x_local = self.local.x.clone()
        cloud = self._recovery_cloud(x_local[0])
        won, E, k, c, _ = self._search_and_refine(t, obs, x_local, cloud)
        if won:
            self.counts["recovered"] += 1
            events["recovery"] = "particles"
            if self.local.last is not None:  # a refined particle won: its signals may count
                sig = self.signals(x_prev, 0)
                if not self.detector.check(sig):
                    self.detector.accept(sig)
        else:
            self.counts["kept_local"] += 1
            events["recovery"] = "kept local"
        return Step(self.local.x.clone(), E, k, c, flagged=not won, events=events)

    def _start_fallback(self, t: int, obs, x_prev: torch.Tensor, st: Step, why: list) -> Step:
        """Hand the sequence to the full search (P): its particles around the last estimate, its
        history the estimates so far, the sensor offsets of the local tracker."""
        self.counts["fallback_frame"] = t
        self.counts["losses"] += 1
        full = self.full
        full.reset(self._sequence, x_prev[None])  # the silhouette cost, the generator
        full.particles = x_prev[None] + full.cfg.spread * torch.randn(
            full.cfg.n_particles, self.skeleton.pose_dim, generator=full.gen, dtype=torch.float64)
        full.history = list(self.search.history)
        self._sync_offsets(self.local, full)
        out = self._fallback_step(t, obs)
        out.events = {**st.events, **out.events, "loss": why,
                      "fallback": f"more than {self.cfg.fallback_rate:.0%} of the last "
                                  f"{self.cfg.window} frames lost: the full search (P) tracks alone"}
        return out

    def _fallback_step(self, t: int, obs) -> Step:
        """A frame of the full search alone; the local tracker and the recovery search follow."""
        st = self.full.step(t, obs)
        self.local.x = st.poses.reshape(1, -1).to(torch.float64).clone()
        self.search.history.append(self.local.x[0].clone())
        self._sync_offsets(self.full, self.local)
        return st

    def _recovery_cloud(self, x_local: torch.Tensor) -> torch.Tensor:
        """``(N, D)`` particles for the search: half around the last estimate (the annealer
        drifts them to the prediction), half around the local estimate minus that drift (so
        they land around it); spread ``spread_m`` / ``spread_rad`` / ``spread_joint_rad``."""
        cfg, N = self.cfg, self.cfg.particles
        hist = self.search.history
        drift = predict(motion_history(hist)).mean - hist[-1]
        centres = torch.stack([hist[-1], x_local - drift])[torch.arange(N) % 2]
        scale = torch.full((self.skeleton.pose_dim,), cfg.spread_joint_rad, dtype=torch.float64)
        scale[:3] = cfg.spread_m  # the retraction's increment: translation, rotation, joint angles
        scale[3:6] = cfg.spread_rad
        dx = scale * torch.randn(N, self.skeleton.pose_dim, generator=self.gen, dtype=torch.float64)
        dx[0] = 0.0
        dx[1] = 0.0
        return self.skeleton.clamp_to_limits(self.chain.retract(centres, dx))

    def _sync_offsets(self, src, dst) -> None:
        """``dst`` takes the sensor offsets (Eq. 4.9) of ``src`` (the manifold map rebuilt)."""
        if src.R_BS is None:
            return
        changed = (dst.R_BS is None or not torch.equal(dst.offset_known, src.offset_known)
                   or not torch.equal(dst.R_BS, src.R_BS))
        dst.R_BS, dst.offset_known = src.R_BS.clone(), src.offset_known.clone()
        dst.offset_frame = list(src.offset_frame)
        if changed and isinstance(dst, IKSamplingTracker):
            dst.strategy.prepare(dst)

    def _search_and_refine(self, t, obs, x_local: torch.Tensor | None, cloud: torch.Tensor | None):
        """The IK-sampling search of frame ``t`` (from ``cloud (N, D)``, or the search's own
        particles when None), its ``refine`` best particles and its estimate refined by the LHT,
        the winner of lowest :meth:`joint_energy` among them (refined and unrefined) and
        ``x_local (1, D)``.

        Returns ``(won, energy (1,), iterations (1,), converged (1,), events)``; ``won`` is False
        when ``x_local`` stayed the best; ``events`` are the search's (new sensor offsets).
        ``self.local.x`` and the search's history end at the winner.
        """
        srch, loc = self.search, self.local
        self._sync_offsets(loc, srch)
        if cloud is not None:
            srch.particles = cloud
        st = srch.step(t, obs)
        if st.flagged:  # the search found no finite pose: the local estimate stands
            keep = x_local if x_local is not None else loc.x
            srch.history[-1] = keep[0].clone()
            loc.x = keep.clone()
            return False, st.energy, st.iterations, st.converged, st.events
        res = srch.last_result
        k = min(self.cfg.refine, res.energies.numel())
        best = res.poses[torch.topk(-res.energies, k).indices]
        cands = torch.cat([st.poses.reshape(1, -1), best]).to(torch.float64)
        q = loc.usable_quats(obs)
        own = loc.last
        refined, _, its, conv = loc.track_frame(cands, obs.masks, q)
        R_meas, ok = loc.measured_rotations(q)
        # the pool: [x_local,] the refined candidates, the candidates as the search left them
        lead = 0 if x_local is None else 1
        pool = torch.cat(([x_local] if x_local is not None else []) + [refined, cands])
        E = self.joint_energy(pool, R_meas, ok)
        E = torch.where(torch.isfinite(E), E, torch.full_like(E, float("inf")))
        i = int(E.argmin())
        j = i - lead  # index among the refined candidates (< 0: x_local; ≥ len: unrefined)
        k_w, c_w = torch.zeros(1, dtype=torch.long), torch.zeros(1, dtype=torch.bool)
        if 0 <= j < len(cands):  # the LHT's bookkeeping of the winner (the signals read local.last)
            corr, Rm, okk = loc.last
            loc.last = (tuple(c[j:j + 1] for c in corr), Rm, okk)
            k_w, c_w = its[j:j + 1], conv[j:j + 1]
        else:
            loc.last = own if j < 0 else None
        loc.x = pool[i:i + 1].clone()
        srch.history[-1] = pool[i].clone()
        return j >= 0, E[i:i + 1], k_w, c_w, st.events

    def _global_step(self, t: int, obs) -> Step:
        """``mode="global"``: the search with its own particles, refined locally."""
        _, E, k, c, events = self._search_and_refine(t, obs, None, None)
        self._sync_offsets(self.search, self.local)  # offsets the search estimated this frame
        return Step(self.local.x.clone(), E, k, c, events=dict(events))

    def info(self) -> dict:
        """Settings of the hybrid tracker and of the two inside, the sensor offsets and the
        counts of losses and recoveries."""
        inner = self.local.info()
        return {"config": {"hybrid": asdict(self.cfg), "lht": asdict(self.local.cfg),
                           "ikst": asdict(self.search.cfg)},
                "R_BS": inner["R_BS"], "R_BS_frame": inner["R_BS_frame"], "hybrid": dict(self.counts)}

    def track(self, sequence, x0: torch.Tensor | None = None, frames: int | None = None,
              progress: bool = True) -> TrackResult:
        """:func:`~.driver.run` with this tracker: one start pose ``x0 (D,)`` (default: the
        sequence's ``start_pose``), the first ``frames`` frames."""
        return run(self, sequence, x0, frames, progress)
