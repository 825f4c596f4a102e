"""Consistency checks of a user's recording that no single file can show.

Part of the real-recording layout of :mod:`posenet_hybrid.data.real`; run by
:func:`~.real.load_real_sequence` after every file was read. Each failure is a
:class:`~posenet_hybrid.errors.FormatError` naming the file or folder and the camera:

- :func:`check_masks`: a camera whose masks are empty in every frame (wrong camera name,
  0/1-valued masks read as background, a broken segmentation), or a mask that is
  foreground everywhere (inverted masks, a wrong background image);
- :func:`check_start_pose`: the start pose's root joint (thesis31 ``root``: the pelvis
  centre on the body's mid-plane, 0.95 m above the ground for 1.75 m, 5 cm above the line
  between the hip joints) must project onto (or within a few pixels of) the foreground of
  frame 0, and the projected body must not be far smaller than its silhouette, in at least
  half of the cameras that see foreground then. This catches millimetres read as metres,
  a calibration in another world frame (not z up, another origin) and a start pose of
  another frame or subject;
- :func:`check_camera_placement`: no camera centre within 0.3 m of the start pose's root
  or inside the visual hull of frame 0 (its centre on the foreground of every other camera
  with foreground, at least two): a camera "inside the person" is a wrong ``R``/``t``
  (camera-to-world given instead of world-to-camera, or wrong units).

Cameras are world→camera ``p_c = R p_w + t`` (metres, pixels), frames already undistorted.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import torch

from ..body.kinematics import KinematicChain
from ..body.skeleton import Skeleton
from ..errors import FormatError
from ..geometry.camera import CameraRig

__all__ = ["check_recording", "check_masks", "check_start_pose", "check_camera_placement",
           "frame_ranges", "root_position", "joint_positions", "root_tolerance_px",
           "MIN_CAMERA_DISTANCE_M", "SIZE_RATIO"]

MIN_CAMERA_DISTANCE_M = 0.3
"""A camera centre nearer than this to the start pose's root is an error."""


def frame_ranges(frames) -> str:
    """``[0, 1, 2, 5, 7, 8]`` → ``"0-2, 5, 7-8"``."""
    fr = sorted(int(f) for f in frames)
    out, i = [], 0
    while i < len(fr):
        j = i
        while j + 1 < len(fr) and fr[j + 1] == fr[j] + 1:
            j += 1
        out.append(str(fr[i]) if i == j else f"{fr[i]}-{fr[j]}")
        i = j + 1
    return ", ".join(out)


def check_masks(sil: torch.Tensor, names, folders) -> None:
    """Every camera has foreground in some frame and no mask is foreground everywhere.

    Args:
        sil: ``(T, C, H, W)`` bool silhouettes.
        names: ``C`` camera names.
        folders: ``C`` folders the masks came from (named in the error).
    """
    T = sil.shape[0]
    any_fg = sil.flatten(2).any(-1)  # (T, C)
    all_fg = sil.flatten(2).all(-1)
    for c, (n, f) in enumerate(zip(names, folders, strict=True)):
        if not bool(any_fg[:, c].any()):
            raise FormatError(f, f"camera {n!r}: the masks are empty (no foreground pixel) in "
                                 f"every frame (frames {frame_ranges(range(T))}); foreground is "
                                 f"grey >= 128 of 255 (masks of 0/1 values read as empty: save "
                                 f"them as 0/255), and each camera folder must be that camera's")
        full = all_fg[:, c].nonzero().flatten().tolist()
        if full:
            raise FormatError(f, f"camera {n!r}: the mask is foreground everywhere in frame(s) "
                                 f"{frame_ranges(full)}; masks are white (>= 128) on the person "
                                 f"only (inverted masks? a wrong background image?)")


def root_tolerance_px(width: int, height: int) -> float:
    """How far (pixels) the projected root may lie from the foreground: 1 % of the image
    diagonal, at least 3 pixels."""
    return max(3.0, 0.01 * math.hypot(width, height))


def _project(rig: CameraRig, c: int, p: np.ndarray) -> tuple[np.ndarray, float]:
    """Pixel ``(2,)`` and depth of world point ``p (3,)`` in camera ``c`` (float64)."""
    K = rig.K[c].detach().double().cpu().numpy()
    R = rig.R[c].detach().double().cpu().numpy()
    t = rig.t[c].detach().double().cpu().numpy().reshape(3)
    q = R @ p + t
    z = float(q[2])
    if z <= 1e-9:
        return np.array([np.nan, np.nan]), z
    uv = K @ (q / z)
    return uv[:2], z


