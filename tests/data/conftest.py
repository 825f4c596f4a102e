"""Fixtures of the data tests.

``stick``: a tiny hand-made recording for the loader tests — a thesis31 body standing at the
origin, seen by a ring of cameras, its masks drawn as thick projected bones (no renderer, so it
is fast). ``stick.write(dir, ...)`` writes one (see :func:`write_stick_recording`)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.real_cameras import write_cameras_json
from posenet_hybrid.data.real_frames import write_masks
from posenet_hybrid.data.rigs import look_at
from posenet_hybrid.geometry.camera import CameraRig, PinholeCamera

W, H = 160, 120
FOCAL = 150.0


def ring_rig(n: int = 4, radius: float = 3.5, height: float = 1.3, centre=(0.0, 0.0),
             offset_deg: float = 20.0) -> CameraRig:
    """``n`` cameras on a ring around ``centre`` (x, y), all looking at 0.9 m above it."""
    K = torch.tensor([[FOCAL, 0.0, (W - 1) / 2], [0.0, FOCAL, (H - 1) / 2], [0.0, 0.0, 1.0]],
                     dtype=torch.float64)
    cams = []
    for i in range(n):
        a = math.radians(offset_deg + 360.0 * i / n)
        R, t = look_at((centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a), height),
                       (centre[0], centre[1], 0.9))
        cams.append(PinholeCamera(K, R.double(), t.double(), W, H))
    return CameraRig.from_cameras(cams)


def start_pose(shift=(0.0, 0.0, 0.0)) -> torch.Tensor:
    """A standing thesis31 pose (arms slightly abducted), translated by ``shift`` metres."""
    skel = thesis31()
    x = torch.zeros(skel.pose_dim, dtype=torch.float64)
    x[:3] = torch.tensor(shift, dtype=torch.float64)  # v of a pure translation twist
    for side in ("left", "right"):
        x[6 + skel.dof_names.index(f"{side}_shoulder_abduction")] = 0.3
    return x


def stick_masks(rig: CameraRig, x: torch.Tensor, thickness: int = 7) -> torch.Tensor:
    """``(C, H, W)`` bool masks: every bone of pose ``x`` projected and drawn ``thickness`` px wide."""
    skel = thesis31()
    J = KinematicChain(skel, torch.float64).joint_positions(x[None])[0]  # (30, 3)
    uv = rig.double().project_with_depth(J)[0].numpy()  # (C, 30, 2)
    out = np.zeros((len(rig), H, W), np.uint8)
    for c in range(len(rig)):
        for j, p in enumerate(skel.parents):
            if p >= 0:
                a = tuple(int(round(v)) for v in uv[c, p])
                b = tuple(int(round(v)) for v in uv[c, j])
                cv2.line(out[c], a, b, 1, thickness)
        cv2.circle(out[c], tuple(int(round(v)) for v in uv[c, 0]), thickness, 1, -1)
    return torch.from_numpy(out.astype(bool))


def write_stick_recording(d: Path, frames: int = 2, n_cameras: int = 4, units: str | None = None,
                          rig: CameraRig | None = None, pose: torch.Tensor | None = None,
                          masks: torch.Tensor | None = None, mask_pose: torch.Tensor | None = None
                          ) -> tuple[CameraRig, torch.Tensor, torch.Tensor]:
    """Write ``cameras.json``, ``silhouettes/`` (the same masks every frame), ``start_pose.json``
    and ``body.json`` into ``d``; returns ``(rig, start pose (31,), masks (T, C, H, W))``.

    ``pose`` is the start pose written, ``mask_pose`` the pose the masks are drawn of (default
    ``pose``); ``units`` writes cameras.json in its object form with ``t`` in that unit."""
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    rig = rig if rig is not None else ring_rig(n_cameras)
    x = pose if pose is not None else start_pose()
    if masks is None:
        masks = stick_masks(rig, x if mask_pose is None else mask_pose)[None].expand(frames, -1, -1, -1)
    names = [f"cam{i}" for i in range(len(rig))]
    write_cameras_json(d / "cameras.json", rig, names, units=units)
    write_masks(d / "silhouettes", masks, names)
    (d / "start_pose.json").write_text(json.dumps({"pose": x.tolist()}))
    (d / "body.json").write_text(json.dumps({"height": 1.75}))
    return rig, x, masks


@pytest.fixture
def stick():
    """The stick-figure recording helpers: ``write``, ``rig``, ``pose``, ``masks``, ``W``, ``H``."""
    return SimpleNamespace(write=write_stick_recording, rig=ring_rig, pose=start_pose,
                           masks=stick_masks, W=W, H=H)
