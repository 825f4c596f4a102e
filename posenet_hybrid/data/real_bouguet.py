"""Calibration files of the Caltech camera calibration toolbox for Matlab (J.-Y. Bouguet).

Part of the real-recording layout of :mod:`posenet_hybrid.data.real`: a camera of
``calibration/`` may be given as ``<name>.m`` or ``Calib_Results_<name>.m`` (the
toolbox's ``Calib_Results.m``, renamed per camera), a Matlab script of assignments::

    fc = [ 657.46 ; 657.94 ];            % focal lengths (pixels)
    cc = [ 303.19 ; 242.55 ];            % principal point (pixels)
    alpha_c = 0.000;                     % skew: angle coefficient of the pixel axes
    kc = [ -0.2535 ; 0.1187 ; -0.00028 ; 0.00005 ; 0.0 ];   % (k1, k2, p1, p2, k3)
    nx = 640;  ny = 480;                 % image size (optional: else the frames' size)
    Rc_ext = [ 0.99 -0.01 0.02 ; ...     % world -> camera rotation (3x3), or
               ... ];                    %   omc_ext = [ ... ] (3x1 Rodrigues vector)
    Tc_ext = [ -98.2 ; -89.3 ; 436.4 ];  % world -> camera translation, toolbox units

The extrinsic parameters are those of the toolbox's "Comp. Extrinsic" (the world frame
is the calibration grid of that image; put it so that z points up, as the tracker's
world). The toolbox measures the grid in the unit the user typed for the square size,
usually millimetres, so ``Tc_ext`` is taken in **millimetres** unless ``units = 'm';``
(or ``'cm'``, ``'mm'``) is in the file or ``calibration/units.txt`` says otherwise.

The model is the toolbox's: for a point ``p_c = Rc_ext p_w + Tc_ext`` with normalised
coordinates ``x = (p_c[0]/p_c[2], p_c[1]/p_c[2])`` and its distorted ``x_d`` (``kc``:
radial k1, k2, k3, tangential p1, p2 — OpenCV's model and order), the pixel is
``u = fc[0] (x_d[0] + alpha_c x_d[1]) + cc[0]``, ``v = fc[1] x_d[1] + cc[1]``: the camera
matrix ``K = [[fc0, alpha_c fc0, cc0], [0, fc1, cc1], [0, 0, 1]]`` and OpenCV
distortion coefficients ``kc``.

Matlab syntax read: statements end at ``;`` or a newline (outside brackets); in brackets
``;`` and newlines separate rows, spaces and commas columns; ``...`` continues a line;
``%`` starts a comment; a trailing ``'`` transposes; numbers like ``-1.5e-03``. Other
assignments of the file (``fc_error``, ``omc_1``, ``active_images``…) are ignored; a
missing or malformed field we need is a :class:`~posenet_hybrid.errors.FormatError`
naming the file, the camera and the field.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import FormatError

__all__ = ["parse_matlab", "read_bouguet_file", "bouguet_camera_name", "write_bouguet_file",
           "BOUGUET_PREFIX"]

BOUGUET_PREFIX = "Calib_Results_"
_NUMBER = re.compile(r"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eEdD][+-]?\d+)?$|^[+-]?(?:Inf|inf|NaN|nan)$")
_ASSIGN = re.compile(r"^\s*([A-Za-z]\w*)\s*=\s*(.*?)\s*$", re.S)


def bouguet_camera_name(path: Path) -> str:
    """Camera name of a toolbox file: ``Calib_Results_cam0.m`` and ``cam0.m`` are ``cam0``."""
    stem = path.stem
    return stem[len(BOUGUET_PREFIX):] if stem.startswith(BOUGUET_PREFIX) and \
        len(stem) > len(BOUGUET_PREFIX) else stem


def _statements(text: str) -> list[tuple[int, str]]:
    """``(line, statement)`` pairs of a Matlab script: comments and continuations removed,
    brackets kept whole (their ``;`` and newlines stay: they separate rows)."""
    out: list[tuple[int, str]] = []
    cur: list[str] = []
    depth, i, n, line, start, prev = 0, 0, len(text), 1, None, ""

    def flush():
        s = "".join(cur).strip()
        if s:
            out.append((start, s))
        cur.clear()

    while i < n:
        ch = text[i]
        if ch == "%":  # comment to the end of the line
            while i < n and text[i] != "\n":
                i += 1
            continue
        if text.startswith("...", i):  # continuation: the rest of the line is a comment
            while i < n and text[i] != "\n":
                i += 1
            i, line = i + 1, line + 1
            cur.append(" ")
            continue
        if ch == "'" and not (prev.isalnum() or prev in "_.])}'"):  # a string, not a transpose
            j, buf = i + 1, ["'"]
            while True:
                if j >= n or text[j] == "\n":
                    raise FormatError(None, "unterminated string", line)
                if text[j] == "'":
                    if j + 1 < n and text[j + 1] == "'":
                        buf.append("''")
                        j += 2
                        continue
                    buf.append("'")
                    j += 1
                    break
                buf.append(text[j])
                j += 1
            start = line if start is None else start
            cur.append("".join(buf))
            i, prev = j, "'"
            continue
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth = max(depth - 1, 0)
        if depth == 0 and ch in ";,\n":
            flush()
            start = None
        else:
            if start is None and not ch.isspace():
                start = line
            cur.append(ch)
        if ch == "\n":
            line += 1
        elif not ch.isspace():
            prev = ch
        i += 1
    flush()
    return out


def _value(rhs: str):
    """A number, a string or a 2-D float array of one Matlab right-hand side (None: other)."""
    r = rhs.strip()
    transpose = False
    if r.endswith("'") and r[:-1].rstrip().endswith("]"):
        transpose, r = True, r[:-1].rstrip()
    if len(r) >= 2 and r[0] == "'" and r[-1] == "'" and not transpose:
        return r[1:-1].replace("''", "'")
    if _NUMBER.match(r):
        return float(r.replace("d", "e").replace("D", "e"))
    if not (r.startswith("[") and r.endswith("]")):
        return None
    body = r[1:-1]
    if "[" in body or "]" in body:
        return None
    rows = [row for row in re.split(r"[;\n]", body) if row.strip()]
    vals = []
    for row in rows:
        toks = [t for t in re.split(r"[\s,]+", row.strip()) if t]
        if not all(_NUMBER.match(t) for t in toks):
            return None
        vals.append([float(t.replace("d", "e").replace("D", "e")) for t in toks])
    if not vals:
        return np.zeros((0, 0))
    if len({len(v) for v in vals}) > 1:
        return ValueError(f"rows of different lengths ({', '.join(str(len(v)) for v in vals)})")
    a = np.asarray(vals, dtype=np.float64)
    return a.T if transpose else a


def parse_matlab(path: str | Path) -> dict[str, tuple[int, object]]:
    """``{name: (line, value)}`` of the assignments of a Matlab script (see the module
    docstring); ``value`` is a float, a str, a 2-D float64 array, a ValueError (a malformed
    matrix) or None (an expression that is not a literal). Later assignments win."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise FormatError(path, f"cannot read: {e}") from None
    try:
        stmts = _statements(text)
    except FormatError as e:
        raise FormatError(path, str(e).split(": ", 1)[-1], e.line) from None
    out = {}
    for line, s in stmts:
        m = _ASSIGN.match(s)
        if m:
            out[m.group(1)] = (line, _value(m.group(2)))
    return out


