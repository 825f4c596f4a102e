"""Kinematic skeleton: joints, parents, twists, limits and named bones (thesis §2.1.8–2.1.9, §2.7.1).

World frame of the presets: x forward, y to the body's left, z up, metres.
(File readers keep their file's own axes; :func:`posenet_hybrid.body.retarget`
maps onto the presets.)

The pose vector is ``x = (θξ_root, θ_1, …, θ_n)`` of size ``D = 6 + n``
(Eq. 2.54): the root twist coordinates ``(v, ω)`` then one angle per
revolute DoF. The root motion is ``G_root = se3.exp(x[:6])`` applied in the
world frame to the rest pose; revolute DoF ``i`` has the constant twist
``ξ_i = (−ω_i × q_i, ω_i)`` (Eq. 2.53) with axis ``ω_i`` and point ``q_i`` (its
joint's rest position). Ball joints are three consecutive revolute DoFs with
orthogonal axes through one point, saddle joints two. At the zero pose every
bone frame coincides with the world frame (``G_sb(0) = I``, §2.1.8), so a
bone transform maps rest-pose world points to posed world points.

Joints vs bones: every joint that has children or DoFs drives one bone (the
rigid segment that starts at it, e.g. joint ``left_knee`` drives bone
``left_shin``); end sites (no DoF, no child, ``<parent>_end`` in BVH files)
are joints without a bone and move with their parent's bone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import ShapeError
from ..geometry import se3


@dataclass(frozen=True)
class Dof:
    """One revolute degree of freedom.

    Attributes:
        name: unique DoF name, e.g. ``"left_hip_flexion"``.
        joint: index of the joint whose rest position the axis passes through.
        axis: unit axis in the rest-pose world frame.
        lower, upper: joint limits in radians (``±inf`` for none).
    """

    name: str
    joint: int
    axis: tuple[float, float, float]
    lower: float = -math.inf
    upper: float = math.inf


class Skeleton:
    """A tree of joints with revolute DoFs; the root carries a free 6-DoF twist.

    Args:
        joint_names: ``J`` unique names.
        parents: ``J`` parent indices, ``-1`` for the root (joint 0 only);
            every parent comes before its children.
        rest_positions: ``(J, 3)`` joint positions at the zero pose, world
            frame, metres.
        dofs: revolute DoFs in pose-vector order. The DoFs of one joint must be
            consecutive; their exponentials are applied in that order
            (``exp(θ1 ξ̂1) exp(θ2 ξ̂2) …``).
        bone_names: optional ``J`` names of the bone each joint drives
            (defaults to the joint names); ignored for end sites.
        name: a label.

    Attributes (besides the arguments): ``children``, ``is_end_site``, ``bone_joints`` (the
    joint of each bone), ``bone_names``, ``joint_bone`` (the bone each joint moves with) and
    ``rigid_anchors``: per joint, the nearest joint at or above it that moves on its own (the
    root or a joint with DoFs), with which it moves rigidly.
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        parents: Sequence[int],
        rest_positions,
        dofs: Sequence[Dof],
        bone_names: Sequence[str] | None = None,
        name: str = "skeleton",
    ):
        self.name = name
        self.joint_names = tuple(joint_names)
        self.parents = tuple(int(p) for p in parents)
        J = len(self.joint_names)
        if len(set(self.joint_names)) != J:
            raise ShapeError("joint names must be unique")
        if len(self.parents) != J:
            raise ShapeError(f"parents has {len(self.parents)} entries, expected {J}")
        if J == 0 or self.parents[0] != -1:
            raise ShapeError("joint 0 must be the root with parent -1")
        for j, p in enumerate(self.parents[1:], start=1):
            if not 0 <= p < j:
                raise ShapeError(f"joint {self.joint_names[j]!r}: parent {p} must precede it")
        rest = torch.as_tensor(np.asarray(rest_positions, dtype=np.float64))
        if rest.shape != (J, 3):
            raise ShapeError(f"rest_positions must have shape ({J}, 3), got {tuple(rest.shape)}")
        self.rest_positions = rest
        self.dofs = tuple(dofs)
        if len({d.name for d in self.dofs}) != len(self.dofs):
            raise ShapeError("DoF names must be unique")
        seen: list[int] = []
        for d in self.dofs:
            if not 0 <= d.joint < J:
                raise ShapeError(f"DoF {d.name!r}: joint index {d.joint} out of range")
            if seen and d.joint != seen[-1] and d.joint in seen:
                raise ShapeError(f"DoF {d.name!r}: the DoFs of a joint must be consecutive")
            seen.append(d.joint)
            n = float(np.linalg.norm(d.axis))
            if abs(n - 1) > 1e-6:
                raise ShapeError(f"DoF {d.name!r}: axis must be a unit vector, |axis| = {n}")
            if not d.lower <= d.upper:
                raise ShapeError(f"DoF {d.name!r}: lower limit above upper limit")
        children = [[] for _ in range(J)]
        for j, p in enumerate(self.parents[1:], start=1):
            children[p].append(j)
        self.children = tuple(tuple(c) for c in children)
        has_dof = {d.joint for d in self.dofs}
        self.is_end_site = tuple(
            j != 0 and not self.children[j] and j not in has_dof for j in range(J)
        )
        # rigid_anchors[j]: the nearest joint at or above j that moves on its own (the root or a
        # joint with DoFs); j moves rigidly with it (forward kinematics, rigid sample groups)
        anchors = []
        for j in range(J):
            a = j
            while a != 0 and a not in has_dof:
                a = self.parents[a]
            anchors.append(a)
        self.rigid_anchors = tuple(anchors)
        names = tuple(bone_names) if bone_names is not None else self.joint_names
        if len(names) != J:
            raise ShapeError(f"bone_names has {len(names)} entries, expected {J}")
        self.bone_joints = tuple(j for j in range(J) if not self.is_end_site[j])
        self.bone_names = tuple(names[j] for j in self.bone_joints)
        if len(set(self.bone_names)) != len(self.bone_names):
            raise ShapeError("bone names must be unique")
        bone_of = {j: b for b, j in enumerate(self.bone_joints)}
        self.joint_bone = tuple(
            bone_of[j] if j in bone_of else bone_of[self.parents[j]] for j in range(J)
        )

    # ------------------------------------------------------------------ sizes
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_bones(self) -> int:
        return len(self.bone_names)

    @property
    def n_dofs(self) -> int:
        """Number ``n`` of revolute DoFs (pose dimension minus the 6 root twist coordinates)."""
        return len(self.dofs)

    @property
    def pose_dim(self) -> int:
        """``D = 6 + n``."""
        return 6 + self.n_dofs

    @property
    def dof_names(self) -> tuple[str, ...]:
        """Names of ``x[6:]`` in order."""
        return tuple(d.name for d in self.dofs)

    @property
    def dof_joints(self) -> tuple[int, ...]:
        return tuple(d.joint for d in self.dofs)

    # ---------------------------------------------------------------- lookup
    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"no joint {name!r} in skeleton {self.name!r}") from None

    def bone_index(self, name: str) -> int:
        try:
            return self.bone_names.index(name)
        except ValueError:
            raise KeyError(
                f"no bone {name!r} in skeleton {self.name!r}; bones: {', '.join(self.bone_names)}"
            ) from None

    def dof_index(self, name: str) -> int:
        """Index of a DoF in ``x[6:]`` (add 6 for the pose vector)."""
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise KeyError(f"no DoF {name!r} in skeleton {self.name!r}") from None

    def ancestors(self, j: int) -> list[int]:
        """Joints from the root down to ``j`` (inclusive)."""
        path = []
        while j != -1:
            path.append(j)
            j = self.parents[j]
        return path[::-1]

    def depth(self) -> list[int]:
        d = [0] * self.n_joints
        for j in range(1, self.n_joints):
            d[j] = d[self.parents[j]] + 1
        return d

    # ------------------------------------------------------------- geometry
    def axes(self, dtype=torch.float64) -> torch.Tensor:
        """``(n, 3)`` DoF axes in the rest frame."""
        return torch.tensor([d.axis for d in self.dofs], dtype=dtype).reshape(-1, 3)

    def twists(self, dtype=torch.float64) -> torch.Tensor:
        """``(n, 6)`` constant revolute twists ``(−ω × q, ω)`` (Eq. 2.53)."""
        q = self.rest_positions[list(self.dof_joints)].to(dtype)
        return se3.revolute_twist(self.axes(dtype), q)

    def limits(self, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
        """``(D,)`` lower and upper limits of the pose vector (root twist unbounded)."""
        inf = torch.full((6,), math.inf, dtype=dtype)
        lo = torch.tensor([d.lower for d in self.dofs], dtype=dtype)
        hi = torch.tensor([d.upper for d in self.dofs], dtype=dtype)
        return torch.cat([-inf, lo]), torch.cat([inf, hi])

    def clamp_to_limits(self, x: torch.Tensor) -> torch.Tensor:
        """Project ``(..., D)`` poses onto the joint limits (§2.7.1)."""
        # the limit vectors per dtype and device, kept while ``dofs`` is the same tuple (the
        # trackers clamp every LM step; building them took ~50 µs a call)
        cache = self.__dict__.setdefault("_clamp_limits", {})
        key = (x.dtype, x.device)
        hit = cache.get(key)
        if hit is None or hit[0] is not self.dofs:
            lo, hi = self.limits(x.dtype)
            hit = cache[key] = (self.dofs, lo.to(x.device), hi.to(x.device))
        return torch.maximum(torch.minimum(x, hit[2]), hit[1])

    def bone_lengths(self) -> torch.Tensor:
        """``(J,)`` distance of each joint to its parent in the rest pose (0 for the root)."""
        p = torch.tensor([max(i, 0) for i in self.parents])
        return (self.rest_positions - self.rest_positions[p]).norm(dim=-1)

    def zero_pose(self, *batch: int, dtype=torch.float32, device=None) -> torch.Tensor:
        """``(*batch, D)`` zeros: the rest pose."""
        return torch.zeros(*batch, self.pose_dim, dtype=dtype, device=device)

    def with_rest_positions(self, rest_positions, name: str | None = None) -> Skeleton:
        """Same tree and DoFs with other joint locations (another subject's bone lengths)."""
        return Skeleton(self.joint_names, self.parents, rest_positions, self.dofs,
                        bone_names=[self.bone_name_of_joint(j) for j in range(self.n_joints)],
                        name=name or self.name)

    def bone_name_of_joint(self, j: int) -> str:
        """Name of the bone joint ``j`` drives, or of the end site itself (the URDF link names)."""
        if self.is_end_site[j]:
            return self.joint_names[j]
        return self.bone_names[self.joint_bone[j]]

    def __repr__(self) -> str:
        return (f"Skeleton({self.name!r}, joints={self.n_joints}, bones={self.n_bones}, "
                f"dofs=6+{self.n_dofs})")

    def to_urdf(self) -> str:
        """URDF text of this skeleton (see :func:`posenet_hybrid.body.urdf.to_urdf`)."""
        from .urdf import to_urdf

        return to_urdf(self)
