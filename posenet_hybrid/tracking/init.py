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

4. **the sensor offsets** (with IMUs): the sensor-to-bone offsets are unknown until a pose
   is known (Eq. 4.9 estimates them from one), and one found the wrong way round (a limb
   whose twist or front/back the silhouettes hardly fix) would be trusted for the whole
   sequence. So the pose of several frames spread over the first second is searched and
   fitted independently (steps 1–3 per frame, on the fitted body), each gives offsets by
   Eq. 4.9, and per sensor the estimates that agree are averaged
   (:func:`~posenet_hybrid.sensors.imu.consensus_offsets`, :func:`.offsets.offsets_over_frames`);
   frame 0 is then refined by the hybrid local tracker with them. The trackers take these
   offsets (``Sequence.sensor_offsets``) instead of Eq. 4.9 at the start pose.

:func:`prepare` returns the sequence as the tracker should see it (the fitted skeleton and
part radii, the fitted start pose) and a report of what it did.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import torch

from ..body.mesh import BodyMesh
from ..body.presets import thesis31
from ..body.shape import BodyShape
from ..errors import ConfigError
from .bodyfit import FitSettings, fit_body, masks_have_clutter
from .offsets import offsets_over_frames
from .search import SearchSettings, locate_person, search_start_pose

__all__ = ["BODY_MODES", "START_MODES", "Prepared", "SearchSettings", "locate_person", "prepare",
           "search_start_pose"]

BODY_MODES = ("auto", "fit", "given", "template")
START_MODES = ("auto", "given", "refine", "search")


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
    if do_body and cfg.robust != "off":   # noisy masks: the shape from more frames (FitSettings)
        R = min(cfg.robust_frames, seq.n_frames)
        if cfg.robust == "on" or masks_have_clutter(seq.silhouettes[:R]):
            F = R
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
        report.update(energy_start=res.energy_start, energy=res.energy, fit_seconds=res.seconds,
                      robust_fit=res.robust, shape_frames=F)
        x0, shape = res.poses[0], res.shape
        report["shape"] = shape.to_dict()
    if shape is not None:
        sk = shape.skeleton()
        seq = dataclasses.replace(seq, skeleton=sk, radius_scale=shape.mesh_factors(sk), start_pose=x0)
    else:
        seq = dataclasses.replace(seq, start_pose=x0)
    scfg = search or SearchSettings()
    if (start != "given" and seq.imu is not None and seq.rig is not None and seq.sensor_offsets is None
            and scfg.offset_frames > 1):
        R_BS, x0, info = offsets_over_frames(seq, x0, scfg, cfg)
        seq = dataclasses.replace(seq, sensor_offsets=R_BS, start_pose=x0)
        report["sensor_offsets"] = info
    report["seconds"] = time.perf_counter() - t0
    return Prepared(seq, shape, x0, report)