def _field(path: Path, fields: dict, name: str, shapes: tuple[tuple[int, int], ...], what: str,
           required: bool = True) -> np.ndarray | None:
    if name not in fields:
        if required:
            raise FormatError(path, f"camera {bouguet_camera_name(path)!r}: missing field "
                                    f"{name!r} ({what})")
        return None
    line, v = fields[name]
    where = f"camera {bouguet_camera_name(path)!r} field {name!r}"
    if isinstance(v, ValueError):
        raise FormatError(path, f"{where}: malformed matrix: {v}", line)
    if isinstance(v, float):
        v = np.array([[v]])
    if not isinstance(v, np.ndarray):
        raise FormatError(path, f"{where} must be {what} (a Matlab matrix of numbers such as "
                                f"[ 1.0 ; 2.0 ])", line)
    if v.shape not in shapes:
        raise FormatError(path, f"{where} must be {what}, got {v.shape[0]}x{v.shape[1]}", line)
    if not np.isfinite(v).all():
        raise FormatError(path, f"{where} has NaN or infinite values", line)
    return v


def _size(path: Path, fields: dict, name: str) -> int | None:
    v = _field(path, fields, name, ((1, 1),), "a positive integer (pixels)", required=False)
    if v is None:
        return None
    x = float(v[0, 0])
    if x <= 0 or x != int(x):
        raise FormatError(path, f"camera {bouguet_camera_name(path)!r} field {name!r} must be a "
                                f"positive integer (pixels), got {x:g}", fields[name][0])
    return int(x)


