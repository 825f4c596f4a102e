"""Reader and writer of Biovision Hierarchy (BVH) motion files.

A BVH file has a ``HIERARCHY`` section (a tree of ``ROOT``/``JOINT`` blocks
with an ``OFFSET`` from the parent and a list of ``CHANNELS``; ``End Site``
blocks mark the tips of chains) and a ``MOTION`` section (``Frames:``,
``Frame Time:`` and one line of channel values per frame; angles in degrees).

Convention. In the rest pose every joint frame is aligned with the world, so
a joint's local transform ``T(offset) · C_1 · C_2 ⋯ C_k`` (one factor per
channel, in listed order: a rotation about the local x/y/z axis or a
translation along it) is, for rotation channels, exactly a product of
exponentials of revolute twists about the world axes through the joint's
rest position (Eq. 2.50, 2.53). The reader therefore turns each rotation
channel of a non-root joint into one revolute :class:`Dof` named
``<joint>_<channel>`` (e.g. ``LeftUpLeg_Zrotation``), in channel order, and
the root's channels into the root twist (Eq. 2.20–2.23) via
:func:`~posenet_hybrid.body.kinematics.root_twist`. ``End Site`` blocks
become 0-DoF joints named ``<parent>_end``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import torch

from ...errors import FormatError
from ...geometry import se3, so3
from ..kinematics import root_twist
from ..motion import Motion
from ..skeleton import Skeleton
from ._common import axis_rotations, ball_dofs, read_text_lines, require_finite

__all__ = ["read_bvh", "write_bvh", "CHANNEL_NAMES"]

#: Canonical channel names and (kind, axis index).
CHANNEL_NAMES = {
    "Xposition": ("position", 0), "Yposition": ("position", 1), "Zposition": ("position", 2),
    "Xrotation": ("rotation", 0), "Yrotation": ("rotation", 1), "Zrotation": ("rotation", 2),
}
_CANONICAL = {k.lower(): k for k in CHANNEL_NAMES}
_AXES = np.eye(3)
_FRAMES_RE = re.compile(r"^\s*Frames\s*:\s*(.*?)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*Frame\s+Time\s*:\s*(.*?)\s*$", re.IGNORECASE)


class _Joint:
    __slots__ = ("name", "parent", "offset", "channels", "line", "is_end")

    def __init__(self, name: str, parent: int, line: int, is_end: bool = False):
        self.name, self.parent, self.line, self.is_end = name, parent, line, is_end
        self.offset: np.ndarray | None = None
        self.channels: list[str] = []


def _parse_float(path: Path, tok: str, line: int, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise FormatError(path, f"{what}: expected a number, got {tok!r}", line) from None
    if not math.isfinite(v):
        raise FormatError(path, f"{what}: non-finite value {tok!r}", line)
    return v


def _parse_hierarchy(path: Path, lines: list[str], end: int) -> list[_Joint]:
    """Joints (file order) of the ``HIERARCHY`` section ``lines[:end]``."""
    toks: list[tuple[str, int]] = []
    for n, ln in enumerate(lines[:end], start=1):
        # braces may touch other tokens ("JOINT Hip{"); split them off
        toks.extend((t, n) for t in ln.replace("{", " { ").replace("}", " } ").split())
    motion_line = end + 1
    if not toks or toks[0][0].upper() != "HIERARCHY":
        raise FormatError(path, "missing HIERARCHY keyword at the start of the file",
                          toks[0][1] if toks else 1)
    joints: list[_Joint] = []
    stack: list[int] = []
    i, n_tok = 1, len(toks)

    def take(what: str) -> tuple[str, int]:
        nonlocal i
        if i >= n_tok:
            raise FormatError(path, f"unexpected end of HIERARCHY: expected {what}", motion_line)
        t = toks[i]
        i += 1
        return t

    def expect(word: str) -> None:
        t, ln = take(repr(word))
        if t.lower() != word.lower():
            raise FormatError(path, f"expected {word!r}, got {t!r}", ln)

    def offset(j: _Joint) -> None:
        vals = []
        for k in range(3):
            t, ln = take(f"OFFSET value {k + 1} of 3")
            vals.append(_parse_float(path, t, ln, f"OFFSET of {j.name!r}"))
        if j.offset is not None:
            raise FormatError(path, f"joint {j.name!r} has two OFFSET lines", ln)
        j.offset = np.array(vals)

    closed_root = False
    while i < n_tok:  # every iteration consumes at least one token
        t, ln = take("a keyword")
        key = t.upper()
        if closed_root:
            if key == "ROOT":
                raise FormatError(path, "unsupported: more than one ROOT", ln)
            raise FormatError(path, f"unexpected {t!r} after the ROOT block closed "
                                    "(unbalanced braces?)", ln)
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not joints):
                raise FormatError(path, "the hierarchy must start with exactly one ROOT"
                                  if key == "ROOT" else "JOINT before ROOT", ln)
            if joints and not stack:
                raise FormatError(path, f"{t} outside of any block", ln)
            name_toks = []
            while i < n_tok and toks[i][1] == ln and toks[i][0] != "{":
                name_toks.append(toks[i][0])
                i += 1
            if not name_toks:
                raise FormatError(path, f"{t} without a name", ln)
            name = " ".join(name_toks)
            expect("{")
            joints.append(_Joint(name, stack[-1] if stack else -1, ln))
            stack.append(len(joints) - 1)
        elif key == "END":
            expect("Site")
            if not stack:
                raise FormatError(path, "End Site outside of any block", ln)
            expect("{")
            parent = joints[stack[-1]]
            if parent.is_end:
                raise FormatError(path, "End Site inside an End Site", ln)
            joints.append(_Joint(parent.name + "_end", stack[-1], ln, is_end=True))
            stack.append(len(joints) - 1)
        elif key == "OFFSET":
            if not stack:
                raise FormatError(path, "OFFSET outside of any block", ln)
            offset(joints[stack[-1]])
        elif key == "CHANNELS":
            if not stack:
                raise FormatError(path, "CHANNELS outside of any block", ln)
            j = joints[stack[-1]]
            if j.is_end:
                raise FormatError(path, "CHANNELS inside an End Site", ln)
            cnt_tok, cln = take("the number of channels")
            try:
                cnt = int(cnt_tok)
            except ValueError:
                raise FormatError(path, f"CHANNELS of {j.name!r}: expected a count, "
                                        f"got {cnt_tok!r}", cln) from None
            if not 0 <= cnt <= 64:
                raise FormatError(path, f"CHANNELS of {j.name!r}: bad count {cnt}", cln)
            if j.channels:
                raise FormatError(path, f"joint {j.name!r} has two CHANNELS lines", cln)
            for _ in range(cnt):
                c, cl = take(f"{cnt} channel names")
                canon = _CANONICAL.get(c.lower())
                if canon is None:
                    raise FormatError(path, f"unknown channel {c!r} of joint {j.name!r} "
                                            f"(known: {', '.join(CHANNEL_NAMES)})", cl)
                if canon in j.channels:
                    raise FormatError(path, f"channel {canon} repeated in joint {j.name!r}", cl)
                j.channels.append(canon)
        elif t == "}":
            if not stack:
                raise FormatError(path, "unbalanced braces: '}' without '{'", ln)
            j = joints[stack.pop()]
            if j.offset is None:
                raise FormatError(path, f"joint {j.name!r} has no OFFSET", ln)
            closed_root = not stack
        elif t == "{":
            raise FormatError(path, "unexpected '{' (missing JOINT or End Site keyword?)", ln)
        else:
            raise FormatError(path, f"unexpected token {t!r} in HIERARCHY", ln)
    if not joints:
        raise FormatError(path, "no ROOT in HIERARCHY", motion_line)
    if stack:
        raise FormatError(path, f"unbalanced braces: block of {joints[stack[-1]].name!r} "
                                "is not closed before MOTION", motion_line)
    names = [j.name for j in joints]
    seen: dict[str, int] = {}
    for j in joints:  # several End Sites of one joint: <parent>_end, <parent>_end2, ...
        if j.is_end and j.name in seen:
            k = 2
            while f"{j.name}{k}" in names:
                k += 1
            j.name = f"{j.name}{k}"
            names = [x.name for x in joints]
        if j.name in seen:
            raise FormatError(path, f"duplicate joint name {j.name!r}", j.line)
        seen[j.name] = 1
    return joints


def _parse_motion(path: Path, lines: list[str], start: int, n_channels: int):
    """``(T, n_channels)`` channel values, fps and the frames' line numbers (after ``MOTION``)."""
    k = start
    header: dict[str, tuple[str, int]] = {}
    for key, rx in (("frames", _FRAMES_RE), ("time", _FRAME_TIME_RE)):
        while k < len(lines) and not lines[k].strip():
            k += 1
        if k >= len(lines):
            what = "Frames:" if key == "frames" else "Frame Time:"
            raise FormatError(path, f"missing '{what}' line after MOTION", k)
        m = rx.match(lines[k])
        if m is None:
            what = "Frames: <count>" if key == "frames" else "Frame Time: <seconds>"
            raise FormatError(path, f"expected '{what}', got {lines[k].strip()[:40]!r}", k + 1)
        header[key] = (m.group(1), k + 1)
        k += 1
    tok, ln = header["frames"]
    try:
        n_frames = int(tok)
    except ValueError:
        raise FormatError(path, f"Frames: expected an integer, got {tok!r}", ln) from None
    if n_frames < 0:
        raise FormatError(path, f"Frames: negative count {n_frames}", ln)
    tok, ln = header["time"]
    dt = _parse_float(path, tok, ln, "Frame Time")
    if not (dt > 0 and math.isfinite(1.0 / dt)):
        raise FormatError(path, f"Frame Time must be positive seconds with a finite rate, "
                                f"got {tok!r}", ln)
    rows, line_no = [], []
    for n in range(k, len(lines)):
        r = lines[n].split()
        if r:
            rows.append(r)
            line_no.append(n + 1)
    if len(rows) != n_frames:
        raise FormatError(path, f"frame count mismatch: header says {n_frames} frames, the file "
                                f"has {len(rows)} frame lines", header["frames"][1])
    if n_channels == 0:
        return np.zeros((n_frames, 0)), 1.0 / dt, line_no
    lengths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(lengths != n_channels)
    if bad.size:
        b = int(bad[0])
        raise FormatError(path, f"frame {b + 1} has {lengths[b]} values, expected {n_channels} "
                                "(one per channel)", line_no[b])
    try:
        data = np.array([t for r in rows for t in r], dtype=np.float64)
    except ValueError:
        data = None
    if data is None or not np.isfinite(data).all():
        for r, n in zip(rows, line_no, strict=True):
            for t in r:
                _parse_float(path, t, n, "frame value")
        raise FormatError(path, "invalid frame values")  # pragma: no cover - found above
    return data.reshape(n_frames, n_channels), 1.0 / dt, line_no


