"""Read any motion-capture file of the shared mocap layout by its extension and location.

One entry for every caller (synthetic benchmark, MoCap database, posebit images,
scripts, CLI commands): :func:`read_motion` picks the reader, the CMU length unit and
the skeleton file next to the motion. :func:`~posenet_hybrid.body.retarget.to_thesis31`
then maps the result onto thesis31. A BVH file this package wrote
(:func:`~posenet_hybrid.body.formats.write_bvh` of a thesis31 motion: the demo's, ``track``'s
``motion.bvh``, ``estimate``'s ``pose.bvh``) is read back as the thesis31 motion it was
(:func:`thesis31_from_bvh`), not retargeted.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ...errors import FormatError
from ..kinematics import KinematicChain
from ..motion import Motion
from ..skeleton import Skeleton
from .asf_amc import read_asf_amc
from .bvh import read_bvh
from .cmu_expmap import read_cmu_expmap
from .deepmimic import read_deepmimic

CMU_SCALE = 0.056444
"""Metres per CMU length unit (1/0.45 inch) for BVH, ASF/AMC and expmap files."""

__all__ = ["CMU_SCALE", "is_thesis31_bvh", "motion_source", "read_motion", "thesis31_from_bvh",
           "trim_leading_glitches"]


def _find_upwards(start: Path, name: str, levels: int = 3) -> Path | None:
    d = start
    for _ in range(levels):
        if (d / name).is_file():
            return d / name
        d = d.parent
    return None


def motion_source(path: str | Path) -> tuple[str, Path | None]:
    """``(kind, skeleton file)`` of a mocap file by its extension and location.

    ``kind`` is ``"bvh"``, ``"asf_amc"`` (skeleton: the ``.asf`` of the same stem, or the only
    ``.asf`` in the folder), ``"deepmimic"`` (``humanoid3d_*.txt``; skeleton:
    ``humanoid3d_character.json`` next to it) or ``"cmu_expmap"`` (other ``.txt``; skeleton:
    ``cmu38_skeleton.json`` in its folder or up to two folders above).

    Raises:
        FormatError: the file is missing, of an unknown kind, or lacks its skeleton file.
    """
    p = Path(path)
    if not p.is_file():
        raise FormatError(p, "no such mocap file")
    ext = p.suffix.lower()
    if ext == ".bvh":
        return "bvh", None
    if ext == ".amc":
        asf = p.with_suffix(".asf")
        if not asf.is_file():
            cands = sorted(p.parent.glob("*.asf"))
            if len(cands) != 1:
                raise FormatError(p, f"need the .asf skeleton next to it ({asf.name} or a single "
                                     f".asf in {p.parent}), found {len(cands)}")
            asf = cands[0]
        return "asf_amc", asf
    if ext == ".txt" and p.name.startswith("humanoid3d_"):
        char = p.parent / "humanoid3d_character.json"
        if not char.is_file():
            raise FormatError(p, f"DeepMimic clip without {char.name} next to it")
        return "deepmimic", char
    if ext == ".txt":
        sk = _find_upwards(p.parent, "cmu38_skeleton.json")
        if sk is None:
            raise FormatError(p, "CMU expmap file without cmu38_skeleton.json in its folder or "
                                 "the two above it")
        return "cmu_expmap", sk
    raise FormatError(p, "unknown mocap format; expected .bvh, .amc, CMU expmap .txt or "
                         "DeepMimic humanoid3d_*.txt")


def read_motion(path: str | Path, trim_glitches: bool = True) -> Motion:
    """Read a mocap file of ``../shared/data/mocap`` by its extension and location (metres).

    * ``*.bvh``: :func:`~posenet_hybrid.body.formats.read_bvh` with the CMU scale; a BVH
      whose joints are thesis31's (:func:`is_thesis31_bvh`: written by
      :func:`~posenet_hybrid.body.formats.write_bvh`, metres) is read in metres and
      returned on thesis31 with the file's proportions (:func:`thesis31_from_bvh`);
    * ``*.amc``: :func:`~posenet_hybrid.body.formats.read_asf_amc` with the ``.asf``
      of the same stem next to it (or the only ``.asf`` in its folder), CMU scale;
    * ``humanoid3d_*.txt``: :func:`~posenet_hybrid.body.formats.read_deepmimic` with
      ``humanoid3d_character.json`` next to it;
    * other ``*.txt``: CMU expmap CSV
      (:func:`~posenet_hybrid.body.formats.read_cmu_expmap`) with the
      ``cmu38_skeleton.json`` found in its folder or up to two folders above
      (``cmu38_expmap/train/<action>/file.txt``), CMU scale.

    With ``trim_glitches``, leading frames that are discontinuous with the rest are
    dropped (:func:`trim_leading_glitches`): every shared CMU expmap file starts with
    one frame 0.2–0.3 m away from the next (an artefact of that export).

    Raises:
        FormatError: missing file, unknown format, no skeleton file beside it, or a
            malformed file (from the reader).
    """
    p = Path(path)
    kind, aux = motion_source(p)
    if kind == "bvh":
        m = (thesis31_from_bvh(read_bvh(p), p) if is_thesis31_bvh(p)
             else read_bvh(p, CMU_SCALE))
    elif kind == "asf_amc":
        m = read_asf_amc(aux, p, CMU_SCALE)
    elif kind == "deepmimic":
        m = read_deepmimic(p, aux)
    else:
        m = read_cmu_expmap(p, aux, CMU_SCALE)
    return trim_leading_glitches(m) if trim_glitches else m


def trim_leading_glitches(motion: Motion, max_frames: int = 3, speed_limit: float = 8.0) -> Motion:
    """Drop up to ``max_frames`` leading frames whose mean joint speed to the next exceeds
    ``speed_limit`` m/s (no human moves all joints that fast) while the motion after them does not.
    """
    n = min(len(motion), max_frames + 2)
    if n < 3:
        return motion
    j = KinematicChain(motion.skeleton, torch.float64).joint_positions(
        motion.poses[:n].to(torch.float64))
    speed = (j[1:] - j[:-1]).norm(dim=-1).mean(-1) * motion.fps  # (n-1,) m/s
    k = 0
    while k < max_frames and k < len(speed) - 1 and speed[k] > speed_limit >= speed[k + 1]:
        k += 1
    return motion if k == 0 else motion.slice(k)


def _bvh_joint_names(path: Path) -> list[str]:
    """The ``ROOT``/``JOINT`` names of a BVH's ``HIERARCHY`` (a cheap scan, no parsing of
    the motion; malformed files are left to :func:`read_bvh`)."""
    names = []
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                tok = line.replace("{", " ").split()
                if not tok:
                    continue
                if tok[0].upper() == "MOTION":
                    break
                if tok[0].upper() in ("ROOT", "JOINT") and len(tok) > 1:
                    names.append(tok[1])
    except OSError:
        return []
    return names


def _thesis31_bvh_name(base: Skeleton, j: int) -> str:
    """Name of thesis31 joint ``j`` in a BVH written by write_bvh (end sites: ``<parent>_end``)."""
    return base.joint_names[base.parents[j]] + "_end" if base.is_end_site[j] else base.joint_names[j]


def is_thesis31_bvh(path: str | Path) -> bool:
    """Whether the BVH file ``path`` holds a thesis31 motion: its ``ROOT``/``JOINT`` names are
    those of :func:`~posenet_hybrid.body.presets.thesis31` (every joint but the end sites),
    as :func:`~posenet_hybrid.body.formats.write_bvh` writes them."""
    from ..presets import thesis31

    base = thesis31()
    want = {n for j, n in enumerate(base.joint_names) if not base.is_end_site[j]}
    return set(_bvh_joint_names(Path(path))) == want


def thesis31_from_bvh(motion: Motion, path: str | Path | None = None) -> Motion:
    """A motion read from a thesis31 BVH (:func:`is_thesis31_bvh`) back on thesis31.

    :func:`~posenet_hybrid.body.formats.read_bvh` names the DoFs after the channels
    (``left_hip_Yrotation``), orders the joints as the file does and names end sites
    ``<parent>_end``; this maps them back: the thesis31 joints and DoFs in their order,
    each angle the channel's about the same axis (negated where the thesis31 axis is the
    negative one), rest positions from the file (the subject's proportions), the root twist
    unchanged (same root rest position). Inverse of
    :func:`~posenet_hybrid.body.formats.write_bvh` up to the file's 8 decimals.

    Raises:
        FormatError: a joint lacks the channels of its thesis31 DoFs or a channel is about
            another axis (a hand-edited file).
    """
    from ..presets import thesis31

    where = path if path is not None else motion.name
    base, sk = thesis31(), motion.skeleton
    try:
        src = [sk.joint_index(_thesis31_bvh_name(base, j)) for j in range(base.n_joints)]
    except (KeyError, ValueError) as e:
        raise FormatError(where, f"not a thesis31 BVH: {e}") from None
    rest = sk.rest_positions[src].to(base.rest_positions.dtype)
    x = motion.poses.new_zeros(len(motion), base.pose_dim)
    x[:, :6] = motion.poses[:, :6]
    for j in range(base.n_joints):
        mine = [i for i, d in enumerate(base.dofs) if d.joint == j]
        theirs = [k for k, d in enumerate(sk.dofs) if d.joint == src[j]]
        if len(mine) != len(theirs):
            raise FormatError(where, f"joint {base.joint_names[j]!r} has {len(theirs)} rotation "
                                     f"channels, thesis31 has {len(mine)}")
        for i, k in zip(mine, theirs, strict=True):
            dot = sum(a * b for a, b in zip(base.dofs[i].axis, sk.dofs[k].axis, strict=True))
            if abs(abs(dot) - 1) > 1e-9:
                raise FormatError(where, f"channel {sk.dofs[k].name!r} is not about the axis of "
                                         f"thesis31 DoF {base.dofs[i].name!r}")
            x[:, 6 + i] = (1.0 if dot > 0 else -1.0) * motion.poses[:, 6 + k]
    skel = base if torch.allclose(rest, base.rest_positions, atol=1e-6) else \
        base.with_rest_positions(rest, name="thesis31_subject")
    return Motion(skel, x, motion.fps, motion.name)