def read_bouguet_file(path: str | Path, units: dict[str, float], default_unit: str = "mm"):
    """The parameters of one toolbox file.

    Args:
        path: the ``.m`` file.
        units: unit name → metres (``{"m": 1, "cm": 0.01, "mm": 0.001}``).
        default_unit: the unit of ``Tc_ext`` when the file has no ``units`` field.

    Returns:
        ``(K (3, 3), R (3, 3), t (3,) metres, dist (5,) or (4,), size, unit)``: float64 numpy
        arrays, the image size ``(nx, ny)`` or None, and the file's own ``units`` or None.
    """
    import cv2

    path = Path(path)
    f = parse_matlab(path)
    cam = bouguet_camera_name(path)
    fc = _field(path, f, "fc", ((2, 1), (1, 2)), "2 focal lengths in pixels, [ fx ; fy ]").ravel()
    cc = _field(path, f, "cc", ((2, 1), (1, 2)), "the principal point in pixels, [ cx ; cy ]").ravel()
    al = _field(path, f, "alpha_c", ((1, 1),), "one skew coefficient", required=False)
    alpha = 0.0 if al is None else float(al[0, 0])
    kc = _field(path, f, "kc", ((5, 1), (1, 5), (4, 1), (1, 4)),
                "5 distortion coefficients [ k1 ; k2 ; p1 ; p2 ; k3 ]", required=False)
    kc = np.zeros(5) if kc is None else kc.ravel()
    if not (fc > 0).all():
        raise FormatError(path, f"camera {cam!r} field 'fc' must be positive focal lengths "
                                f"(pixels), got {fc.tolist()}", f["fc"][0])
    if "Rc_ext" in f:
        R = _field(path, f, "Rc_ext", ((3, 3),), "a 3x3 world-to-camera rotation")
        if abs(np.linalg.det(R) - 1) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
            raise FormatError(path, f"camera {cam!r} field 'Rc_ext' must be a rotation matrix "
                                    f"(orthonormal, det +1)", f["Rc_ext"][0])
    elif "omc_ext" in f:
        om = _field(path, f, "omc_ext", ((3, 1), (1, 3)), "a 3x1 Rodrigues rotation vector")
        R = cv2.Rodrigues(om.reshape(3, 1))[0]
    else:
        raise FormatError(path, f"camera {cam!r}: missing field 'Rc_ext' (3x3 world-to-camera "
                                f"rotation; or 'omc_ext', its Rodrigues vector): the toolbox's "
                                f"'Comp. Extrinsic' gives them")
    T = _field(path, f, "Tc_ext", ((3, 1), (1, 3)), "a 3x1 world-to-camera translation").ravel()
    own = None
    if "units" in f:
        line, own = f["units"]
        if not isinstance(own, str) or own not in units:
            raise FormatError(path, f"camera {cam!r} field 'units' must be one of "
                                    f"{', '.join(repr(k) for k in units)} (a Matlab string, "
                                    f"units = 'mm';), got {own!r}", line)
    K = np.array([[fc[0], alpha * fc[0], cc[0]], [0.0, fc[1], cc[1]], [0.0, 0.0, 1.0]])
    w, h = _size(path, f, "nx"), _size(path, f, "ny")
    if (w is None) != (h is None):
        raise FormatError(path, f"camera {cam!r}: give both 'nx' and 'ny' (image size) or neither")
    return K, R, T * units[own or default_unit], kc, None if w is None else (w, h), own


def write_bouguet_file(path: str | Path, K, R, t, dist=None, size=None, unit: str = "mm",
                       write_units: bool = False) -> Path:
    """Write a toolbox-style ``.m`` file of a camera (``t`` in metres; written in ``unit``)."""
    scale = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[unit]
    K, R, t = (np.asarray(a, np.float64) for a in (K, R, t))
    kc = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    col = lambda v: "[ " + " ; ".join(f"{x:.17g}" for x in np.ravel(v)) + " ]"
    lines = ["% Intrinsic and Extrinsic Camera Parameters", "%",
             "% This script file can be directly executed under Matlab to recover the camera",
             "% intrinsic and extrinsic parameters.", "",
             "%-- Focal length:", f"fc = {col([K[0, 0], K[1, 1]])};", "",
             "%-- Principal point:", f"cc = {col(K[:2, 2])};", "",
             "%-- Skew coefficient:", f"alpha_c = {K[0, 1] / K[0, 0]:.17g};", "",
             "%-- Distortion coefficients:", f"kc = {col(kc)};", "",
             "%-- Focal length uncertainty:", "fc_error = [ 0.35 ; 0.37 ];", ""]
    if size is not None:
        lines += ["%-- Image size:", f"nx = {int(size[0])};", f"ny = {int(size[1])};", ""]
    if write_units:
        lines += [f"units = '{unit}';  % unit of Tc_ext", ""]
    rows = " ;\n           ".join(" ".join(f"{x:.17g}" for x in r) for r in R)
    lines += ["%-- Extrinsic parameters (Comp. Extrinsic):",
              f"Tc_ext = {col(t * scale)};",
              f"Rc_ext = [ {rows} ];", ""]
    path = Path(path)
    path.write_text("\n".join(lines))
    return path