def _nearest_foreground(mask: np.ndarray, uv: np.ndarray) -> tuple[float, tuple[int, int]]:
    """Distance (pixels) of pixel position ``uv`` to the nearest foreground pixel of ``mask``
    (0 on the foreground; a position outside the image adds its distance to the image) and
    that pixel ``(row, column)``."""
    H, W = mask.shape
    u, v = float(uv[0]), float(uv[1])
    cu, cv_ = min(max(u, 0.0), W - 1.0), min(max(v, 0.0), H - 1.0)
    outside = math.hypot(u - cu, v - cv_)
    fg = np.argwhere(mask)
    d2 = (fg[:, 0] - cv_) ** 2 + (fg[:, 1] - cu) ** 2
    k = int(np.argmin(d2))
    return outside + math.sqrt(max(float(d2[k]) - 0.25, 0.0)), (int(fg[k, 0]), int(fg[k, 1]))


def _component_extent(mask: np.ndarray, pixel: tuple[int, int]) -> float:
    """Bounding-box diagonal (pixels) of the 8-connected foreground component holding ``pixel``."""
    _, lab, st, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    k = lab[pixel]
    return math.hypot(st[k, cv2.CC_STAT_WIDTH], st[k, cv2.CC_STAT_HEIGHT])


SIZE_RATIO = 3.0
"""The projected body may be at most this factor smaller than its silhouette component (larger
is allowed: a silhouette broken into parts or partly segmented leaves a smaller component)."""


def root_position(start: torch.Tensor, skeleton: Skeleton) -> np.ndarray:
    """``(3,)`` float64 world position (m) of the root joint of pose ``start (D,)`` (thesis31 FK)."""
    return joint_positions(start, skeleton)[0]


def joint_positions(start: torch.Tensor, skeleton: Skeleton) -> np.ndarray:
    """``(J, 3)`` float64 world positions (m) of the joints of pose ``start (D,)``."""
    chain = KinematicChain(skeleton, torch.float64)
    return chain.joint_positions(torch.as_tensor(start, dtype=torch.float64)[None])[0].numpy()


def _camera_problem(rig: CameraRig, c: int, mask: np.ndarray, joints: np.ndarray) -> str | None:
    """Why the start pose does not match camera ``c``'s silhouette (None: it does)."""
    uv, z = _project(rig, c, joints[0])
    H, W = mask.shape
    if z <= 1e-9:
        return f"behind the camera, depth {z:.3g} m"
    d, pixel = _nearest_foreground(mask, uv)
    if d > root_tolerance_px(W, H):
        return f"at pixel ({uv[0]:.0f}, {uv[1]:.0f}), {d:.0f} px from the foreground"
    pts = [_project(rig, c, p) for p in joints]
    uvs = np.array([q for q, zz in pts if zz > 1e-9 and np.isfinite(q).all()])
    uvs = np.clip(uvs, [0.0, 0.0], [W - 1.0, H - 1.0])  # the part in view, as the mask
    body = float(np.hypot(*(uvs.max(0) - uvs.min(0))))
    sil = _component_extent(mask, pixel)
    if body * SIZE_RATIO < sil:
        return f"the body projects {body:.3g} px across, its silhouette is {sil:.0f} px: far too small"
    return None


def check_start_pose(start: torch.Tensor, skeleton: Skeleton, rig: CameraRig, sil0: torch.Tensor,
                     names, path: Path) -> None:
    """The start pose matches the frame-0 silhouettes of most cameras (module docstring).

    In each camera with foreground the root joint must project onto (or within
    :func:`root_tolerance_px` of) the foreground, and the projected joints' bounding box (the
    part in view) must not be :data:`SIZE_RATIO` times smaller than the bounding box of the
    silhouette component at the root — a scale error of the calibration (mm read as m) makes
    the body a dot even where the world origin is at the person. At least half of the
    cameras with foreground must pass.

    Args:
        start: ``(D,)`` start pose.
        skeleton: the subject's skeleton (thesis31).
        rig: the calibration.
        sil0: ``(C, H, W)`` bool silhouettes of frame 0.
        names: ``C`` camera names.
        path: the start pose file (named in the error).
    """
    masks = sil0.detach().cpu().numpy().astype(bool)
    seen = [c for c in range(len(names)) if masks[c].any()]
    if not seen:
        return
    joints = joint_positions(start, skeleton)
    bad = [f"{names[c]} ({why})" for c in seen
           if (why := _camera_problem(rig, c, masks[c], joints)) is not None]
    if len(bad) > len(seen) / 2:
        r = joints[0]
        raise FormatError(path, f"the start pose's root joint (the pelvis centre) at "
                                f"({r[0]:.3f}, {r[1]:.3f}, {r[2]:.3f}) m does not match the frame-0 "
                                f"silhouettes of {len(bad)} of the {len(seen)} cameras with "
                                f"foreground: {'; '.join(bad)}. The start pose must project onto "
                                f"the silhouettes of at least half of them: check the units of "
                                f"the calibration (cameras.json \"units\": \"mm\"; toolbox files "
                                f"are mm), its world frame (the tracker's: z up, metres) and the "
                                f"start pose (root_position in metres, the pose of frame 0)")


