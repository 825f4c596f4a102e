"""Rotation and rigid-motion geometry (thesis §2.1, §3.1).

Submodules: :mod:`so3`, :mod:`quaternion` (w, x, y, z), :mod:`se3`,
:mod:`distances`, :mod:`camera`.
"""
