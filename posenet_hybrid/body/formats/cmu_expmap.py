"""Reader of the CMU exponential-map CSV files (``cmu38_expmap``).

One frame per line, ``3 + 3·J`` comma-separated numbers: the root
translation (CMU units), then the exponential map (axis-angle, radians) of
each of the ``J = 38`` joints of ``cmu38_skeleton.json``. The file's forward
kinematics use row vectors: with ``R_j = exp(r̂_j)`` (Eq. 2.10, Rodrigues) and
offsets ``o_j``,

``G_root = R_root``, ``p_root = o_root + t``, ``p_j = o_j · G_k + p_k``,
``G_j = R_j · G_k`` (``k`` the parent of ``j``).

In this package's column-vector convention the world orientation of joint
``j`` is ``A_j = G_jᵀ = A_k · R_jᵀ``: the root orientation is ``R_rootᵀ`` and
the rotation of joint ``j`` relative to its parent (in the world-aligned rest
frame, ``G_sb(0) = I``) is ``R_jᵀ``.
"""

from __future__ import annotations

import math
import numbers
from pathlib import Path

import numpy as np
import torch

from ...errors import ConfigError, FormatError, ShapeError
from ...geometry import so3
from ..kinematics import root_twist
from ..motion import Motion
from ..skeleton import Skeleton
from ._common import ball_dofs, read_json, require_finite

__all__ = ["read_cmu_expmap", "cmu38_skeleton", "BALL_AXES", "BALL_SUFFIXES"]

#: Axes of the three revolute DoFs of every ball joint, in application order
#: (``exp(θx x̂) exp(θy ŷ) exp(θz ẑ)``), world frame of the rest pose.
BALL_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
#: DoF name suffixes matching :data:`BALL_AXES` (``"lfemur_rx"`` …).
BALL_SUFFIXES = ("rx", "ry", "rz")


def _load_skeleton_json(path: Path) -> tuple[list[str], list[int], np.ndarray]:
    """Names, parents and ``(J, 3)`` offsets from ``cmu38_skeleton.json``."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise FormatError(path, "expected a JSON object with 'names', 'parent', 'offsets'")
    for key in ("names", "parent", "offsets"):
        if key not in data:
            raise FormatError(path, f"missing key {key!r}")
    names, parents, offsets = data["names"], data["parent"], data["offsets"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise FormatError(path, "'names' must be a non-empty list of strings")
    J = len(names)
    if (not isinstance(parents, list) or len(parents) != J
            or not all(isinstance(p, int) and not isinstance(p, bool) for p in parents)):
        raise FormatError(path, f"'parent' must be a list of {J} integers")
    if (not isinstance(offsets, list) or len(offsets) != J
            or not all(isinstance(o, list) and len(o) == 3 for o in offsets)
            or not all(_is_number(v) for o in offsets for v in o)):
        raise FormatError(path, f"'offsets' must be a list of {J} triples of numbers")
    off = np.asarray(offsets, dtype=np.float64)
    if not np.isfinite(off).all():
        raise FormatError(path, "'offsets' contains non-finite values")
    if parents[0] != -1:
        raise FormatError(path, "joint 0 must be the root (parent -1)")
    for j, p in enumerate(parents[1:], start=1):
        if not 0 <= p < j:
            raise FormatError(path, f"joint {names[j]!r}: parent {p} must be an earlier joint")
    return names, parents, off


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def cmu38_skeleton(skeleton_json: str | Path, scale: float = 1.0) -> Skeleton:
    """The :class:`Skeleton` of a ``cmu38_skeleton.json`` file.

    Joints in file order with the file's names and parents; rest positions
    are the accumulated offsets times ``scale`` (CMU units for ``scale = 1``;
    ``scale = 0.056444`` gives metres), Y up. Every joint except the root and
    the end sites (names ending in ``_end``, 0 DoF) is a ball joint of three
    revolute DoFs about the world x, y, z axes applied in that order,
    ``exp(θx ξ̂x) exp(θy ξ̂y) exp(θz ξ̂z)`` with twists ``(−ω × q_j, ω)``
    (Eq. 2.53, §2.1.9), named ``<joint>_rx``, ``_ry``, ``_rz``, unlimited.

    Args:
        skeleton_json: path of ``cmu38_skeleton.json``.
        scale: length unit of the result per CMU unit.

    Raises:
        FormatError: the skeleton file is malformed.
    """
    path = Path(skeleton_json)
    names, parents, off = _load_skeleton_json(path)
    rest = np.zeros_like(off)
    for j, p in enumerate(parents):
        rest[j] = off[j] if p < 0 else rest[p] + off[j]
    require_finite(path, rest * float(scale), "joint", names)
    dofs = []
    for j, name in enumerate(names):
        if j == 0 or name.endswith("_end"):
            continue
        dofs += ball_dofs(j, name, BALL_AXES, BALL_SUFFIXES)
    try:
        return Skeleton(names, parents, rest * float(scale), dofs, name="cmu38")
    except ShapeError as e:
        raise FormatError(path, str(e)) from None


def _parse_csv(path: Path, n_cols: int) -> tuple[np.ndarray, list[int]]:
    """``(T, n_cols)`` float64 values of a comma-separated file (blank lines skipped) and the
    1-based line number of each row."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FormatError(path, "not a UTF-8 text file") from None
    rows = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip()]
    if not rows:
        raise FormatError(path, "empty file: no frames")
    counts = np.fromiter((line.count(",") + 1 for _, line in rows), dtype=np.int64,
                         count=len(rows))
    bad = np.flatnonzero(counts != n_cols)
    if bad.size:
        k = int(bad[0])
        raise FormatError(path, f"expected {n_cols} comma-separated values, found {counts[k]}",
                          rows[k][0])
    try:
        values = np.array(",".join(line for _, line in rows).split(","), dtype=np.float64)
    except ValueError:
        for lineno, line in rows:
            for col, tok in enumerate(line.split(",")):
                try:
                    float(tok)
                except ValueError:
                    raise FormatError(path, f"column {col + 1}: {tok.strip()!r} is not a number",
                                      lineno) from None
        raise FormatError(path, "unparsable values") from None  # pragma: no cover
    values = values.reshape(len(rows), n_cols)
    finite = np.isfinite(values)
    if not finite.all():
        r, c = np.argwhere(~finite)[0]
        raise FormatError(path, f"column {c + 1}: non-finite value {values[r, c]}", rows[r][0])
    return values, [n for n, _ in rows]