def check_camera_placement(rig: CameraRig, names, sil0: torch.Tensor, root: np.ndarray | None,
                           path: Path) -> None:
    """No camera inside the person (module docstring).

    Args:
        rig: the calibration.
        names: ``C`` camera names.
        sil0: ``(C, H, W)`` bool silhouettes of frame 0.
        root: ``(3,)`` world position of the start pose's root joint, or None.
        path: the calibration file or folder (named in the error).
    """
    R = rig.R.detach().double().cpu().numpy()
    t = rig.t.detach().double().cpu().numpy().reshape(-1, 3)
    centres = -np.einsum("cji,cj->ci", R, t)  # C = -Rᵀ t
    where = [", ".join(f"{v:.3f}" for v in c) for c in centres]
    hint = ("R and t map world to camera (p_c = R p_w + t; not the camera's pose in the world) "
            "in the units of the calibration (cameras.json \"units\")")
    if root is not None:
        for c, n in enumerate(names):
            d = float(np.linalg.norm(centres[c] - root))
            if d < MIN_CAMERA_DISTANCE_M:
                raise FormatError(path, f"camera {n!r}: its centre ({where[c]}) m is {d:.3f} m "
                                        f"from the start pose's root joint: a camera inside the "
                                        f"person; {hint}")
    masks = sil0.detach().cpu().numpy().astype(bool)
    seen = [c for c in range(len(names)) if masks[c].any()]
    for c, n in enumerate(names):
        others = [j for j in seen if j != c]
        if len(others) < 2:
            continue
        inside = True
        for j in others:
            uv, z = _project(rig, j, centres[c])
            H, W = masks[j].shape
            if z <= 1e-9 or not np.isfinite(uv).all():
                inside = False
                break
            u, v = int(math.floor(uv[0] + 0.5)), int(math.floor(uv[1] + 0.5))
            if not (0 <= u < W and 0 <= v < H and masks[j][v, u]):
                inside = False
                break
        if inside:
            seen_by = ", ".join(names[j] for j in others)
            raise FormatError(path, f"camera {n!r}: its centre ({where[c]}) m lies inside the "
                                    f"visual hull of frame 0 (on the foreground of cameras "
                                    f"{seen_by}): a camera inside the person; {hint}")


def check_recording(directory: Path, calib, sil: torch.Tensor, source: str, skeleton: Skeleton,
                    start: torch.Tensor | None) -> None:
    """All checks of this module on a loaded recording (:func:`~.real.load_real_sequence`).

    Args:
        directory: the recording folder.
        calib: its :class:`~.real_cameras.CameraCalibration`.
        sil: ``(T, C, H, W)`` bool silhouettes.
        source: ``"masks"`` (``silhouettes/``) or ``"background subtraction"`` (``images/``).
        skeleton: the subject's skeleton.
        start: ``(D,)`` start pose, or None.
    """
    from .real_body import START_POSE_FILES

    d = Path(directory)
    sub = "silhouettes" if source == "masks" else "images"
    check_masks(sil, calib.names, [d / sub / n for n in calib.names])
    root = None
    if start is not None:
        found = [d / n for n in START_POSE_FILES if (d / n).is_file()]
        check_start_pose(start, skeleton, calib.rig, sil[0], calib.names,
                         found[0] if found else d / START_POSE_FILES[0])
        root = root_position(start, skeleton)
    check_camera_placement(calib.rig, calib.names, sil[0], root, calib.source)