def read_bvh(path: str | Path, scale: float = 1.0) -> Motion:
    """Read a BVH file into a :class:`Motion` (product-of-exponentials pose vector, Eq. 2.54).

    Args:
        path: the ``.bvh`` file.
        scale: multiplies offsets and root translations (``0.056444`` turns
            CMU units into metres).

    Returns:
        A :class:`Motion` named after the file stem with ``fps = 1 / Frame
        Time``. Its skeleton has the file's joints in file order (``End Site``
        → ``<parent>_end``), rest positions = accumulated offsets × ``scale``,
        one revolute DoF per rotation channel of every non-root joint (axis =
        the world x/y/z axis, DoFs applied in channel order). Poses are
        ``(T, 6 + n)`` float64: the root twist ``(v, ω)`` then joint angles in
        radians. The root joint's world transform ``T(offset) · C_1 ⋯ C_k``
        (its channels in order) gives ``R`` and ``p`` of the root twist.

    Raises:
        FormatError: malformed or truncated file, unknown channel, or
            translation channels on a non-root joint (unsupported).
    """
    path = Path(path)
    lines = read_text_lines(path)
    motion_idx = next((n for n, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    if motion_idx is None:
        if not any(ln.strip() for ln in lines):
            raise FormatError(path, "empty file (expected HIERARCHY ... MOTION ...)")
        raise FormatError(path, "missing MOTION section", len(lines))
    joints = _parse_hierarchy(path, lines, motion_idx)
    for j in joints[1:]:
        for c in j.channels:
            if CHANNEL_NAMES[c][0] == "position":
                raise FormatError(path, f"unsupported: translation channel {c} on non-root joint "
                                        f"{j.name!r} (only the root may translate)", j.line)
    n_ch = sum(len(j.channels) for j in joints)
    data, fps, frame_lines = _parse_motion(path, lines, motion_idx + 1, n_ch)
    T = data.shape[0]

    offsets = np.stack([j.offset for j in joints]) * scale
    rest = offsets.copy()
    for k, j in enumerate(joints):
        if j.parent >= 0:
            rest[k] = rest[j.parent] + offsets[k]
    require_finite(path, rest, "joint", [j.name for j in joints], [j.line for j in joints])
    dofs, cols, col = [], [], 0
    root_cols: list[tuple[str, int]] = []
    for k, j in enumerate(joints):
        if k == 0:
            root_cols = [(c, col + m) for m, c in enumerate(j.channels)]
        else:
            dofs += ball_dofs(k, j.name, [_AXES[CHANNEL_NAMES[c][1]] for c in j.channels],
                              j.channels)
            cols += list(range(col, col + len(j.channels)))
        col += len(j.channels)
    skeleton = Skeleton([j.name for j in joints], [j.parent for j in joints], rest, dofs,
                        name=path.stem)

    # Root: W = T(offset) · C_1 ⋯ C_k, composed over all frames at once.
    R = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    p = np.broadcast_to(rest[0], (T, 3)).copy()
    for c, m in root_cols:
        kind, ax = CHANNEL_NAMES[c]
        if kind == "position":
            p = p + R[:, :, ax] * (data[:, m] * scale)[:, None]
        else:
            R = R @ axis_rotations(ax, np.radians(data[:, m]))
    twist = root_twist(torch.from_numpy(R), torch.from_numpy(p), torch.from_numpy(rest[0]))
    angles = torch.from_numpy(np.radians(data[:, cols]))
    poses = torch.cat([twist, angles], dim=1)
    require_finite(path, poses, "frame", lines=frame_lines)
    return Motion(skeleton, poses, fps, path.stem)


def _channel_of_axis(path: Path, dof) -> tuple[str, float]:
    """``(channel, sign)`` of a DoF about ``±x/±y/±z``; FormatError otherwise."""
    a = np.asarray(dof.axis, dtype=np.float64)
    k = int(np.argmax(np.abs(a)))
    if np.abs(np.delete(a, k)).max() > 1e-9 or abs(abs(a[k]) - 1) > 1e-9:
        raise FormatError(path, f"cannot write DoF {dof.name!r} as a BVH channel: its axis "
                                f"{tuple(a)} is not a coordinate axis (±x, ±y, ±z)")
    return "XYZ"[k] + "rotation", float(np.sign(a[k]))


def write_bvh(motion: Motion, path: str | Path, scale: float = 1.0,
              root_order: str = "ZYX") -> None:
    """Write a motion as a BVH file (inverse of :func:`read_bvh`).

    Every non-root DoF must be a revolute DoF about a coordinate axis ``±x``,
    ``±y`` or ``±z`` of the rest frame (as in skeletons read from BVH, or
    :func:`~posenet_hybrid.body.presets.thesis31`); it becomes one rotation
    channel (negative axes: negated angle), in DoF order, so the file's
    product of channel rotations equals the product of exponentials
    (Eq. 2.50). The root gets ``Xposition Yposition Zposition`` and three
    rotation channels in ``root_order`` from ``G_root = se3.exp(x[:6])``
    (Eq. 2.19) composed with any DoFs on the root joint, decomposed by
    :func:`~posenet_hybrid.geometry.so3.euler_angles`. Joints without DoFs get
    ``CHANNELS 0``; end sites (0-DoF leaves) become ``End Site`` blocks (their
    names are not stored: :func:`read_bvh` names them ``<parent>_end``).

    Args:
        motion: the motion (poses ``(T, D)``, radians; lengths in the motion's units).
        path: output file.
        scale: file units = motion units / ``scale`` (use the ``scale`` given to
            :func:`read_bvh` to restore the original units).
        root_order: order of the root rotation channels, a permutation of ``"XYZ"``.

    Raises:
        FormatError: the skeleton has a DoF that is not about a coordinate
            axis, or a joint name that cannot be written.
    """
    path = Path(path)
    sk = motion.skeleton
    order = root_order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise FormatError(path, f"root_order must be a permutation of 'XYZ', got {root_order!r}")
    for name in sk.joint_names:
        if not name.strip() or any(ch in name for ch in "{}\r\n") or name != name.strip():
            raise FormatError(path, f"joint name {name!r} cannot be written to a BVH file")
    x = motion.poses.detach().to("cpu", torch.float64)
    T = x.shape[0]
    per_joint: list[list[int]] = [[] for _ in range(sk.n_joints)]
    for i, d in enumerate(sk.dofs):
        per_joint[d.joint].append(i)
    chan = [[_channel_of_axis(path, sk.dofs[i]) for i in p] for p in per_joint]

    # Root rotation and position: G = se3.exp(x[:6]) · Π exp(θ ŵ) about q (root DoFs).
    G = se3.exp(x[:, :6])
    R = G[:, :3, :3]
    for i in per_joint[0]:
        R = R @ so3.exp(x[:, 6 + i, None] * torch.tensor(sk.dofs[i].axis, dtype=torch.float64))
    q = sk.rest_positions.to(torch.float64)
    p = G[:, :3, :3] @ q[0] + G[:, :3, 3]  # posed root joint position
    axes = torch.eye(3, dtype=torch.float64)[["XYZ".index(c) for c in order]]
    root_deg = torch.rad2deg(so3.euler_angles(R, axes)) if T else torch.zeros(0, 3)
    out = ["HIERARCHY"]
    file_order: list[int] = []  # joints in the order their CHANNELS appear in the file
    stack: list[tuple[int, int]] = [(0, 0)]  # (joint, state): state 0 = open, 1 = close
    while stack:  # iterative depth-first traversal: terminates after 2 visits per joint
        j, state = stack.pop()
        depth = len(sk.ancestors(j)) - 1
        ind = "\t" * depth
        if state == 1:
            out.append(ind + "}")
            continue
        off = (q[j] - (q[sk.parents[j]] if j else torch.zeros(3, dtype=torch.float64))) / scale
        off_s = " ".join(f"{v:.8f}" for v in off.tolist())
        if sk.is_end_site[j]:
            out += [ind + "End Site", ind + "{", ind + f"\tOFFSET {off_s}", ind + "}"]
            continue
        out.append(ind + ("ROOT " if j == 0 else "JOINT ") + sk.joint_names[j])
        out.append(ind + "{")
        out.append(ind + f"\tOFFSET {off_s}")
        if j == 0:
            chs = ["Xposition", "Yposition", "Zposition"] + [c + "rotation" for c in order]
        else:
            chs = [c for c, _ in chan[j]]
        out.append(ind + f"\tCHANNELS {len(chs)}" + "".join(" " + c for c in chs))
        file_order.append(j)
        stack.append((j, 1))
        for c in reversed(sk.children[j]):
            stack.append((c, 0))
    cols = [(p - q[0]) / scale, root_deg]
    for j in file_order[1:]:
        for (_, sign), i in zip(chan[j], per_joint[j], strict=True):
            cols.append(torch.rad2deg(sign * x[:, 6 + i, None]))
    data = torch.cat(cols, dim=1).numpy() if T else np.zeros((0, 1))
    out += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / motion.fps:.10g}"]
    body = "\n".join(" ".join(f"{v:.8f}" for v in row) for row in data) if T else ""
    path.write_text("\n".join(out) + "\n" + body + ("\n" if T else ""), encoding="utf-8")
