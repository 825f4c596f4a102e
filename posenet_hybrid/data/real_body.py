"""The subject's body and start pose of a user's own recording (``body.json``, ``start_pose.*``).

Part of the real-recording layout of :mod:`posenet_hybrid.data.real`. The body is the
``thesis31`` skeleton (:func:`~posenet_hybrid.body.presets.thesis31`; world frame of
the calibration, z up, metres) with the subject's proportions.

``body.json`` (optional) — one of::

    {"height": 1.80}                                   # thesis31 scaled to the height (m)
    {"height": 1.80, "bone_lengths": {"left_knee": 0.42, ...}}
        # distance (m) of a joint to its parent joint in the rest pose
        # (Skeleton.bone_lengths; thesis31 joint names); joints not listed keep the
        # proportions of thesis31(height); segment directions stay thesis31's
    {"rest_positions": {"root": [0, 0, 0.95], ...}}    # every joint (m), or a (30, 3) list
                                                       # in thesis31 joint order
    {"shape": {"height_scale": 1.02, "lengths": {"knee": 1.03, ...}, "radii": {"thigh": 1.2, ...}}}
        # factors on the template thesis31(1.75) (posenet_hybrid.body.shape.BodyShape): height,
        # segment lengths and part radii by side-less name, the same on both sides; this is
        # what the body fit writes (posenet-hybrid fit-body, track --body fit)

Without ``body.json`` the body comes from a thesis31 ``start_pose.bvh`` (its offsets),
else it is ``thesis31()`` (1.75 m) with a warning.

The start pose (frame 0; the trackers start there), exactly one of:

``start_pose.npy``
    the ``(31,)`` pose vector (root twist ``(v, ω)``, then 25 joint angles in
    radians; Eq. 2.54) of the subject's skeleton;
``start_pose.json``
    ``{"pose": [31 numbers]}`` (the same vector), or
    ``{"root_position": [x, y, z], "root_orientation": [w, x, y, z] or 3x3,
    "angles": {"left_knee_flexion": 0.3, ...}, "units": "radians"|"degrees"}`` —
    the root joint's world position (m) and orientation, and joint angles by DoF name
    (missing ones are 0); either form may add ``"exact": true`` when the pose is the true
    one (then ``track`` uses it as it is instead of fitting it to frame 0);
``start_pose.bvh``
    frame ``bvh_frame`` of a BVH file: a thesis31 BVH (as ``posenet-hybrid track``
    writes, :func:`~posenet_hybrid.body.formats.write_bvh`) is mapped exactly; a CMU or
    DeepMimic BVH is retargeted (:func:`~posenet_hybrid.body.retarget.retarget`; give
    ``bvh_scale``, e.g. 0.056444 for CMU units).

Joint angles must lie within the thesis31 limits (1e-6 rad slack).
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import torch

from ..body.formats import read_bvh
from ..body.kinematics import root_twist
from ..body.presets import thesis31
from ..body.skeleton import Skeleton
from ..errors import FormatError, PosenetError, PosenetWarning, ShapeError
from ..geometry import quaternion, se3, so3
from .sequence import read_json

__all__ = ["read_body", "read_body_shape", "read_radius_scale", "start_pose_is_exact", "read_start_pose",
           "write_body_json", "START_POSE_FILES"]

START_POSE_FILES = ("start_pose.npy", "start_pose.json", "start_pose.bvh")
_LIMIT_SLACK = 1e-6


def _floats(path: Path, name: str, v, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise FormatError(path, f"field {name!r} must be {what}, got {v!r}") from None
    if a.shape != shape:
        raise FormatError(path, f"field {name!r} must be {what}, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise FormatError(path, f"field {name!r} has NaN or infinite values")
    return a


def _height(path: Path, d: dict) -> float:
    h = d.get("height", 1.75)
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not 0.5 <= h <= 2.6:
        raise FormatError(path, f"field 'height' must be a standing height in metres (0.5-2.6), "
                                f"got {h!r}")
    return float(h)


def _body_shape(path: Path, d: dict):
    """The :class:`~posenet_hybrid.body.shape.BodyShape` of a body.json ``{"shape": {...}}``."""
    from ..body.shape import BodyShape

    try:
        return BodyShape.from_dict(d["shape"])
    except (ShapeError, TypeError, ValueError) as e:
        raise FormatError(path, f"field 'shape': {e}") from None


def read_body_shape(path: str | Path):
    """The :class:`~posenet_hybrid.body.shape.BodyShape` of a body.json holding ``{"shape": {...}}``
    (as a body fit writes it); FormatError naming the file otherwise."""
    path = Path(path)
    d = read_json(path)
    if not isinstance(d, dict) or "shape" not in d:
        raise FormatError(path, "expected a body.json with a 'shape' field (as posenet-hybrid "
                                "fit-body writes it)")
    return _body_shape(path, d)


def read_radius_scale(directory: str | Path) -> dict[str, float] | None:
    """``{bone: factor}`` of the part radii from ``body.json``'s ``shape`` (``radii``), or None."""
    p = Path(directory) / "body.json"
    if not p.is_file():
        return None
    d = read_json(p)
    if not isinstance(d, dict) or "shape" not in d:
        return None
    return _body_shape(p, d).mesh_factors()


