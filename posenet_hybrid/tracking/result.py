"""What a tracker returns: :class:`Step` per frame, :class:`TrackResult` per sequence, and its files.

A result folder holds::

    poses.npz    poses (T, D) float64 (root twist, joint angles; Eq. 2.54), poses_all (T, B, D),
                 energy (T, B), iterations (T, B), converged (T, B), flagged (T,), seconds (T,),
                 fps (), tracker () — the tracker's name
    info.json    the tracker's settings, sensor offsets R_BS (S, 3, 3), events (loss/recovery,
                 flagged frames with their reason), the sequence name
    motion.bvh   the poses on the sequence's skeleton (when written with a skeleton)

:meth:`TrackResult.save` writes them and :meth:`TrackResult.load` reads them back,
checking every field (:class:`~posenet_hybrid.errors.FormatError` naming the file and the
field). A ``poses.npz`` without ``info.json`` (older results) loads with an empty ``info``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .._npz import load_npz
from ..errors import FormatError

__all__ = ["Step", "TrackResult"]


@dataclass
class Step:
    """One frame's output of a tracker's ``step``.

    Attributes:
        poses: ``(B, D)`` float64 estimates of the ``B`` hypotheses (the first is the estimate).
        energy: ``(B,)`` final energy per hypothesis.
        iterations: ``(B,)`` long, optimisation steps taken (LM steps; annealing layers).
        converged: ``(B,)`` bool.
        flagged: the frame could not be tracked as usual (no silhouettes, a non-finite
            estimate): the prediction was kept.
        events: named events of this frame (e.g. ``{"flag": "no silhouettes"}``), recorded in
            ``TrackResult.info["events"]``.
    """

    poses: torch.Tensor
    energy: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    flagged: bool = False
    events: dict = field(default_factory=dict)

    @classmethod
    def held(cls, poses: torch.Tensor, reason: str) -> Step:
        """The frame keeps ``poses (B, D)`` (the prediction) and is flagged with ``reason``."""
        B = poses.shape[0]
        return cls(poses, torch.zeros(B, dtype=torch.float64), torch.zeros(B, dtype=torch.long),
                   torch.zeros(B, dtype=torch.bool), True, {"flag": reason})


@dataclass
class TrackResult:
    """Output of a tracker over a sequence (``tracking.driver.run``).

    Attributes:
        poses: ``(T, D)`` float64 estimates (the first hypothesis; all in ``poses_all``).
        poses_all: ``(T, B, D)``.
        energy: ``(T, B)`` final energy per frame (0 at frame 0, the start pose).
        iterations: ``(T, B)`` optimisation steps per frame.
        converged: ``(T, B)`` bool.
        flagged: ``(T,)`` bool, frames where the prediction was kept.
        seconds: ``(T,)`` wall-clock time per frame.
        fps: frames per second (mean over frames 1..T-1; NaN for a one-frame sequence).
        info: settings, sensor offsets, ``events`` (frame → what happened), sequence name.
        tracker: the tracker's name (``tracking.registry.TRACKERS``).
    """

    poses: torch.Tensor
    poses_all: torch.Tensor
    energy: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    flagged: torch.Tensor
    seconds: torch.Tensor
    fps: float
    info: dict = field(default_factory=dict)
    tracker: str = ""

    def __len__(self) -> int:
        return self.poses.shape[0]

    @property
    def events(self) -> dict[int, dict]:
        """Frame index → events of that frame (flags, losses, recoveries)."""
        return {int(k): v for k, v in self.info.get("events", {}).items()}

    # ------------------------------------------------------------------ files
    def save(self, directory: str | Path, skeleton=None, fps: float | None = None) -> Path:
        """Write ``poses.npz`` and ``info.json`` (and ``motion.bvh`` on ``skeleton`` at ``fps``)
        into ``directory`` (created); returns it."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        with open(d / "poses.npz", "wb") as f:
            np.savez_compressed(f, poses=self.poses.detach().cpu().double().numpy(),
                                poses_all=self.poses_all.detach().cpu().double().numpy(),
                                energy=self.energy.detach().cpu().double().numpy(),
                                iterations=self.iterations.cpu().numpy(),
                                converged=self.converged.cpu().numpy(),
                                flagged=self.flagged.cpu().numpy(),
                                seconds=self.seconds.cpu().double().numpy(),
                                fps=np.float64(self.fps), tracker=np.str_(self.tracker))
        (d / "info.json").write_text(json.dumps(_jsonable(self.info), indent=1) + "\n")
        if skeleton is not None:
            from ..body.formats import write_bvh
            from ..body.motion import Motion

            write_bvh(Motion(skeleton, self.poses, fps=float(fps or 40.0), name=self.tracker or "tracked"),
                      d / "motion.bvh")
        return d

    @classmethod
    def load(cls, directory: str | Path, pose_dim: int | None = None) -> TrackResult:
        """Read a result folder written by :meth:`save` (or by ``posenet-hybrid track``).

        Args:
            directory: the folder (or its ``poses.npz``).
            pose_dim: expected ``D`` (e.g. ``skeleton.pose_dim``), checked when given.

        Raises:
            FormatError: naming the file and the field: a missing file or field, wrong shapes,
                NaN/inf poses, an unreadable ``info.json``.
        """
        d = Path(directory)
        if d.name == "poses.npz":
            d = d.parent
        path = d / "poses.npz"
        if not path.is_file():
            raise FormatError(path, "missing poses.npz (run posenet-hybrid track first)")
        z = load_npz(path)
        if "poses" not in z:
            raise FormatError(path, "missing field 'poses' (T, D) — not a posenet-hybrid track result")
        poses = np.asarray(z["poses"])
        if poses.ndim != 2 or not np.issubdtype(poses.dtype, np.floating):
            raise FormatError(path, f"field 'poses' must be a float (T, D) array, got {poses.dtype} "
                                    f"{poses.shape}")
        T, D = poses.shape
        if pose_dim is not None and D != pose_dim:
            raise FormatError(path, f"field 'poses' must be (T, {pose_dim}), got {poses.shape}")
        if not np.isfinite(poses).all():
            raise FormatError(path, "field 'poses' holds NaN or inf")
        poses_all = _opt(path, z, "poses_all", poses[:, None], (T, None, D))
        B = poses_all.shape[1]
        energy = _opt(path, z, "energy", np.zeros((T, B)), (T, B))
        iterations = _opt(path, z, "iterations", np.zeros((T, B), np.int64), (T, B))
        converged = _opt(path, z, "converged", np.zeros((T, B), bool), (T, B))
        flagged = _opt(path, z, "flagged", np.zeros(T, bool), (T,))
        seconds = _opt(path, z, "seconds", np.zeros(T), (T,))
        fps = float(z["fps"]) if "fps" in z else math.nan
        tracker = str(z["tracker"]) if "tracker" in z else ""
        info = {}
        if (d / "info.json").is_file():
            try:
                info = json.loads((d / "info.json").read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
                raise FormatError(d / "info.json", f"not valid JSON: {e}") from None
            if not isinstance(info, dict):
                raise FormatError(d / "info.json", "must hold a JSON object")
        t = lambda a, dt: torch.from_numpy(np.ascontiguousarray(a)).to(dt)
        return cls(t(poses, torch.float64), t(poses_all, torch.float64), t(energy, torch.float64),
                   t(iterations, torch.long), t(converged, torch.bool), t(flagged, torch.bool),
                   t(seconds, torch.float64), fps, info, tracker)


def _opt(path: Path, z: dict, name: str, default: np.ndarray, shape: tuple) -> np.ndarray:
    """Field ``name`` of ``z`` (``default`` when absent), checked against ``shape`` (None = any)."""
    if name not in z:
        return default
    a = np.asarray(z[name])
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise FormatError(path, f"field {name!r} must have shape {want}, got {a.shape}")
    if a.dtype.kind == "f" and not np.isfinite(a).all() and name != "energy":
        raise FormatError(path, f"field {name!r} holds NaN or inf")
    return a


def _jsonable(x):
    """``x`` with tensors/arrays as lists and non-finite floats as None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (torch.Tensor, np.ndarray)):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
