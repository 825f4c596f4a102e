"""Readers and writers of real motion-capture formats.

Each reader returns a :class:`posenet_hybrid.body.motion.Motion` whose
skeleton mirrors the file (joints in file order, end sites as 0-DoF joints
named ``<parent>_end``) and whose poses are in this package's pose vector
(root twist, then revolute joint angles). Malformed files raise
:class:`posenet_hybrid.errors.FormatError` naming the file and line.
:func:`read_motion` picks the reader (and the CMU unit :data:`CMU_SCALE`) by a file's
extension and location; a BVH this package wrote reads back as the thesis31 motion it was
(:func:`thesis31_from_bvh`).
"""

from .asf_amc import read_asf_amc
from .bvh import read_bvh, write_bvh
from .cmu_expmap import read_cmu_expmap
from .deepmimic import read_deepmimic
from .mocap import (
    CMU_SCALE,
    is_thesis31_bvh,
    motion_source,
    read_motion,
    thesis31_from_bvh,
    trim_leading_glitches,
)

__all__ = ["CMU_SCALE", "is_thesis31_bvh", "motion_source", "read_motion", "thesis31_from_bvh",
           "trim_leading_glitches", "read_bvh",
           "write_bvh", "read_asf_amc", "read_cmu_expmap", "read_deepmimic"]