def _body_json(path: Path) -> Skeleton:
    d = read_json(path)
    if not isinstance(d, dict):
        raise FormatError(path, "must hold a JSON object {height | bone_lengths | rest_positions | shape}")
    unknown = sorted(set(d) - {"height", "bone_lengths", "rest_positions", "shape"})
    if unknown:
        raise FormatError(path, f"unknown field(s) {unknown}; known: height, bone_lengths, "
                                f"rest_positions, shape")
    if "shape" in d:
        if len(d) > 1:
            raise FormatError(path, "field 'shape' (as posenet-hybrid fit-body writes it) stands alone")
        return _body_shape(path, d).skeleton()
    if "bone_lengths" in d and "rest_positions" in d:
        raise FormatError(path, "give 'bone_lengths' or 'rest_positions', not both")
    base = thesis31(_height(path, d))
    names = base.joint_names
    rest = base.rest_positions.clone()
    if "rest_positions" in d:
        rp = d["rest_positions"]
        if isinstance(rp, dict):
            miss = [n for n in names if n not in rp]
            extra = sorted(set(rp) - set(names))
            if miss or extra:
                raise FormatError(path, f"field 'rest_positions' must name every thesis31 joint "
                                        f"(missing {miss}, unknown {extra})")
            rp = [rp[n] for n in names]
        rest = torch.from_numpy(_floats(path, "rest_positions", rp, (len(names), 3),
                                        f"({len(names)}, 3) joint positions in metres"))
    elif "bone_lengths" in d:
        bl = d["bone_lengths"]
        if not isinstance(bl, dict):
            raise FormatError(path, "field 'bone_lengths' must map joint names to metres")
        for n, v in bl.items():
            if n not in names or n == names[0]:
                raise FormatError(path, f"field 'bone_lengths': {n!r} is not a non-root thesis31 "
                                        f"joint; joints: {', '.join(names[1:])}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 2:
                raise FormatError(path, f"field 'bone_lengths': {n!r} must be a length in metres "
                                        f"(0-2), got {v!r}")
        for j in range(1, len(names)):
            p = base.parents[j]
            off = base.rest_positions[j] - base.rest_positions[p]
            if names[j] in bl:
                off = off / off.norm() * float(bl[names[j]])
            rest[j] = rest[p] + off
    return base.with_rest_positions(rest, name="thesis31_subject")


def _is_thesis31_bvh(sk: Skeleton, base: Skeleton) -> bool:
    return all(n in sk.joint_names for j, n in enumerate(base.joint_names) if not base.is_end_site[j])


def _bvh_joint(base: Skeleton, j: int) -> str:
    """Name of thesis31 joint ``j`` in a BVH written by write_bvh (end sites: ``<parent>_end``)."""
    return base.joint_names[base.parents[j]] + "_end" if base.is_end_site[j] else base.joint_names[j]


def start_pose_is_exact(directory: str | Path) -> bool:
    """Whether ``start_pose.json`` says ``"exact": true`` (the other start-pose files cannot)."""
    p = Path(directory) / "start_pose.json"
    if not p.is_file():
        return False
    d = read_json(p)
    return isinstance(d, dict) and d.get("exact") is True


def read_body(directory: str | Path, bvh_scale: float = 1.0) -> Skeleton:
    """The subject's thesis31 skeleton (see the module docstring for the sources)."""
    d = Path(directory)
    if (d / "body.json").is_file():
        return _body_json(d / "body.json")
    base = thesis31()
    bvh = d / "start_pose.bvh"
    if bvh.is_file():
        sk = read_bvh(bvh, bvh_scale).skeleton
        if _is_thesis31_bvh(sk, base):
            try:
                rest = torch.stack([sk.rest_positions[sk.joint_index(_bvh_joint(base, j))]
                                    for j in range(base.n_joints)])
            except (KeyError, ValueError):
                raise FormatError(bvh, "a thesis31 BVH must have the end sites of thesis31") from None
            return base.with_rest_positions(rest, name="thesis31_subject")
    warnings.warn(PosenetWarning(f"{d}: no body.json; using the thesis31 body of height 1.75 m "
                                 f"(give the subject's height or bone lengths in body.json; "
                                 f"posenet-hybrid track fits the body by default, fit-body writes one)"),
                  stacklevel=2)
    return base.with_rest_positions(base.rest_positions, name="thesis31_subject")


def _check_pose(path: Path, skeleton: Skeleton, x: np.ndarray) -> torch.Tensor:
    D = skeleton.pose_dim
    if x.shape != (D,):
        raise FormatError(path, f"the start pose must be the ({D},) pose vector (root twist, then "
                                f"{D - 6} joint angles in radians), got shape {x.shape}")
    if not np.isfinite(x).all():
        raise FormatError(path, "the start pose has NaN or infinite values")
    lo, hi = skeleton.limits()
    out = np.nonzero((x < lo.numpy() - _LIMIT_SLACK) | (x > hi.numpy() + _LIMIT_SLACK))[0]
    if len(out):
        i = int(out[0])
        dof = skeleton.dofs[i - 6]
        raise FormatError(path, f"joint angle {dof.name!r} = {x[i]:.6g} rad is outside its limits "
                                f"[{dof.lower:.4g}, {dof.upper:.4g}] rad")
    return torch.from_numpy(np.clip(x, lo.numpy(), hi.numpy()))


def _pose_json(path: Path, skeleton: Skeleton) -> np.ndarray:
    d = read_json(path)
    if not isinstance(d, dict):
        raise FormatError(path, "must hold a JSON object {pose} or {root_position, "
                                "root_orientation, angles}")
    D = skeleton.pose_dim
    if isinstance(d.get("exact", False), bool) is False:
        raise FormatError(path, f"field 'exact' must be true or false, got {d['exact']!r}")
    d = {k: v for k, v in d.items() if k != "exact"}
    if "pose" in d:
        if set(d) - {"pose"}:
            raise FormatError(path, "give 'pose' alone or root_position/root_orientation/angles")
        return _floats(path, "pose", d["pose"], (D,), f"{D} numbers (root twist, joint angles)")
    unknown = sorted(set(d) - {"root_position", "root_orientation", "angles", "units"})
    if unknown:
        raise FormatError(path, f"unknown field(s) {unknown}; known: pose, root_position, "
                                f"root_orientation, angles, units")
    for k in ("root_position", "root_orientation"):
        if k not in d:
            raise FormatError(path, f"missing field {k!r}")
    units = d.get("units", "radians")
    if units not in ("radians", "degrees"):
        raise FormatError(path, f"field 'units' must be 'radians' or 'degrees', got {units!r}")
    p = _floats(path, "root_position", d["root_position"], (3,), "3 numbers (metres)")
    ro = d["root_orientation"]
    a = np.asarray(ro, dtype=object)
    if a.shape == (4,):
        q = _floats(path, "root_orientation", ro, (4,), "a (w, x, y, z) quaternion or a 3x3 rotation")
        R = quaternion.to_matrix(quaternion.validate_unit(torch.from_numpy(q),
                                                          name="field 'root_orientation'", path=path))
    else:
        R = torch.from_numpy(_floats(path, "root_orientation", ro, (3, 3),
                                     "a (w, x, y, z) quaternion or a 3x3 rotation"))
        if not bool(so3.is_rotation(R, atol=1e-4)):
            raise FormatError(path, "field 'root_orientation' must be a rotation matrix "
                                    "(orthonormal, det +1)")
    x = np.zeros(D)
    x[:6] = root_twist(R, torch.from_numpy(p), skeleton.rest_positions[0]).numpy()
    angles = d.get("angles", {})
    if not isinstance(angles, dict):
        raise FormatError(path, "field 'angles' must map DoF names to angles")
    names = skeleton.dof_names
    for n, v in angles.items():
        if n not in names:
            raise FormatError(path, f"field 'angles': unknown DoF {n!r}; DoFs: {', '.join(names)}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FormatError(path, f"field 'angles': {n!r} must be a finite number, got {v!r}")
        x[6 + names.index(n)] = math.radians(v) if units == "degrees" else float(v)
    return x


def _pose_bvh(path: Path, skeleton: Skeleton, frame: int, scale: float) -> np.ndarray:
    m = read_bvh(path, scale)
    if not -len(m) <= frame < len(m):
        raise FormatError(path, f"frame {frame} out of range: the file has {len(m)} frames")
    base = thesis31()
    sk = m.skeleton
    x_src = m.poses[frame].to(torch.float64)
    if _is_thesis31_bvh(sk, base):
        x = np.zeros(skeleton.pose_dim)
        for j in range(base.n_joints):
            mine = [i for i, d in enumerate(skeleton.dofs) if d.joint == j]
            if not mine:
                continue
            jb = sk.joint_index(base.joint_names[j])
            theirs = [i for i, d in enumerate(sk.dofs) if d.joint == jb]
            if len(theirs) != len(mine):
                raise FormatError(path, f"joint {base.joint_names[j]!r} has {len(theirs)} rotation "
                                        f"channels, thesis31 has {len(mine)}")
            for i, k in zip(mine, theirs, strict=True):
                a, b = np.asarray(skeleton.dofs[i].axis), np.asarray(sk.dofs[k].axis)
                dot = float(a @ b)
                if abs(abs(dot) - 1) > 1e-9:
                    raise FormatError(path, f"channel {sk.dofs[k].name!r} is not about the axis of "
                                            f"thesis31 DoF {skeleton.dofs[i].name!r}")
                x[6 + i] = math.copysign(1.0, dot) * float(x_src[6 + k])
        q_src = sk.rest_positions[0]
    else:
        from ..body.retarget import retarget

        try:
            res = retarget(m.slice(frame % len(m), frame % len(m) + 1))
        except ShapeError as e:
            raise FormatError(path, f"not a thesis31 BVH and cannot be retargeted: {e}") from None
        x_src = res.motion.poses[0].to(torch.float64)
        q_src = res.motion.skeleton.rest_positions[0]
        x = x_src.numpy().copy()
    G = se3.exp(x_src[:6])
    R, p = G[:3, :3], G[:3, :3] @ q_src.to(torch.float64) + G[:3, 3]
    x[:6] = root_twist(R, p, skeleton.rest_positions[0]).numpy()
    return x


def read_start_pose(directory: str | Path, skeleton: Skeleton, bvh_frame: int = 0,
                    bvh_scale: float = 1.0) -> torch.Tensor:
    """The ``(D,)`` float64 start pose of ``skeleton`` from exactly one ``start_pose.*`` file."""
    d = Path(directory)
    found = [d / n for n in START_POSE_FILES if (d / n).is_file()]
    if not found:
        raise FormatError(d / "start_pose.json", f"missing start pose: give one of "
                                                 f"{', '.join(START_POSE_FILES)}")
    if len(found) > 1:
        raise FormatError(found[1], f"more than one start pose given ({[p.name for p in found]}); "
                                    f"keep one")
    p = found[0]
    if p.suffix == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise FormatError(p, f"not a readable .npy file: {e}") from None
        if not np.issubdtype(a.dtype, np.floating):
            raise FormatError(p, f"must hold floating-point numbers, got {a.dtype}")
        x = a.astype(np.float64).reshape(-1) if a.shape in ((1, skeleton.pose_dim),) else \
            a.astype(np.float64)
    elif p.suffix == ".json":
        x = _pose_json(p, skeleton)
    else:
        try:
            x = _pose_bvh(p, skeleton, bvh_frame, bvh_scale)
        except FormatError:
            raise
        except PosenetError as e:
            raise FormatError(p, str(e)) from None
    return _check_pose(p, skeleton, x)


def write_body_json(path: str | Path, skeleton: Skeleton) -> Path:
    """Write ``body.json`` with every rest joint position of ``skeleton`` (metres)."""
    path = Path(path)
    rest = {n: [float(v) for v in skeleton.rest_positions[j].tolist()]
            for j, n in enumerate(skeleton.joint_names)}
    path.write_text(json.dumps({"rest_positions": rest}, indent=1) + "\n")
    return path
