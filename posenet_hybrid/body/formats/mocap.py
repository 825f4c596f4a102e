"""Read any motion-capture file of the shared mocap layout by its extension and location.

One entry for every caller (synthetic benchmark, MoCap database, posebit images,
scripts): :func:`read_motion` picks the reader, the CMU length unit and the skeleton
file next to the motion. :func:`~posenet_hybrid.body.retarget.to_thesis31` then maps
the result onto thesis31.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ...errors import FormatError
from ..kinematics import KinematicChain
from ..motion import Motion
from .asf_amc import read_asf_amc
from .bvh import read_bvh
from .cmu_expmap import read_cmu_expmap
from .deepmimic import read_deepmimic

CMU_SCALE = 0.056444
"""Metres per CMU length unit (1/0.45 inch) for BVH, ASF/AMC and expmap files."""

__all__ = ["CMU_SCALE", "motion_source", "read_motion", "trim_leading_glitches"]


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

    * ``*.bvh``: :func:`~posenet_hybrid.body.formats.read_bvh` with the CMU scale;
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
        m = read_bvh(p, CMU_SCALE)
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
