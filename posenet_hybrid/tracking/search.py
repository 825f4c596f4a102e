"""The global search of a start pose: locate the person, then anneal over yaw hypotheses and limbs.

Steps 1 and 2 of :mod:`.init`: the root position from the multi-view silhouettes
(:func:`locate_person`), yaw hypotheses and the limbs drawn around the neutral pose, annealed
together on the rendering-free silhouette cost (:func:`search_start_pose`, the G annealer of
§5.5 with Deutscher's partitions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh
from ..body.pose import heading, upright_pose
from ..errors import ConfigError
from ..observations.likelihoods import SilhouetteCost
from .annealing import AnnealingConfig, anneal, diffuse

__all__ = ["SearchSettings", "limits_grid", "locate_person", "search_start_pose", "sweep_limb"]


def locate_person(cameras, masks: torch.Tensor) -> torch.Tensor:
    """The world point ``(3,)`` closest to the viewing rays through the masks' centroids.

    Args:
        cameras: :class:`~posenet_hybrid.geometry.camera.CameraRig` (``C`` cameras).
        masks: ``(C, H, W)`` silhouettes of one frame.

    Raises:
        ConfigError: fewer than two cameras see any foreground.
    """
    m = torch.as_tensor(masks).bool()
    A = torch.zeros(3, 3, dtype=torch.float64)
    b = torch.zeros(3, dtype=torch.float64)
    seen = 0
    for c in range(len(cameras)):
        fg = torch.nonzero(m[c]).double()
        if not len(fg):
            continue
        uv = fg.mean(0).flip(-1)[None]                                   # (1, 2) pixel (x, y)
        n, _ = cameras[c].double().pixel_rays(uv)                        # unit direction
        d = n[0] / n[0].norm()
        o = cameras[c].double().center
        P = torch.eye(3, dtype=torch.float64) - d[:, None] * d[None]
        A += P
        b += P @ o
        seen += 1
    if seen < 2:
        raise ConfigError(f"only {seen} camera(s) see the person in the first frame; need 2 to "
                          f"locate them")
    return torch.linalg.solve(A, b)


@dataclass
class SearchSettings:
    """The global search of the start pose: particles × layers of the annealer, yaw hypotheses."""

    n_particles: int = 300
    n_layers: int = 12
    yaw_step_deg: float = 15.0
    yaw_range_deg: float = 45.0      # around an approximate start pose; all around without one
    limb_spread: float = 0.35         # rad, std of the limb angles drawn around the neutral pose
    root_spread: float = 0.05         # m
    samples: int = 500                # surface samples per camera of the silhouette cost
    # grid hypotheses per limb swept before its partition (sweep_limb; 0: no sweep). Off by default:
    # on the indoor v2 frames it lowered the silhouette cost by a third (15 of 15 frames) but not
    # the arm error (260 -> 276 mm mean; arms put over the torso); RESULTS.md, benchmark v2, session 8
    sweep_budget: int = 0
    seed: int = 0
    offset_frames: int = 6            # frames (frame 0 included) whose fitted poses give the offsets
    offset_window: int = 50           # ... spread over the first this many frames
    offset_inlier_deg: float = 25.0   # estimates of one sensor that agree (consensus_offsets)
    offset_check_margin: float = 0.1  # relative energy by which another candidate must beat the largest
    # limb sensors whose fitted frames disagree: this many offsets on SO(3) scored too
    # (offsets.py step 5; 0: off, the default: measured a lottery, RESULTS.md session 14)
    offset_limb_candidates: int = 0
    # the chosen offsets fitted with the frames' poses (offsets.py step 6): "on", "off", or "auto":
    # on where the masks hold clutter (bodyfit.masks_have_clutter), whose per-frame fits disagree
    offset_refinement: str = "auto"
    offset_refinement_iterations: int = 80   # its Adam steps (outdoor v2: 40/80/200 -> 25.1/24.5/24.6 deg)
    # the uncertain offsets (fewer than half of the fitted frames agree) re-estimated by tracking
    # (offsets.py step 7): "on", "off", or "auto": where the masks hold no clutter (on the noisy
    # outdoor masks it tipped either way: walking_1 30.3 -> 32.2 deg, soccer_1 27.3 -> 21.2)
    offset_tracking: str = "auto"
    offset_tracking_frames: int = 50      # the tracked window (frames 0 ... this − 1)
    offset_tracking_iterations: int = 5   # alternations of tracking and the offsets' mean
    offset_tracking_lambda: float = 0.1   # λ (Eq. 4.6) of those tracks: the video decides, the IMU anchors
    start_refinement: int = 3         # hybrid LM passes on frame 0 with the agreed offsets

    def __post_init__(self):
        for name in ("offset_refinement", "offset_tracking"):
            if getattr(self, name) not in ("auto", "on", "off"):
                raise ConfigError(f"{name} must be 'auto', 'on' or 'off', got {getattr(self, name)!r}")
        if (self.offset_tracking_frames < 2 or self.offset_tracking_iterations < 1
                or self.offset_tracking_lambda < 0):
            raise ConfigError(f"offset_tracking_frames must be >= 2, offset_tracking_iterations >= 1 and "
                              f"offset_tracking_lambda >= 0, got {self.offset_tracking_frames}, "
                              f"{self.offset_tracking_iterations}, {self.offset_tracking_lambda}")
        if not 0 <= self.offset_check_margin < 1:
            raise ConfigError(f"offset_check_margin must be in [0, 1), got {self.offset_check_margin}")
        if self.sweep_budget < 0 or self.offset_limb_candidates < 0:
            raise ConfigError(f"sweep_budget and offset_limb_candidates must be >= 0, got "
                              f"{self.sweep_budget}, {self.offset_limb_candidates}")
        if (self.offset_frames < 1 or self.offset_window < 1 or self.start_refinement < 0
                or self.offset_refinement_iterations < 1):
            raise ConfigError(f"offset_frames, offset_window and offset_refinement_iterations must be "
                              f">= 1 and start_refinement >= 0, got {self.offset_frames}, "
                              f"{self.offset_window}, {self.offset_refinement_iterations}, "
                              f"{self.start_refinement}")


def search_start_pose(body: BodyMesh, cameras, masks: torch.Tensor, approx: torch.Tensor | None = None,
                      settings: SearchSettings | None = None, cost: SilhouetteCost | None = None
                      ) -> tuple[torch.Tensor, dict]:
    """The start pose ``(D,)`` of frame 0 by annealing over yaw hypotheses and limbs (step 2 above).

    Args:
        body: the body to search with (the template or a fitted one).
        cameras: the calibration.
        masks: ``(C, H, W)`` silhouettes of frame 0.
        approx: an approximate start pose (its root position and heading are kept as the
            centre of the search); None: locate the person and search all headings.
        cost: the :class:`~posenet_hybrid.observations.likelihoods.SilhouetteCost` of ``body``
            on ``masks`` with the settings' ``samples`` and ``seed``, if the caller has it
            (None: made here).

    Returns:
        ``(pose, info)``: the best pose and ``{"root", "yaws_deg", "energy"}``.
    """
    cfg = settings or SearchSettings()
    skel = body.skeleton
    gen = torch.Generator().manual_seed(cfg.seed)
    if approx is not None:
        x_ap = torch.as_tensor(approx, dtype=torch.float64)
        root = KinematicChain(skel, torch.float64).joint_positions(x_ap[None])[0, 0]
        y0 = float(heading(x_ap))
        k = int(cfg.yaw_range_deg // cfg.yaw_step_deg)
        yaws = [y0 + math.radians(cfg.yaw_step_deg * i) for i in range(-k, k + 1)]
    else:
        root = locate_person(cameras, masks)
        n = int(round(360 / cfg.yaw_step_deg))
        yaws = [2 * math.pi * i / n for i in range(n)]
    N = cfg.n_particles
    lo, hi = skel.limits()
    per = torch.arange(N) % len(yaws)
    jitter = torch.randn(N, 3, generator=gen, dtype=torch.float64) * cfg.root_spread
    jitter[: len(yaws)] = 0.0
    x = upright_pose(skel, root + jitter, torch.tensor(yaws, dtype=torch.float64)[per])
    limbs = cfg.limb_spread * torch.randn(N, skel.pose_dim - 6, generator=gen, dtype=torch.float64)
    limbs[: len(yaws)] = 0.0                     # the neutral pose at every heading
    x[:, 6:] = torch.maximum(torch.minimum(limbs, hi[6:]), lo[6:])
    parts = _partitions(skel)
    cost = cost or SilhouetteCost(body, cameras, masks, n_samples=cfg.samples, seed=cfg.seed)
    sweeps = _limb_sweeps(skel) if cfg.sweep_budget else []

    def energy(p):
        p = skel.clamp_to_limits(p)
        return cost(p.float()).double(), p

    # partitioned annealing (Deutscher's partitions): the root and torso first with the limbs as
    # drawn, then the legs, then the arms and head, each stage diffusing only its own DoFs; a
    # stage's limbs are first swept over their whole range (sweep_limb)
    best, best_e = x[0], float("inf")
    for part, dims in enumerate(parts):
        mask = torch.zeros(skel.pose_dim, dtype=torch.float64)
        mask[dims] = 1.0
        limbs = [d for p, d in sweeps if p == part]
        if limbs:
            x = best.expand(N, -1).clone()
            for d in limbs:
                top, e_top = sweep_limb(energy, x[0], d, lo, hi, cfg.sweep_budget, N)
                pick = torch.randperm(N, generator=gen) % len(top)
                pick[0] = 0                          # particle 0: every limb at its best
                x[:, d] = top[pick]
                best_e, best = float(e_top[0]), x[0].clone()

        def diffusion(p, cov, mask=mask):
            return diffuse(p, cov * mask[:, None] * mask[None], gen)

        res = anneal(energy, x, AnnealingConfig(n_particles=N, n_layers=cfg.n_layers, alpha=0.3), gen,
                     diffusion=diffusion)
        x = res.poses
        k = int(res.energies.argmin())
        if float(res.energies[k]) < best_e:
            best_e, best = float(res.energies[k]), res.poses[k]
    return best, {"root": root.tolist(), "yaws_deg": [math.degrees(y) for y in yaws], "energy": best_e}


def limits_grid(lo: torch.Tensor, hi: torch.Tensor, dims: list[int], n: int) -> torch.Tensor:
    """``(n^len(dims), len(dims))`` float64: every combination of ``n`` evenly spaced values of
    each DoF in ``dims`` over its joint limits ``lo[d] … hi[d]`` (radians), ends included."""
    axes = [torch.linspace(float(lo[d]), float(hi[d]), n, dtype=torch.float64) for d in dims]
    return torch.cartesian_prod(*axes).reshape(-1, len(dims))


def sweep_limb(energy, pose: torch.Tensor, dims: list[int], lo: torch.Tensor, hi: torch.Tensor,
               budget: int, keep: int, chunk: int = 2048) -> tuple[torch.Tensor, torch.Tensor]:
    """The best values of one limb's DoFs over a grid of their whole range, the rest of ``pose`` fixed.

    A start pose drawn around the neutral pose (arms down) cannot anneal to an arm raised
    overhead: the diffusion of Eq. 5.37 follows the particles' own spread. Each limb's
    proximal DoFs (shoulder and elbow, hip and knee) are therefore first evaluated on a
    regular grid of ``n`` levels per DoF over their joint limits (``n^len(dims) ≤ budget``),
    plus the limb as it is in ``pose``.

    Args:
        energy: ``(B, D) -> (energies (B,), poses)``, the search's cost.
        pose: ``(D,)`` float64, the pose of the rest of the body.
        dims: indices of the limb's DoFs in the pose vector.
        lo, hi: ``(D,)`` joint limits (radians).
        budget: the largest number of grid hypotheses.
        keep: how many of the best to return.
        chunk: hypotheses per cost call.

    Returns:
        ``(values (k, len(dims)), energies (k,))``, best first, ``k = min(keep, hypotheses)``.
    """
    n = max(2, int(math.floor(budget ** (1.0 / len(dims)) + 1e-9)))
    values = torch.cat([pose[dims][None], limits_grid(lo, hi, dims, n)])
    hyp = pose.expand(len(values), -1).clone()
    hyp[:, dims] = values
    e = torch.cat([energy(hyp[i:i + chunk])[0] for i in range(0, len(hyp), chunk)])
    e = torch.where(torch.isfinite(e), e, torch.full_like(e, float("inf")))
    order = torch.argsort(e, stable=True)[:keep]
    return values[order], e[order]


def _limb_sweeps(skel) -> list[tuple[int, list[int]]]:
    """``(partition index, DoF indices)`` of each limb swept by :func:`sweep_limb`: per side the
    hip and knee DoFs (legs, partition 1) and the shoulder and elbow DoFs (arms, partition 2)."""
    out = []
    for part, words in ((1, ("hip", "knee")), (2, ("shoulder", "elbow"))):
        for side in ("left", "right"):
            dims = [6 + i for i, d in enumerate(skel.dof_names)
                    if d.startswith(f"{side}_") and any(w in d for w in words)]
            if dims:
                out.append((part, dims))
    return out


def _partitions(skel) -> list[list[int]]:
    """DoF index groups of the partitioned search: root + spine, legs, arms + neck/head."""
    legs = ("hip", "thigh", "knee", "shin", "ankle", "foot", "toe")
    arms = ("clavicle", "sternoclavicular", "shoulder", "upper_arm", "elbow", "forearm", "wrist", "hand",
            "neck", "head", "knuckles", "finger")
    part = {"legs": [], "arms": [], "torso": list(range(6))}
    for i, d in enumerate(skel.dof_names):
        k = 6 + i
        if any(w in d for w in legs):
            part["legs"].append(k)
        elif any(w in d for w in arms):
            part["arms"].append(k)
        else:
            part["torso"].append(k)
    return [part["torso"], part["legs"], part["arms"]]