def read_cmu_expmap(path: str | Path, skeleton_json: str | Path, scale: float = 1.0,
                    fps: float = 120.0) -> Motion:
    """Read a CMU exponential-map CSV file into a :class:`Motion`.

    The skeleton is :func:`cmu38_skeleton` (ball joints as revolute DoFs about
    the world x, y, z axes, in that order; root and ``*_end`` sites have none).
    Per frame the root orientation ``A_root = R_rootᵀ`` and position
    ``p_root = (o_root + t)·scale`` become the root twist ``x[:6]`` (Eq.
    2.20–2.23 via :func:`~posenet_hybrid.body.kinematics.root_twist`), and each ball joint's local
    rotation ``R_jᵀ`` is split into ``Rx(θ1) Ry(θ2) Rz(θ3)`` with
    :func:`posenet_hybrid.geometry.so3.euler_angles` (middle angle in
    ``[−π/2, π/2]``; gimbal lock handled there). The rotations of end sites in
    the file move nothing and are dropped. The pose vector follows Eq. (2.54).

    Args:
        path: the ``.txt`` CSV file, radians and CMU units.
        skeleton_json: path of ``cmu38_skeleton.json`` (names, parents, offsets).
        scale: length unit of the result per CMU unit (1: CMU units,
            0.056444: metres); applied to offsets and root translation.
        fps: frame rate of the file (the CMU data are 120 fps).

    Returns:
        A :class:`Motion` with float64 poses ``(T, 6 + 3·(J − 1 − #end sites))``
        (``(T, 6 + 90)`` for cmu38: 30 ball joints), ``name`` = the file stem.

    Raises:
        FormatError: malformed skeleton or motion file (wrong column count on
            a line, non-numeric or non-finite values, empty file).
        ConfigError: non-positive ``scale`` or ``fps``.
    """
    for arg, value in (("scale", scale), ("fps", fps)):
        if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
            raise ConfigError(f"{arg} must be a positive number, got {value!r}")
    path = Path(path)
    skeleton = cmu38_skeleton(skeleton_json, scale)
    J = skeleton.n_joints
    values, lines = _parse_csv(path, 3 + 3 * J)
    values = torch.from_numpy(values)
    T = values.shape[0]
    ball_joints = sorted({d.joint for d in skeleton.dofs})  # DoF order: joint order, then x, y, z
    used = [0] + ball_joints  # end sites' rotations move nothing
    R = so3.exp(values[:, 3:].reshape(T, J, 3)[:, used])  # (T, 1 + n_ball, 3, 3), row vectors
    local = R.transpose(-1, -2)  # column-vector local rotations R_jᵀ
    q_root = skeleton.rest_positions[0]
    p_root = q_root + values[:, :3] * float(scale)
    twist = root_twist(local[:, 0], p_root, q_root)
    axes = torch.tensor(BALL_AXES, dtype=torch.float64)
    angles = so3.euler_angles(local[:, 1:], axes).reshape(T, -1)
    poses = torch.cat([twist, angles], dim=1)
    require_finite(path, poses, "frame", lines=lines)
    return Motion(skeleton, poses, float(fps), path.stem)
