"""Reader of DeepMimic motion clips (``humanoid3d_*.txt``) and their character file.

The character file (``humanoid3d_character.json``) holds the skeleton:
``Skeleton.Joints`` with ``Name``, ``Type`` (``none`` for the root,
``spherical``, ``revolute``, ``fixed``), ``Parent``, the offset
``AttachX/Y/Z`` from the parent joint in metres and limits ``LimLow*`` /
``LimHigh*`` (``low > high`` means "no limit"). A clip is a JSON object whose
``Frames`` are lists of numbers: the frame duration in seconds, the root
position (3, metres), the root orientation quaternion (4, (w, x, y, z)),
then for each further joint in file order its local rotation relative to the
parent: a quaternion (w, x, y, z) for a spherical joint, one angle about the
local z axis for a revolute one, nothing for a fixed one. Y is up.

All joints' rest frames are aligned with the world frame (``AttachTheta* =
0``), so a local rotation of the file is directly the rotation of the joint in
this package's world-aligned rest frame (``G_sb(0) = I``, §2.1.8).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from ...errors import FormatError, ShapeError
from ...geometry import quaternion, so3
from ..kinematics import root_twist
from ..motion import Motion
from ..skeleton import Skeleton
from ._common import ball_dofs, read_json, require_finite

__all__ = ["read_deepmimic", "deepmimic_skeleton", "BALL_AXES", "BALL_SUFFIXES"]

#: Axes of the three revolute DoFs of a spherical joint, in application order
#: (``exp(θx x̂) exp(θy ŷ) exp(θz ẑ)``); limits ``LimLow0/1/2`` go to x, y, z.
BALL_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
#: DoF name suffixes matching :data:`BALL_AXES` (``"chest_rx"`` …).
BALL_SUFFIXES = ("rx", "ry", "rz")
_KNOWN_TYPES = ("none", "spherical", "revolute", "fixed")
_VALUES_PER_TYPE = {"spherical": 4, "revolute": 1, "fixed": 0}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _number(path: Path, obj: dict, key: str, where: str, default=None) -> float:
    if key not in obj:
        if default is not None:
            return default
        raise FormatError(path, f"{where}: missing key {key!r}")
    v = obj[key]
    if not _is_number(v):
        raise FormatError(path, f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def _limits(path: Path, joint: dict, where: str, k: int) -> tuple[float, float]:
    lo = _number(path, joint, f"LimLow{k}", where, default=math.inf)
    hi = _number(path, joint, f"LimHigh{k}", where, default=-math.inf)
    return (lo, hi) if lo <= hi else (-math.inf, math.inf)


def _end_point(path: Path, body: dict, where: str) -> np.ndarray | None:
    """Far end of a body shape along the dominant axis of its offset from the joint."""
    off = np.array([_number(path, body, f"Attach{a}", where) for a in "XYZ"])
    if not np.any(off):
        return None
    shape = body.get("Shape")
    params = [_number(path, body, f"Param{k}", where, default=0.0) for k in range(3)]
    axis = int(np.argmax(np.abs(off)))
    if shape == "sphere":
        half = params[0] / 2
    elif shape == "box":
        half = params[axis] / 2
    elif shape == "capsule":
        half = params[1] / 2 + params[0] / 2
    else:
        half = 0.0
    end = off.copy()
    end[axis] += math.copysign(half, off[axis])
    return end


def deepmimic_skeleton(character: str | Path) -> Skeleton:
    """The :class:`Skeleton` of a DeepMimic character file.

    Joints in file order with the file's names and parents; rest positions are
    the accumulated ``Attach`` offsets (metres, Y up). A ``spherical`` joint is
    three revolute DoFs about the world x, y, z axes applied in that order
    (§2.1.9, twists of Eq. 2.53), named ``<joint>_rx/_ry/_rz`` with limits
    ``LimLow0..2``/``LimHigh0..2``; a ``revolute`` joint is one DoF
    ``<joint>_rz`` about z (the local z axis, equal to the world z in the
    aligned rest frame) with limits ``LimLow0``/``LimHigh0``; ``fixed`` joints
    and the root have none (a fixed leaf, e.g. a wrist, is an end site).

    End sites: each leaf joint with DoFs (head = ``neck``, feet = ankles) whose
    ``BodyDefs`` shape is offset from the joint gets a 0-DoF joint
    ``<joint>_end`` at the far end of that shape along the dominant axis of the
    offset (top of the head sphere, front of the foot box), appended after the
    file's joints.

    Raises:
        FormatError: the character file is malformed (missing keys, unknown
            joint type, bad parents, non-zero ``AttachTheta*``).
    """
    return _character(Path(character))[0]


def _character(path: Path) -> tuple[Skeleton, list[str]]:
    """Skeleton and joint types of a character file."""
    data = read_json(path)
    try:
        joints = data["Skeleton"]["Joints"]
    except (TypeError, KeyError):
        raise FormatError(path, "missing 'Skeleton' → 'Joints'") from None
    if not isinstance(joints, list) or not joints or not all(isinstance(j, dict) for j in joints):
        raise FormatError(path, "'Skeleton' → 'Joints' must be a non-empty list of objects")
    names, parents, offsets, types, dofs = [], [], [], [], []
    for j, joint in enumerate(joints):
        where = f"joint {j}"
        name = joint.get("Name")
        if not isinstance(name, str) or not name:
            raise FormatError(path, f"{where}: missing or invalid 'Name'")
        where = f"joint {j} ({name!r})"
        if "ID" in joint and joint["ID"] != j:
            raise FormatError(path, f"{where}: ID {joint['ID']!r} does not match its position {j}")
        kind = joint.get("Type")
        if kind not in _KNOWN_TYPES:
            raise FormatError(path, f"{where}: unsupported joint Type {kind!r}; "
                              f"expected one of {', '.join(_KNOWN_TYPES)}")
        parent = joint.get("Parent")
        if not isinstance(parent, int) or isinstance(parent, bool):
            raise FormatError(path, f"{where}: missing or invalid 'Parent'")
        if j == 0 and (parent != -1 or kind != "none"):
            raise FormatError(path, f"{where}: joint 0 must be the root (Parent -1, Type none)")
        if j > 0 and (not 0 <= parent < j or kind == "none"):
            raise FormatError(path, f"{where}: parent {parent} must be an earlier joint and "
                              "only the root may have Type none")
        for a in "XYZ":
            if _number(path, joint, f"AttachTheta{a}", where, default=0.0) != 0.0:
                raise FormatError(path, f"{where}: non-zero AttachTheta{a} is not supported")
        offsets.append([_number(path, joint, f"Attach{a}", where) for a in "XYZ"])
        names.append(name)
        parents.append(parent)
        types.append(kind)
        if kind == "spherical":
            dofs += ball_dofs(j, name, BALL_AXES, BALL_SUFFIXES,
                              [_limits(path, joint, where, k) for k in range(3)])
        elif kind == "revolute":
            dofs += ball_dofs(j, name, [(0.0, 0.0, 1.0)], ["rz"], [_limits(path, joint, where, 0)])
    rest = np.zeros((len(names), 3))
    for j, p in enumerate(parents):
        rest[j] = offsets[j] if p < 0 else rest[p] + np.asarray(offsets[j])
    require_finite(path, rest, "joint", names)
    rest_list = list(rest)
    bodies = data.get("BodyDefs") if isinstance(data, dict) else None
    if isinstance(bodies, list):
        by_name = {b.get("Name"): b for b in bodies if isinstance(b, dict)}
        has_child = set(parents)
        for j, name in enumerate(list(names)):
            if j in has_child or types[j] in ("none", "fixed") or name not in by_name:
                continue
            end = _end_point(path, by_name[name], f"body {name!r}")
            if end is not None and f"{name}_end" not in names:
                names.append(f"{name}_end")
                parents.append(j)
                rest_list.append(rest[j] + end)
    try:
        skeleton = Skeleton(names, parents, np.stack(rest_list), dofs, name=path.stem)
    except ShapeError as e:
        raise FormatError(path, str(e)) from None
    return skeleton, types


def read_deepmimic(clip: str | Path, character: str | Path) -> Motion:
    """Read a DeepMimic clip into a :class:`Motion` of :func:`deepmimic_skeleton`.

    Per frame the root quaternion (w, x, y, z) and position become the root
    twist ``x[:6]`` (Eq. 2.20–2.23 via :func:`~posenet_hybrid.body.kinematics.root_twist`); each
    spherical joint's local quaternion (w, x, y, z), normalised, is split into
    ``Rx(θ1) Ry(θ2) Rz(θ3)`` with :func:`posenet_hybrid.geometry.so3.euler_angles`
    (middle angle in ``[−π/2, π/2]``, gimbal lock handled there); a revolute
    joint's angle is copied. Angles are not clamped to the file's limits.
    Pose vector as in Eq. (2.54).

    Frame rate: ``Frames[i][0]`` is the duration of frame ``i`` (DeepMimic
    gives the last keyframe duration 0, which is allowed). ``fps = 1 / mean``
    of the durations of all frames but the last (of the only frame for a
    one-frame clip). The durations need not be equal (``humanoid3d_roll.txt``
    has one doubled frame); the frames are then taken as evenly spaced at
    the mean duration.

    Args:
        clip: the ``humanoid3d_*.txt`` clip (JSON with ``Frames``).
        character: ``humanoid3d_character.json``.

    Returns:
        A :class:`Motion` with float64 poses ``(T, D)`` (``D = 6 + 28`` for the
        humanoid3d character), metres and radians, Y up; ``name`` = the clip's
        stem.

    Raises:
        FormatError: malformed clip or character (bad JSON, missing
            ``Frames``, a frame of the wrong length or with non-numeric values,
            zero/negative duration, zero quaternion).
    """
    path = Path(clip)
    skeleton, types = _character(Path(character))
    data = read_json(path)
    if not isinstance(data, dict) or "Frames" not in data:
        raise FormatError(path, "missing key 'Frames'")
    frames = data["Frames"]
    if not isinstance(frames, list) or not frames:
        raise FormatError(path, "'Frames' must be a non-empty list of frames")
    width = 1 + 3 + 4 + sum(_VALUES_PER_TYPE[t] for t in types[1:])
    for i, f in enumerate(frames):
        if not isinstance(f, list) or len(f) != width:
            n = len(f) if isinstance(f, list) else type(f).__name__
            raise FormatError(path, f"frame {i}: expected a list of {width} numbers, got {n}")
        if not all(_is_number(v) for v in f):
            bad = next(v for v in f if not _is_number(v))
            raise FormatError(path, f"frame {i}: {bad!r} is not a finite number")
    a = torch.tensor(frames, dtype=torch.float64)
    T = a.shape[0]
    dt = a[:, 0]
    bad = dt <= 0
    if T > 1:
        bad[-1] = dt[-1] < 0  # the last keyframe's duration may be 0
    if bad.any():
        i = int(torch.nonzero(bad)[0])
        raise FormatError(path, f"frame {i}: duration must be positive, got {float(dt[i])}")
    fps = 1.0 / float(dt[:-1].mean() if T > 1 else dt[0])
    if not math.isfinite(fps) or fps <= 0:
        raise FormatError(path, f"frame durations (Frames[i][0], seconds) give no finite "
                                f"positive frame rate (1 / mean = {fps})")

    cols, blocks = 8, []
    for t in types[1:]:
        k = _VALUES_PER_TYPE[t]
        blocks.append((t, a[:, cols:cols + k]))
        cols += k
    quats = [a[:, 4:8]] + [b for t, b in blocks if t == "spherical"]
    norms = torch.stack([q.norm(dim=-1) for q in quats], dim=1)
    if (norms < 1e-8).any():
        i = int(torch.nonzero((norms < 1e-8).any(dim=1))[0])
        raise FormatError(path, f"frame {i}: zero quaternion")
    R_root = quaternion.to_matrix(a[:, 4:8])
    twist = root_twist(R_root, a[:, 1:4], skeleton.rest_positions[0])
    axes = torch.tensor(BALL_AXES, dtype=torch.float64)
    parts = [twist]
    for t, b in blocks:
        if t == "spherical":
            parts.append(so3.euler_angles(quaternion.to_matrix(b), axes))
        elif t == "revolute":
            parts.append(b)
    poses = torch.cat(parts, dim=1)
    require_finite(path, poses, "frame")
    return Motion(skeleton, poses, fps, path.stem)
