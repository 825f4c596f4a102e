"""Reader of Acclaim ASF/AMC motion capture (the CMU mocap database format).

The ASF file is the skeleton: per bone a world-frame ``direction``, a
``length``, an ``axis`` (Euler angles with their order, e.g. ``0 0 20 XYZ``)
that fixes the bone's local frame ``C``, the rotational ``dof`` (``rx ry rz``
or a subset) and their ``limits``; ``:hierarchy`` gives the tree. The AMC
file holds one block per frame: the frame number, then ``<bone> <values>``
lines, values in ``dof`` order (the root's in ``:root order``).

CMU convention (the CMU viewer and its converters): with ``M_j`` the rotation
of the bone's AMC values, applied in ``dof`` order about the axes of ``C_j``
(for ``dof rx ry rz``: ``M = Rz(θz) Ry(θy) Rx(θx)``, x first) and ``C_j`` the
``axis`` angles applied in their listed order (``XYZ``:
``C = Rz(a_z) Ry(a_y) Rx(a_x)``), the world orientation of bone ``j`` is
``W_j = W_p C_p⁻¹ C_j M_j`` (``W_root = C_root M_root``) and the bone runs
from the parent's end along ``W_j C_j⁻¹ d_j l_j``. Relative to the rest pose
(``W_j = C_j``) the bone's world rotation is
``A_j = A_p · C_j M_j C_j⁻¹``, and ``C_j M_j C_j⁻¹`` is a product of
rotations about the world axes ``C_j e_k`` (the columns of ``C_j``): a product
of exponentials of revolute twists through the bone's start (Eq. 2.50, 2.53).
The reader therefore emits, for each bone, one revolute :class:`Dof` per AMC
dof about the corresponding column of ``C``, in the order of that product,
i.e. the REVERSE of the ``dof`` line (``lfemur_rz, lfemur_ry, lfemur_rx``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import torch

from ...errors import FormatError
from ..kinematics import root_twist
from ..motion import Motion
from ..skeleton import Skeleton
from ._common import axis_rotations, ball_dofs, read_text_lines, require_finite

__all__ = ["read_asf_amc", "euler_matrix"]

_ROT = {"rx": 0, "ry": 1, "rz": 2}
_ROOT_TOKENS = {"tx": ("t", 0), "ty": ("t", 1), "tz": ("t", 2),
                "rx": ("r", 0), "ry": ("r", 1), "rz": ("r", 2)}
_FPS_KEYS = {"samples-per-second", "samples_per_second", "frames-per-second", "frame-rate",
             "framerate", "fps"}
_LIMIT_RE = re.compile(r"\(\s*([^\s()]+)\s+([^\s()]+)\s*\)")


def euler_matrix(angles, order: str) -> np.ndarray:
    """Rotation of Euler angles applied in ``order`` about fixed axes (Acclaim ``axis``).

    ``order = "XYZ"`` gives ``Rz(a_z) Ry(a_y) Rx(a_x)`` (x applied first).

    Args:
        angles: ``(..., 3)`` angles in radians, indexed by axis (x, y, z), not by order.
        order: a permutation of ``"XYZ"``.

    Returns:
        ``(..., 3, 3)`` float64 rotation matrices (column vectors).
    """
    a = np.asarray(angles, dtype=np.float64)
    R = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3)).copy()
    for ch in order.upper():
        k = "XYZ".index(ch)
        R = axis_rotations(k, a[..., k]) @ R
    return R


def _strip(line: str) -> str:
    k = line.find("#")
    return (line if k < 0 else line[:k]).strip()


def _num(path: Path, tok: str, line: int, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise FormatError(path, f"{what}: expected a number, got {tok!r}", line) from None
    if math.isnan(v):
        raise FormatError(path, f"{what}: NaN", line)
    return v


def _nums(path: Path, toks: list[str], n: int, line: int, what: str) -> list[float]:
    if len(toks) != n:
        raise FormatError(path, f"{what}: expected {n} numbers, got {len(toks)}", line)
    vals = [_num(path, t, line, what) for t in toks]
    if not all(math.isfinite(v) for v in vals):
        raise FormatError(path, f"{what}: non-finite value", line)
    return vals


class _Bone:
    __slots__ = ("name", "line", "direction", "length", "axis", "axis_order", "dofs", "limits")

    def __init__(self, line: int):
        self.line = line
        self.name: str | None = None
        self.direction: list[float] | None = None
        self.length: float | None = None
        self.axis: list[float] = [0.0, 0.0, 0.0]
        self.axis_order = "XYZ"
        self.dofs: list[str] = []
        self.limits: list[tuple[float, float]] | None = None


def _order(path: Path, tok: str, line: int) -> str:
    o = tok.upper()
    if sorted(o) != ["X", "Y", "Z"]:
        raise FormatError(path, f"axis order must be a permutation of XYZ, got {tok!r}", line)
    return o


def _parse_asf(path: Path):
    """Root settings, bones (file order) and ``{child: parent}`` of an ASF file."""
    lines = read_text_lines(path)
    section = None
    angle_unit = "deg"
    root: dict = {"order": [], "axis": "XYZ", "position": [0.0, 0.0, 0.0],
                  "orientation": [0.0, 0.0, 0.0]}
    bones: list[_Bone] = []
    parent: dict[str, str] = {}
    seen = set()
    cur: _Bone | None = None
    last_key = None
    limit_text: list[tuple[str, int]] = []
    in_hier = False
    hier_done = False

    def finish_limits():
        nonlocal limit_text
        if cur is not None and limit_text:
            text = " ".join(t for t, _ in limit_text)
            ln = limit_text[0][1]
            pairs = _LIMIT_RE.findall(text)
            rest = _LIMIT_RE.sub(" ", text).strip()
            if rest:
                raise FormatError(path, f"limits of bone {cur.name!r}: cannot read {rest!r}", ln)
            cur.limits = []
            for lo_t, hi_t in pairs:
                lo, hi = _num(path, lo_t, ln, "limits"), _num(path, hi_t, ln, "limits")
                if lo > hi:
                    raise FormatError(path, f"limits of bone {cur.name!r}: lower {lo} above "
                                            f"upper {hi}", ln)
                cur.limits.append((lo, hi))
        limit_text = []

    for n, raw in enumerate(lines, start=1):
        s = _strip(raw)
        if not s:
            continue
        toks = s.split()
        if s.startswith(":"):
            if cur is not None:
                raise FormatError(path, f"bone block opened at line {cur.line} is not closed "
                                        "with 'end'", n)
            if in_hier:
                raise FormatError(path, ":hierarchy block is not closed with 'end'", n)
            section = toks[0][1:].lower()
            if section in ("root", "bonedata", "hierarchy") and section in seen:
                raise FormatError(path, f"section :{section} appears twice", n)
            seen.add(section)
            continue
        key = toks[0].lower()
        if section == "units":
            if key == "angle" and len(toks) == 2:
                angle_unit = toks[1].lower()
                if angle_unit not in ("deg", "rad"):
                    raise FormatError(path, f"unknown angle unit {toks[1]!r} (deg or rad)", n)
        elif section == "root":
            if key == "order":
                for t in toks[1:]:
                    if t.lower() not in _ROOT_TOKENS:
                        raise FormatError(path, f"unknown root order token {t!r}", n)
                root["order"] = [t.lower() for t in toks[1:]]
                if len(set(root["order"])) != len(root["order"]):
                    raise FormatError(path, "repeated token in :root order", n)
            elif key == "axis":
                if len(toks) != 2:
                    raise FormatError(path, "root axis: expected one order like XYZ", n)
                root["axis"] = _order(path, toks[1], n)
            elif key in ("position", "orientation"):
                root[key] = _nums(path, toks[1:], 3, n, f"root {key}")
            else:
                raise FormatError(path, f"unknown :root field {toks[0]!r}", n)
        elif section == "bonedata":
            if key == "begin":
                if cur is not None:
                    raise FormatError(path, "'begin' inside a bone block (missing 'end')", n)
                cur, last_key = _Bone(n), None
                continue
            if cur is None:
                raise FormatError(path, f"{toks[0]!r} outside a begin/end bone block", n)
            if s.startswith("(") and last_key == "limits":
                limit_text.append((s, n))
                continue
            finish_limits()
            last_key = key
            if key == "end":
                if cur.name is None:
                    raise FormatError(path, "bone block without a name", cur.line)
                if cur.direction is None or cur.length is None:
                    raise FormatError(path, f"bone {cur.name!r} lacks direction or length",
                                      cur.line)
                if cur.limits is not None and len(cur.limits) != len(cur.dofs):
                    raise FormatError(path, f"bone {cur.name!r}: {len(cur.limits)} limits for "
                                            f"{len(cur.dofs)} dofs", cur.line)
                if cur.name == "root" or any(b.name == cur.name for b in bones):
                    raise FormatError(path, f"duplicate bone name {cur.name!r}", cur.line)
                bones.append(cur)
                cur = None
            elif key == "name":
                if len(toks) != 2:
                    raise FormatError(path, "bone name: expected one word", n)
                cur.name = toks[1]
            elif key == "direction":
                cur.direction = _nums(path, toks[1:], 3, n, "direction")
            elif key == "length":
                cur.length = _nums(path, toks[1:], 1, n, "length")[0]
            elif key == "axis":
                if len(toks) not in (4, 5):
                    raise FormatError(path, "axis: expected 3 angles and an order", n)
                cur.axis = _nums(path, toks[1:4], 3, n, "axis")
                if len(toks) == 5:
                    cur.axis_order = _order(path, toks[4], n)
            elif key == "dof":
                for t in toks[1:]:
                    if t.lower() in ("tx", "ty", "tz", "l"):
                        raise FormatError(path, f"unsupported: translation/length dof {t!r} of "
                                                f"bone {cur.name!r}", n)
                    if t.lower() not in _ROT:
                        raise FormatError(path, f"unknown dof {t!r} (rx, ry or rz)", n)
                cur.dofs = [t.lower() for t in toks[1:]]
                if len(set(cur.dofs)) != len(cur.dofs):
                    raise FormatError(path, f"repeated dof in bone {cur.name!r}", n)
            elif key == "limits":
                limit_text = [(" ".join(toks[1:]), n)]
            elif key in ("id", "bodymass", "cofmass"):
                pass
            else:
                raise FormatError(path, f"unknown bone field {toks[0]!r}", n)
        elif section == "hierarchy":
            if key == "begin" and not in_hier and not hier_done:
                in_hier = True
            elif key == "end" and in_hier:
                in_hier, hier_done = False, True
            elif not in_hier:
                raise FormatError(path, f"{toks[0]!r} outside the :hierarchy begin/end block", n)
            else:
                names = {b.name for b in bones} | {"root"}
                for name in toks:
                    if name not in names:
                        raise FormatError(path, f"unknown bone {name!r} in :hierarchy", n)
                for child in toks[1:]:
                    if child in parent or child == "root":
                        raise FormatError(path, f"bone {child!r} has two parents", n)
                    parent[child] = toks[0]
    if cur is not None:
        raise FormatError(path, f"bone block opened at line {cur.line} is not closed "
                                "(truncated file?)", len(lines))
    if in_hier:
        raise FormatError(path, ":hierarchy block is not closed (truncated file?)", len(lines))
    for sec in ("root", "bonedata", "hierarchy"):
        if sec not in seen:
            raise FormatError(path, f"missing :{sec} section" if lines else "empty file")
    for b in bones:
        if b.name not in parent:
            raise FormatError(path, f"bone {b.name!r} is not attached in :hierarchy", b.line)
    return root, bones, parent, angle_unit


def _layout(path: Path, bones: list[_Bone], parent: dict[str, str]) -> list[int]:
    """Bone indices in ASF order if parents precede children, else depth-first order."""
    index = {b.name: i for i, b in enumerate(bones)}
    pos = {"root": -1} | index
    if all(pos[parent[b.name]] < i for i, b in enumerate(bones)):
        return list(range(len(bones)))
    children: dict[str, list[int]] = {}
    for i, b in enumerate(bones):
        children.setdefault(parent[b.name], []).append(i)
    order, stack = [], list(reversed(children.get("root", [])))
    while stack:  # each bone is pushed once (one parent each), so this terminates
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children.get(bones[i].name, [])))
    if len(order) != len(bones):
        lost = sorted({b.name for b in bones} - {bones[i].name for i in order})
        raise FormatError(path, f"bones not connected to the root in :hierarchy (a cycle?): "
                                f"{', '.join(lost[:5])}")
    return order


def read_asf_amc(asf: str | Path, amc: str | Path, scale: float = 1.0,
                 fps: float | None = None) -> Motion:
    """Read a CMU/Acclaim ASF skeleton and AMC motion into a :class:`Motion`.

    Joints: ``root`` (at the ASF root ``position``), then one joint per bone
    located at the bone's START (its parent's end) and named after the bone,
    in ASF order (depth-first if the ASF lists a child before its parent),
    with an end site ``<bone>_end`` right after every leaf bone (the layout of
    the ``cmu38_expmap`` files). DoFs: per bone, one revolute DoF per AMC dof
    about the corresponding column of the bone frame ``C`` through the bone's
    start, in the reverse of the ``dof`` line (see the module docstring:
    ``C·M·C⁻¹`` with ``M`` the dof rotations applied in dof order, as a
    product of exponentials, Eq. 2.50), named ``<bone>_<dof>``, with the ASF
    ``limits`` in radians. The root twist (Eq. 2.20–2.23, via ``root_twist``)
    is ``R = C_root M_root C_root⁻¹`` and ``p`` = the AMC root translation.

    Args:
        asf: the ``.asf`` skeleton file.
        amc: the ``.amc`` motion file.
        scale: multiplies bone lengths and root translations (``0.056444``
            turns CMU units into metres).
        fps: frame rate; default: a ``:samples-per-second`` header of the AMC
            file, else 120 (CMU).

    Returns:
        A :class:`Motion` named after the AMC stem; poses ``(T, 6 + n)``
        float64 (root twist ``(v, ω)``, then joint angles in radians).

    Raises:
        FormatError: malformed/truncated ASF or AMC (names the file and line),
            unknown bone or wrong value count in the AMC, non-consecutive
            frame numbers, translation dofs on bones (unsupported).
    """
    asf, amc = Path(asf), Path(amc)
    root, bones, parent, angle_unit = _parse_asf(asf)
    conv = math.radians if angle_unit == "deg" else float

    order = _layout(asf, bones, parent)
    names = ["root"]
    parents = [-1]
    rest = [np.asarray(root["position"]) * scale]
    ends = {"root": rest[0]}
    joint_of = {"root": 0}
    has_child = set(parent.values())
    dofs = []
    dof_src: list[tuple[str, int]] = []  # (bone, index in its AMC values) per DoF
    for i in order:
        b = bones[i]
        j = len(names)
        start = ends[parent[b.name]]
        names.append(b.name)
        parents.append(joint_of[parent[b.name]])
        rest.append(start)
        joint_of[b.name] = j
        ends[b.name] = start + np.asarray(b.direction) * b.length * scale
        C = euler_matrix([conv(a) for a in b.axis], b.axis_order)
        rev = list(range(len(b.dofs)))[::-1]
        lim = None
        if b.limits is not None:
            lim = [(conv(b.limits[k][0]), conv(b.limits[k][1])) for k in rev]
        dofs += ball_dofs(j, b.name, [C[:, _ROT[b.dofs[k]]] for k in rev],
                          [b.dofs[k] for k in rev], lim)
        dof_src += [(b.name, k) for k in rev]
        if b.name not in has_child:
            names.append(b.name + "_end")
            parents.append(j)
            rest.append(ends[b.name])
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise FormatError(asf, f"duplicate joint name {dup!r} (a bone named like an end site)")
    bone_line = {b.name: b.line for b in bones}
    require_finite(asf, np.stack(rest), "joint", names,
                   [bone_line.get(n, bone_line.get(n.removesuffix("_end"))) for n in names])
    skeleton = Skeleton(names, parents, np.stack(rest), dofs, name=asf.stem)

    counts = {b.name: len(b.dofs) for b in bones}
    counts["root"] = len(root["order"])
    values, T, amc_fps, amc_angle = _parse_amc(amc, counts)
    aconv = np.radians if (amc_angle or angle_unit) == "deg" else np.asarray

    # Root: p = translation, R = C_root · M_root · C_root⁻¹ with M_root in :root order.
    q = rest[0]
    p = np.broadcast_to(q, (T, 3)).copy()
    M = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    rv = values.get("root", np.zeros((T, 0)))
    for k, tok in enumerate(root["order"]):
        kind, ax = _ROOT_TOKENS[tok]
        if kind == "t":
            p[:, ax] = rv[:, k] * scale
        else:
            M = axis_rotations(ax, aconv(rv[:, k])) @ M
    C = euler_matrix([conv(a) for a in root["orientation"]], root["axis"])
    R = C @ M @ C.T
    twist = root_twist(torch.from_numpy(R), torch.from_numpy(p), torch.from_numpy(q))
    angles = np.zeros((T, len(dofs)))
    for i, (bone, k) in enumerate(dof_src):
        angles[:, i] = aconv(values[bone][:, k])
    poses = torch.cat([twist, torch.from_numpy(angles)], dim=1)
    require_finite(amc, poses, "frame (0-based)")
    rate = fps if fps is not None else (amc_fps if amc_fps is not None else 120.0)
    return Motion(skeleton, poses, rate, amc.stem)


def _parse_amc(path: Path, counts: dict[str, int]):
    """Per bone ``(T, n_values)`` arrays, ``T``, header fps (or None), angle unit (or None)."""
    lines = read_text_lines(path)
    fps, angle = None, None
    with_values = [b for b, c in counts.items() if c > 0]
    rows: dict[str, list[list[str]]] = {b: [] for b in with_values}
    row_lines: dict[str, list[int]] = {b: [] for b in with_values}
    frame_no: int | None = None
    frame_line = 0
    n_frames = 0
    got: set[str] = set()

    def close_frame(line: int) -> None:
        missing = [b for b in with_values if b not in got]
        if missing:
            raise FormatError(path, f"frame {frame_no} (line {frame_line}) lacks bone(s) "
                                    f"{', '.join(missing[:5])}", line)

    for n, raw in enumerate(lines, start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith(":"):
            if frame_no is not None:
                raise FormatError(path, f"header line {s[:30]!r} after the first frame", n)
            toks = s[1:].split()
            key = toks[0].lower() if toks else ""
            if key == "degrees":
                angle = "deg"
            elif key == "radians":
                angle = "rad"
            elif key in _FPS_KEYS:
                v = _nums(path, toks[1:2], 1, n, key) if len(toks) > 1 else [0.0]
                if not v[0] > 0:
                    raise FormatError(path, f"{key}: expected a positive frame rate", n)
                fps = v[0]
            continue
        toks = s.split()
        if len(toks) == 1 and toks[0].isdigit():
            k = int(toks[0])
            if frame_no is not None:
                close_frame(n)
                if k != frame_no + 1:
                    raise FormatError(path, f"frame number {k} follows {frame_no} (frames must "
                                            "be consecutive)", n)
            frame_no, frame_line = k, n
            n_frames += 1
            got = set()
            continue
        if frame_no is None:
            raise FormatError(path, f"expected a frame number, got {s[:30]!r}", n)
        name = toks[0]
        if name not in counts:
            raise FormatError(path, f"unknown bone {name!r} (not in the ASF skeleton)", n)
        if name in got:
            raise FormatError(path, f"bone {name!r} given twice in frame {frame_no}", n)
        if len(toks) - 1 != counts[name]:
            raise FormatError(path, f"bone {name!r} has {len(toks) - 1} values, expected "
                                    f"{counts[name]}", n)
        got.add(name)
        if counts[name]:
            rows[name].append(toks[1:])
            row_lines[name].append(n)
    if frame_no is None:
        raise FormatError(path, "no frames in the AMC file" if lines else "empty file",
                          len(lines) or None)
    close_frame(len(lines))
    out = {}
    for b, r in rows.items():  # vectorised conversion; locate the bad token only on failure
        try:
            a = np.array(r, dtype=np.float64).reshape(n_frames, counts[b])
        except ValueError:
            a = None
        if a is None or not np.isfinite(a).all():
            for toks, n in zip(r, row_lines[b], strict=True):
                _nums(path, toks, counts[b], n, f"bone {b!r}")
        out[b] = a
    return out, n_frames, fps, angle
