"""Start without the truth: find the person, fit the body and the start pose, then track.

The trackers need a body and a pose of frame 0. A user has neither exactly; the
synthetic benchmark of version 2 gives neither (BENCHMARK.md). :func:`prepare` gets them:

1. **where** (no start pose): the root position from the multi-view silhouettes — the
   point closest, in the least-squares sense, to the viewing rays through the masks'
   centroids (:func:`locate_person`);
2. **which way** and **the limbs**: yaw hypotheses (all around without a start pose,
   ±45° around an approximate one), limbs drawn around the neutral pose, all annealed
   together over the full pose on the rendering-free silhouette cost
   (:class:`~posenet_hybrid.observations.likelihoods.SilhouetteCost`, the G annealer of
   §5.5) (:func:`search_start_pose`);
3. **the body and the pose**: the shape (height, bone lengths, part radii) and the poses of
   the first frames fitted jointly to their silhouettes by gradient descent
   (:func:`~.bodyfit.fit_body`).

The IMUs do not fix the start pose here: their sensor-to-bone offsets are unknown until a
pose is known (Eq. 4.9 estimates them from the start pose), so the start pose comes from
video, and the trackers then estimate the offsets from it.

:func:`prepare` returns the sequence as the tracker should see it (the fitted skeleton and
part radii, the fitted start pose) and a report of what it did.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import torch

from ..body.mesh import BodyMesh
from ..body.pose import heading, upright_pose
from ..body.presets import thesis31
from ..body.shape import BodyShape
from ..errors import ConfigError
from ..observations.likelihoods import SilhouetteCost
from .annealing import AnnealingConfig, anneal, diffuse
from .bodyfit import FitSettings, fit_body

__all__ = ["BODY_MODES", "START_MODES", "Prepared", "SearchSettings", "locate_person", "prepare",
           "search_start_pose"]

BODY_MODES = ("auto", "fit", "given", "template")
START_MODES = ("auto", "given", "refine", "search")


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
    seed: int = 0


def search_start_pose(body: BodyMesh, cameras, masks: torch.Tensor, approx: torch.Tensor | None = None,
                      settings: SearchSettings | None = None) -> tuple[torch.Tensor, dict]:
    """The start pose ``(D,)`` of frame 0 by annealing over yaw hypotheses and limbs (step 2 above).

    Args:
        body: the body to search with (the template or a fitted one).
        cameras: the calibration.
        masks: ``(C, H, W)`` silhouettes of frame 0.
        approx: an approximate start pose (its root position and heading are kept as the
            centre of the search); None: locate the person and search all headings.

    Returns:
        ``(pose, info)``: the best pose and ``{"root", "yaws_deg", "energy"}``.
    """
    cfg = settings or SearchSettings()
    skel = body.skeleton
    gen = torch.Generator().manual_seed(cfg.seed)
    if approx is not None:
        x_ap = torch.as_tensor(approx, dtype=torch.float64)
        root = torch.as_tensor(body.chain.double().joint_positions(x_ap[None])[0, 0])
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
    x = torch.stack([upright_pose(skel, root + jitter[i], yaws[int(per[i])]) for i in range(N)])
    limbs = cfg.limb_spread * torch.randn(N, skel.pose_dim - 6, generator=gen, dtype=torch.float64)
    limbs[: len(yaws)] = 0.0                     # the neutral pose at every heading
    x[:, 6:] = torch.maximum(torch.minimum(limbs, hi[6:]), lo[6:])
    cost = SilhouetteCost(body, cameras, masks, n_samples=cfg.samples, seed=cfg.seed)

    def energy(p):
        p = skel.clamp_to_limits(p)
        return cost(p.float()).double(), p

    # partitioned annealing (Deutscher's partitions): the root and torso first with the limbs as
    # drawn, then the legs, then the arms and head, each stage diffusing only its own DoFs
    best_e, best = float("inf"), x[0]
    for dims in _partitions(skel):
        mask = torch.zeros(skel.pose_dim, dtype=torch.float64)
        mask[dims] = 1.0

        def diffusion(p, cov, mask=mask):
            return diffuse(p, cov * mask[:, None] * mask[None], gen)

        res = anneal(energy, x, AnnealingConfig(n_particles=N, n_layers=cfg.n_layers, alpha=0.3), gen,
                     diffusion=diffusion)
        x = res.poses
        k = int(res.energies.argmin())
        if float(res.energies[k]) < best_e:
            best_e, best = float(res.energies[k]), res.poses[k]
    return best, {"root": root.tolist(), "yaws_deg": [math.degrees(y) for y in yaws], "energy": best_e}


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


@dataclass
class Prepared:
    """What :func:`prepare` made of a sequence.

    Attributes:
        sequence: the sequence for the tracker (:meth:`~posenet_hybrid.data.types.Sequence.
            observed`, with the fitted skeleton, ``radius_scale`` and start pose).
        shape: the fitted :class:`~posenet_hybrid.body.shape.BodyShape` (None: body given).
        start_pose: ``(D,)`` float64.
        report: what was done and how long it took (``body``, ``start``, ``seconds``, energies).
    """

    sequence: object
    shape: BodyShape | None
    start_pose: torch.Tensor
    report: dict = field(default_factory=dict)


def _body_given(sequence) -> bool:
    """Whether the sequence states the subject's body (a body.json, or benchmark version 1)."""
    return bool(sequence.meta.get("body", {}).get("given", True))


