"""URDF export of a :class:`~posenet_hybrid.body.skeleton.Skeleton` (for checks against pytorch_kinematics).

Layout: the root bone is the URDF base link (root twist zero). Every link
frame sits at its joint's rest position with world-aligned axes. A joint with
k revolute DoFs becomes k URDF joints named after :attr:`Skeleton.dof_names`,
chained through k − 1 massless links ``<dof>__link``; the last one carries the
bone's link, named after the bone. Bones without DoFs and end sites hang on
fixed joints ``<name>__fixed``. A posed bone transform ``G_b`` (this package)
and the URDF link frame ``T_b`` (relative to the base link) are related by
``T_b = T(q_0)⁻¹ · G_b · T(q_b)``, with ``q_b`` the bone's rest joint position
and ``q_0`` the root's.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING
from xml.sax.saxutils import quoteattr

if TYPE_CHECKING:  # annotations only: skeleton.py imports this module (Skeleton.to_urdf)
    from .skeleton import Skeleton


def _vec(v) -> str:
    return " ".join(f"{float(c):.17g}" for c in v)


def link_names(skeleton: Skeleton) -> list[str]:
    """URDF link name of every joint (bone name, or end-site name)."""
    return [skeleton.bone_name_of_joint(j) for j in range(skeleton.n_joints)]


def to_urdf(skeleton: Skeleton) -> str:
    """URDF XML text of ``skeleton`` (metres, radians).

    Revolute DoFs with finite limits become ``revolute`` joints with those
    limits, unbounded ones ``continuous`` joints.

    Raises:
        ShapeError: a DoF sits on the root joint (the base link is the root bone, so such a DoF
            has no URDF joint to become; thesis31 moves its root by the root twist only).
    """
    from ..errors import ShapeError

    root_dofs = [d.name for d in skeleton.dofs if d.joint == 0]
    if root_dofs:
        raise ShapeError(f"cannot export DoF(s) {root_dofs} of the root joint to URDF: the base link is "
                         f"the root bone (move the root by the root twist, or add a joint above it)")
    names = link_names(skeleton)
    rest = skeleton.rest_positions.tolist()
    by_joint: dict[int, list] = {}
    for d in skeleton.dofs:
        by_joint.setdefault(d.joint, []).append(d)
    lines = ['<?xml version="1.0"?>', f"<robot name={quoteattr(skeleton.name)}>"]
    links = []
    joints = []
    for j in range(skeleton.n_joints):
        links.append(names[j])
        p = skeleton.parents[j]
        if p < 0:
            continue
        offset = [a - b for a, b in zip(rest[j], rest[p], strict=True)]
        parent_link = names[p]
        dofs = by_joint.get(j, [])
        if not dofs:
            joints.append((f"{names[j]}__fixed", "fixed", parent_link, names[j], offset, None))
            continue
        for k, d in enumerate(dofs):
            child = names[j] if k == len(dofs) - 1 else f"{d.name}__link"
            if child != names[j]:
                links.append(child)
            joints.append((d.name, None, parent_link, child, offset if k == 0 else (0, 0, 0), d))
            parent_link = child
    for link in links:
        lines.append(f"  <link name={quoteattr(link)}/>")
    for name, kind, parent, child, offset, d in joints:
        if d is not None:
            finite = math.isfinite(d.lower) and math.isfinite(d.upper)
            kind = "revolute" if finite else "continuous"
        lines.append(f"  <joint name={quoteattr(name)} type={quoteattr(kind)}>")
        lines.append(f"    <parent link={quoteattr(parent)}/>")
        lines.append(f"    <child link={quoteattr(child)}/>")
        lines.append(f'    <origin xyz="{_vec(offset)}" rpy="0 0 0"/>')
        if d is not None:
            lines.append(f'    <axis xyz="{_vec(d.axis)}"/>')
            if kind == "revolute":
                lines.append(f'    <limit lower="{d.lower:.17g}" upper="{d.upper:.17g}" '
                             'effort="1" velocity="1"/>')
        lines.append("  </joint>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
