"""Files of the posebit commands (``posenet-hybrid estimate`` / ``retrieve``, the demo).

* a folder of person crops: an :mod:`.imageset` folder, or any folder of PNG/JPEG files
  (:func:`open_images`);
* a person crop: PNG/JPEG, read as ``(H, W, 3)`` uint8 RGB (:func:`read_person_image`);
* its 2D joints: the 15 :data:`~.estimate.DETECTOR_JOINTS` in pixels of that crop, as JSON
  ``{"joint_names": [...15 names...], "joints2d": [[u, v], ...]}`` (``u`` right, ``v`` down; or a
  bare ``[[u, v], ...]`` list) or NPY ``(15, 2)`` (:func:`read_joints2d`, :func:`write_joints2d`).
  The estimator does not use the order or the labels (Eq. 6.14 matches each point to its
  nearest model joint), so any order works;
* an estimate: ``pose.json`` (the 31 numbers of the thesis31 pose vector — root twist
  ``(v, ω)`` then 25 joint angles in radians — yaw, posebits; usable as ``start_pose.json``),
  ``pose.bvh`` (one frame) and ``joints.json`` (3D joint positions, metres)
  (:func:`write_estimate`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..errors import FormatError
from .estimate import DETECTOR_JOINTS
from .imageset import ImageSet, load_image_set


def open_images(root: str | Path) -> ImageSet:
    """An :mod:`.imageset` folder (with ``labels.csv``), or any folder of PNG/JPEG files as an
    :class:`~.imageset.ImageSet` without labels (files sorted by path)."""
    root = Path(root)
    if (root / "labels.csv").is_file():
        return load_image_set(root)
    if not root.is_dir():
        raise FormatError(root, "image folder not found")
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*")
                   if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not files:
        raise FormatError(root, "no labels.csv and no PNG/JPEG images")
    z = torch.zeros(len(files), 0, dtype=torch.bool)
    return ImageSet(root, files, [], z, z.clone())


def read_person_image(path: str | Path) -> torch.Tensor:
    """``(H, W, 3)`` uint8 RGB of a PNG/JPEG file; FormatError if missing or unreadable."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "image not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FormatError(path, "unreadable image (expected PNG or JPEG)")
    return torch.from_numpy(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))


def read_joints2d(path: str | Path) -> torch.Tensor:
    """``(15, 2)`` float32 pixel positions of the detector joints from JSON or NPY (module docstring)."""
    path = Path(path)
    J = len(DETECTOR_JOINTS)
    if not path.is_file():
        raise FormatError(path, "joints file not found")
    if path.suffix.lower() == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise FormatError(path, f"not a NumPy .npy file: {e}") from None
    else:
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise FormatError(path, f"invalid JSON: {e}", getattr(e, "lineno", None)) from None
        if isinstance(data, dict):
            names = data.get("joint_names")
            if names is not None and sorted(map(str, names)) != sorted(DETECTOR_JOINTS):
                raise FormatError(path, f"joint_names must be the {J} detector joints "
                                        f"{list(DETECTOR_JOINTS)} (any order), got {names}")
            if "joints2d" not in data:
                raise FormatError(path, "missing field 'joints2d' ([[u, v], ...] pixels)")
            data = data["joints2d"]
        try:
            arr = np.asarray(data, dtype=np.float64)
        except (TypeError, ValueError):
            raise FormatError(path, "joints2d must be a list of [u, v] number pairs") from None
    if arr.ndim == 3 and arr.shape[0] == 1:
        arr = arr[0]
    if arr.shape != (J, 2):
        raise FormatError(path, f"expected {J} joints × 2 pixel coordinates "
                                f"({', '.join(DETECTOR_JOINTS)}), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise FormatError(path, "joint coordinates must be finite numbers")
    return torch.from_numpy(arr.astype(np.float32))


def write_joints2d(path: str | Path, joints2d) -> Path:
    """Write ``(15, 2)`` pixel positions of the detector joints as JSON (:func:`read_joints2d`)."""
    j = torch.as_tensor(joints2d, dtype=torch.float64)
    if j.shape != (len(DETECTOR_JOINTS), 2):
        raise FormatError(path, f"joints2d must be ({len(DETECTOR_JOINTS)}, 2), got {tuple(j.shape)}")
    Path(path).write_text(json.dumps({"joint_names": list(DETECTOR_JOINTS), "units": "pixels",
                                      "joints2d": [[round(float(u), 3), round(float(v), 3)] for u, v in j]},
                                     indent=1))
    return Path(path)


def write_estimate(out: str | Path, model, est, b: int = 0) -> dict[str, Path]:
    """``pose.json``, ``pose.bvh`` and ``joints.json`` of image ``b`` of a
    :class:`~.model.PosebitEstimate` in the folder ``out``; returns the paths."""
    from ..body.formats import write_bvh
    from ..body.kinematics import KinematicChain
    from ..body.motion import Motion

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    skel = model.database.skeleton
    pose = est.pose[b].detach().double().cpu()
    defs = est.posebit_defs or model.posebits
    bits = {p.name: bool(v) for p, v in zip(defs, est.posebits[b].tolist(), strict=True)}
    paths = {"pose": out / "pose.json", "bvh": out / "pose.bvh", "joints": out / "joints.json"}
    paths["pose"].write_text(json.dumps({
        "pose": [round(v, 7) for v in pose.tolist()], "skeleton": skel.name,
        "layout": "root twist (v, omega) then the joint angles (rad), thesis31 pose vector",
        "dof_names": list(skel.dof_names), "yaw_rad": float(est.yaw[b]), "posebits": bits,
        "pipeline": est.pipeline,
        "posebit_probabilities": None if est.probabilities is None else {
            p.name: round(float(v), 4) for p, v in zip(defs, est.probabilities[b].tolist(), strict=True)},
        "database_index": int(est.index[b]),
        "frame": "root at the origin; camera looking along -x, image right = +y, z up"}, indent=1))
    write_bvh(Motion(skel, pose[None], fps=30.0, name="estimate"), paths["bvh"])
    P = KinematicChain(skel, torch.float64).joint_positions(pose[None])[0]
    paths["joints"].write_text(json.dumps({"joint_names": list(skel.joint_names), "units": "metres",
                                           "positions": [[round(float(c), 5) for c in p] for p in P]},
                                          indent=1))
    return paths


def contact_sheet(query, matches, gap: int = 4) -> np.ndarray:
    """One ``(H, W', 3)`` uint8 row: the query crop, a red bar, then the matches (all ``(H, W, 3)``)."""
    q = np.asarray(query, dtype=np.uint8)
    H = q.shape[0]
    bar = np.zeros((H, 2 * gap, 3), np.uint8)
    bar[..., 0] = 220
    space = np.full((H, gap, 3), 255, np.uint8)
    tiles = [q, bar]
    for m in matches:
        tiles += [np.asarray(m, dtype=np.uint8), space]
    return np.concatenate(tiles, axis=1)