def _start_exact(sequence) -> bool:
    """Whether the start pose is exact (benchmark version 1 gives the truth)."""
    return sequence.meta.get("start_pose") == "exact"


def prepare(sequence, body: str = "auto", start: str = "auto", fit: FitSettings | None = None,
            search: SearchSettings | None = None) -> Prepared:
    """Body and start pose for tracking ``sequence`` (see the module docstring).

    Args:
        sequence: a :class:`~posenet_hybrid.data.types.Sequence`.
        body: ``"fit"`` the shape to the first frames, ``"given"`` use the sequence's,
            ``"template"`` use ``thesis31()`` unfitted, a :class:`~posenet_hybrid.body.shape.
            BodyShape` to use, or ``"auto"``: fit unless the sequence states its body
            (``body.json``; benchmark v1).
        start: ``"given"`` use the start pose as it is, ``"refine"`` fit it to frame 0 (the
            local fit), ``"search"`` find it (global search, then the local fit; the given
            one, if any, centres the search), or ``"auto"``: given if exact (benchmark v1),
            search if there is none, else search around it.
        fit, search: settings of the two stages.
    """
    if not (isinstance(body, BodyShape) or body in BODY_MODES) or start not in START_MODES:
        raise ConfigError(f"body must be one of {BODY_MODES} or a BodyShape, start one of {START_MODES}; "
                          f"got {body!r}, {start!r}")
    t0 = time.perf_counter()
    cfg = fit or FitSettings()
    seq = sequence.observed()
    if isinstance(body, BodyShape) or body == "template":
        shape0 = body if isinstance(body, BodyShape) else BodyShape()
        sk0 = shape0.skeleton()
        seq = dataclasses.replace(seq, skeleton=sk0, radius_scale=shape0.mesh_factors(sk0))
        body = "given"
    do_body = body == "fit" or (body == "auto" and not _body_given(seq))
    if start == "auto":
        start = "given" if (seq.start_pose is not None and _start_exact(seq)) else "search"
    if start in ("given", "refine") and seq.start_pose is None:
        raise ConfigError(f"start={start!r} needs a start pose; the sequence has none (use 'search')")
    report = {"body": "fit" if do_body else "given", "start": start}
    x0 = seq.start_pose
    if start == "given" and not do_body:
        return Prepared(seq, None, x0, {**report, "seconds": time.perf_counter() - t0})
    F = min(cfg.frames, seq.n_frames)
    masks = seq.silhouettes[:F]
    template_body = BodyMesh(seq.skeleton, shape=seq.radius_scale) if not do_body else BodyMesh(thesis31())
    if start == "search":
        x0, info = search_start_pose(template_body, seq.cameras, masks[0], seq.start_pose, search)
        report["search"] = info
    shape = None
    given_shape = None if do_body else BodyShape.from_skeleton(seq.skeleton, seq.radius_scale)
    if start != "given":  # the local fit of the pose alone on frame 0 (the body as it stands)
        res = fit_body(seq.cameras, masks[:1], x0, cfg, fit_shape=False,
                       shape=given_shape, skeleton=seq.skeleton)
        report.update(pose_energy_start=res.energy_start, pose_energy=res.energy)
        x0 = res.poses[0]
    if do_body:  # then shape and poses of the first frames together
        res = fit_body(seq.cameras, masks, x0, cfg, fit_shape=True, skeleton=seq.skeleton)
        report.update(energy_start=res.energy_start, energy=res.energy, fit_seconds=res.seconds)
        x0, shape = res.poses[0], res.shape
        report["shape"] = shape.to_dict()
    if shape is not None:
        sk = shape.skeleton()
        seq = dataclasses.replace(seq, skeleton=sk, radius_scale=shape.mesh_factors(sk), start_pose=x0)
    else:
        seq = dataclasses.replace(seq, start_pose=x0)
    report["seconds"] = time.perf_counter() - t0
    return Prepared(seq, shape, x0, report)
