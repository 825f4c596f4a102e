"""Pieces shared by the motion-file readers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ...errors import FormatError


def read_text_lines(path: str | Path) -> list[str]:
    """The lines of a text file: UTF-8, else Latin-1 (which decodes any bytes); FormatError if it
    holds NUL bytes (a binary file)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        text = path.read_text(encoding="latin-1")
    if "\x00" in text:
        raise FormatError(path, "not a text file (contains NUL bytes)")
    return text.splitlines()


def read_json(path: str | Path):
    """The JSON value in a UTF-8 file; FormatError (with the line) if it is not UTF-8, empty or
    not valid JSON."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FormatError(path, "not a UTF-8 text file") from None
    if not text.strip():
        raise FormatError(path, "empty file")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(path, f"invalid JSON: {e.msg}", e.lineno) from None


def require_finite(path: str | Path, values, what: str, labels=None, lines=None) -> None:
    """FormatError naming the first row of ``values`` with a non-finite entry.

    Readers call this on what they computed (rest positions, poses, frame rate): finite
    numbers in a file can still overflow after unit conversion or composition (e.g. a
    bone length of 1e308, an angle of −1e308 rad, a Frame Time of 1e-320 s).

    Args:
        path: the file the values came from.
        values: ``(N, ...)`` array or tensor (rows: joints, frames, ...).
        what: the kind of row, e.g. ``"frame"`` or ``"joint"``.
        labels: optional ``N`` names of the rows (joint names); else the 0-based index.
        lines: optional ``N`` 1-based line numbers of the rows in ``path``.
    """
    v = np.asarray(values.detach().cpu() if isinstance(values, torch.Tensor) else values,
                   dtype=np.float64)
    v = v.reshape(v.shape[0] if v.ndim else 1, -1)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        label = repr(labels[i]) if labels is not None else str(i)
        raise FormatError(path, f"{what} {label}: a value is too large or too small: the result "
                                f"in metres/radians is not finite (expected values a float64 "
                                f"holds after unit conversion)", None if lines is None else lines[i])


def axis_rotations(axis: int, angle) -> np.ndarray:
    """``(..., 3, 3)`` rotations by ``angle (...)`` radians about coordinate axis ``axis``
    (0, 1, 2 = x, y, z), float64: the Euler-angle channels of BVH and ASF/AMC files."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., j, j] = c, c
    R[..., i, j], R[..., j, i] = -s, s
    return R


def ball_dofs(joint: int, prefix: str, axes, suffixes, limits=None):
    """Consecutive revolute :class:`~posenet_hybrid.body.skeleton.Dof` s of one joint.

    Args:
        joint: joint index.
        prefix: joint name; DoF names are ``f"{prefix}_{suffix}"``.
        axes: iterable of unit 3-vectors (rest-frame world axes), in application order.
        suffixes: names of the DoFs, same length as ``axes``.
        limits: optional list of ``(lower, upper)`` radians per DoF.
    """
    from ..skeleton import Dof

    out = []
    for k, (axis, suffix) in enumerate(zip(axes, suffixes, strict=True)):
        lo, hi = (limits[k] if limits is not None else (float("-inf"), float("inf")))
        out.append(Dof(f"{prefix}_{suffix}", joint, tuple(float(a) for a in axis), lo, hi))
    return out
