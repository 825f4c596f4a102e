"""The one loop every tracker runs in: ``reset(sequence, x0)``, then ``step(t, observation)`` per frame.

A tracker is any object with

- ``name``: its registry name (``tracking.registry.TRACKERS``);
- ``uses_images``: whether ``step`` reads the colour frames (they are read only then);
- ``reset(sequence, x0)``: start on a :class:`~posenet_hybrid.data.types.Sequence` (the plain
  inputs, never the ground truth) from the start pose ``x0 (B, D)`` float64;
- ``step(t, observation) -> Step``: frame ``t >= 1`` (:class:`~.result.Step`);
- ``info() -> dict``: settings and what it estimated (sensor offsets, statistics).

:func:`run` does the rest, for every tracker alike: it strips the sequence to what a
tracker may see (:meth:`Sequence.observed`), takes the start pose (``x0`` or the
sequence's ``start_pose``), times every frame, shows a progress bar, refuses to emit
a non-finite pose (the previous one is kept and the frame flagged) and assembles the
:class:`~.result.TrackResult`. Frame 0 is the start pose.
"""

from __future__ import annotations

import math
import time
import warnings

import torch

from ..errors import ConfigError, PosenetWarning, ShapeError
from .result import Step, TrackResult

__all__ = ["run", "start_poses"]


def start_poses(sequence, x0=None) -> torch.Tensor:
    """The start hypotheses ``(B, D)`` float64: ``x0`` (``(D,)`` or ``(B, D)``) or the sequence's
    ``start_pose``; a clear error when there is neither or a pose is not finite."""
    if x0 is None:
        x0 = sequence.start_pose
    if x0 is None:
        raise ConfigError(f"sequence {sequence.name or sequence.path or ''!s} has no start pose: "
                          f"give x0 (or a start_pose.json in the recording)")
    D = sequence.skeleton.pose_dim
    x = torch.as_tensor(x0, dtype=torch.float64)
    if x.dim() not in (1, 2) or x.shape[-1] != D:
        raise ShapeError(f"start pose must be ({D},) or (B, {D}), got {tuple(x.shape)}")
    if not bool(torch.isfinite(x).all()):
        raise ConfigError("the start pose holds NaN or inf")
    return x.reshape(-1, D).clone()


def run(tracker, sequence, x0=None, frames: int | None = None, progress: bool = True) -> TrackResult:
    """Track ``sequence`` with ``tracker`` from ``x0`` (default: ``sequence.start_pose``).

    Args:
        tracker: an object with ``name``, ``uses_images``, ``reset``, ``step``, ``info``.
        sequence: a :class:`~posenet_hybrid.data.types.Sequence` (synthetic or recorded); the
            tracker gets :meth:`~posenet_hybrid.data.types.Sequence.observed` of it.
        x0: ``(D,)`` or ``(B, D)`` start poses for frame 0.
        frames: track only the first ``frames`` frames (all by default).
        progress: show a tqdm progress bar.

    Returns:
        :class:`~.result.TrackResult` with ``T`` frames; frame 0 is the start pose.
    """
    from tqdm import tqdm

    seq = sequence.observed()
    x = start_poses(seq, x0)
    T = seq.n_frames if frames is None else min(int(frames), seq.n_frames)
    if T < 1:
        raise ConfigError(f"frames must be >= 1, got {frames!r}")
    B, D = x.shape
    t0 = time.perf_counter()
    tracker.reset(seq, x)
    out = torch.zeros(T, B, D, dtype=torch.float64)
    energy = torch.zeros(T, B, dtype=torch.float64)
    its = torch.zeros(T, B, dtype=torch.long)
    conv = torch.zeros(T, B, dtype=torch.bool)
    flagged = torch.zeros(T, dtype=torch.bool)
    secs = torch.zeros(T, dtype=torch.float64)
    events: dict[str, dict] = {}
    out[0] = x
    secs[0] = time.perf_counter() - t0
    for t in tqdm(range(1, T), desc=tracker.name, disable=not progress, unit="frame"):
        t0 = time.perf_counter()
        step: Step = tracker.step(t, seq.observation(t, images=tracker.uses_images))
        p = step.poses.to(torch.float64).reshape(-1, D)
        if not bool(torch.isfinite(p).all()):  # never emit NaN/inf: keep the previous frame
            warnings.warn(f"{tracker.name}: non-finite estimate at frame {t}; the previous pose "
                          f"is kept and the frame flagged", PosenetWarning, stacklevel=2)
            step = Step.held(out[t - 1], "non-finite estimate")
            p = step.poses
        out[t], energy[t], its[t], conv[t] = p, step.energy, step.iterations, step.converged
        flagged[t] = bool(step.flagged)
        if step.events:
            events[str(t)] = step.events
        secs[t] = time.perf_counter() - t0
    fps = float((T - 1) / secs[1:].sum()) if T > 1 and float(secs[1:].sum()) > 0 else math.nan
    info = dict(tracker.info())
    info["events"] = events
    info["sequence"] = seq.name
    info["body"] = {"rest_positions": seq.skeleton.rest_positions.tolist(), "radius_scale": seq.radius_scale}
    return TrackResult(out[:, 0].clone(), out, energy, its, conv, flagged, secs, fps, info, tracker.name)
