"""Per-subject body shape relative to the template ``thesis31()``: height, bone lengths, part radii.

A subject's body is the template skeleton and surface changed by

- ``height_scale`` ``s``: every rest position scaled about the origin (the ground point
  below the root: thesis31 stands on ``z = 0``);
- ``lengths[g]``: the rest segment ``parent → joint`` of every joint of group ``g`` scaled
  on top of ``s`` (groups are joint names without ``left_``/``right_``: one factor for both
  sides, e.g. ``"knee"`` is the thigh length, ``"elbow"`` the upper-arm length);
- ``radii[g]``: the primitives' radii of every bone of group ``g`` (bone names without the
  side, e.g. ``"thigh"``) scaled on top of what the lengths give (:class:`~.mesh.BodyMesh`
  scales each primitive with its reference segment, :func:`~.mesh.reference_segments`).

:class:`BodyShape` holds the numbers (``body.json``'s ``"shape"`` field, the body fit's
output) and builds the skeleton and the mesh. :class:`ShapeModel` is the same map as a
differentiable function of log-factors, for the body fit: it moves surface samples of the
template mesh as :class:`~.mesh.BodyMesh` builds its primitives (the primitive's axis by the
similarity of its reference segment, the offset from the axis also by the radius factor;
:func:`~.mesh.primitive_anchors`) and
poses them with the template's joint rotations and the shaped rest positions
(``q'_j = q'_parent + R_parent (q_j − q_parent)``, the recursion of Eq. 2.50 with the
rotations unchanged by the shape).

Units: metres; factors are dimensionless (1 = template).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from ..errors import ShapeError
from .kinematics import KinematicChain
from .mesh import BodyMesh, SurfaceSamples, primitive_anchors
from .presets import thesis31
from .skeleton import Skeleton

__all__ = ["BodyShape", "ShapeModel", "side_less", "length_groups", "radius_groups"]


def side_less(name: str) -> str:
    """``"left_knee"`` → ``"knee"``; names without a side are unchanged."""
    for side in ("left_", "right_"):
        if name.startswith(side):
            return name[len(side):]
    return name


def length_groups(skeleton: Skeleton) -> tuple[str, ...]:
    """Length groups of a skeleton: side-less names of its non-root joints, in first-seen order."""
    return tuple(dict.fromkeys(side_less(n) for n in skeleton.joint_names[1:]))


def radius_groups(skeleton: Skeleton) -> tuple[str, ...]:
    """Radius groups: side-less bone names, in first-seen order."""
    return tuple(dict.fromkeys(side_less(n) for n in skeleton.bone_names))


def _check_factors(what: str, d: dict, groups: tuple[str, ...]) -> None:
    bad = sorted(set(d) - set(groups))
    if bad:
        raise ShapeError(f"{what}: unknown group(s) {bad}; known: {', '.join(groups)}")
    for k, v in d.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise ShapeError(f"{what}[{k!r}] must be a positive number, got {v!r}")


@dataclass
class BodyShape:
    """A subject's shape as factors on the template ``thesis31()`` (see the module docstring).

    Attributes:
        height_scale: ``s``, the subject's height / 1.75 m.
        lengths: length group → factor of its segment (on top of ``s``); missing groups 1.
        radii: radius group → factor of its bones' radii; missing groups 1.
    """

    height_scale: float = 1.0
    lengths: dict[str, float] = field(default_factory=dict)
    radii: dict[str, float] = field(default_factory=dict)

    def __post_init__(self):
        t = thesis31()
        s = self.height_scale
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and 0.3 < s < 1.6):
            raise ShapeError(f"height_scale must be a number in (0.3, 1.6), got {s!r}")
        _check_factors("lengths", self.lengths, length_groups(t))
        _check_factors("radii", self.radii, radius_groups(t))

    @property
    def height(self) -> float:
        """Standing height in metres (the template is 1.75 m)."""
        return 1.75 * self.height_scale

    def rest_positions(self, template: Skeleton | None = None) -> torch.Tensor:
        """``(J, 3)`` float64 rest joint positions of the subject."""
        template = template or thesis31()
        f = torch.tensor([1.0] + [self.lengths.get(side_less(n), 1.0) for n in template.joint_names[1:]],
                         dtype=torch.float64)
        return shaped_rest(template.rest_positions.double(), template.parents,
                           torch.tensor(float(self.height_scale), dtype=torch.float64), f)

    def skeleton(self, template: Skeleton | None = None) -> Skeleton:
        """The subject's skeleton (thesis31 joints, DoFs and limits; shaped rest positions)."""
        template = template or thesis31()
        return template.with_rest_positions(self.rest_positions(template), name="thesis31_subject")

    def mesh_factors(self, skeleton: Skeleton | None = None) -> dict[str, float]:
        """``{bone name: radius factor}`` for :class:`~.mesh.BodyMesh`'s ``shape``."""
        skeleton = skeleton or thesis31()
        return {b: float(self.radii.get(side_less(b), 1.0)) for b in skeleton.bone_names}

    def body(self) -> BodyMesh:
        """The subject's :class:`~.mesh.BodyMesh`."""
        sk = self.skeleton()
        return BodyMesh(sk, shape=self.mesh_factors(sk))

    @classmethod
    def from_skeleton(cls, skeleton: Skeleton, radius_scale: dict | None = None) -> BodyShape:
        """The shape nearest to a thesis31 ``skeleton`` (and BodyMesh ``radius_scale``): the mean
        ratio of the two sides' segment lengths to the template's per length group (the segment
        directions of ``skeleton`` are not kept), the mean radius factor per radius group."""
        t = thesis31()
        ratio: dict[str, list[float]] = {}
        lt, ls = t.bone_lengths(), skeleton.bone_lengths()
        for j, n in enumerate(t.joint_names[1:], start=1):
            if float(lt[j]) > 1e-9:
                ratio.setdefault(side_less(n), []).append(float(ls[j] / lt[j]))
        radii: dict[str, list[float]] = {}
        for b, f in (radius_scale or {}).items():
            radii.setdefault(side_less(b), []).append(float(f))
        mean = lambda v: sum(v) / len(v)
        return cls(1.0, {g: mean(v) for g, v in ratio.items() if mean(v) > 0},
                   {g: mean(v) for g, v in radii.items()})

    def to_dict(self) -> dict:
        """JSON-ready ``{"height_scale", "lengths", "radii"}``."""
        return {"height_scale": float(self.height_scale),
                "lengths": {k: float(v) for k, v in self.lengths.items()},
                "radii": {k: float(v) for k, v in self.radii.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> BodyShape:
        """Inverse of :meth:`to_dict` (ShapeError on unknown keys or bad numbers)."""
        if not isinstance(d, dict) or set(d) - {"height_scale", "lengths", "radii"}:
            raise ShapeError(f"a body shape is {{height_scale, lengths, radii}}, got {d!r}")
        return cls(float(d.get("height_scale", 1.0)), dict(d.get("lengths", {})), dict(d.get("radii", {})))

    def errors(self, truth: BodyShape) -> dict:
        """Mean relative errors (percent) against ``truth``: of the bone lengths (every non-root
        segment of the shaped skeletons, end sites included), of the radius factors (mean over
        the radius groups), and of the height."""
        a, b = self.skeleton().bone_lengths(), truth.skeleton().bone_lengths()
        keep = b > 1e-9
        groups = radius_groups(thesis31())
        ra = torch.tensor([self.radii.get(g, 1.0) for g in groups])
        rb = torch.tensor([truth.radii.get(g, 1.0) for g in groups])
        return {"bone_length_percent": float(100 * ((a[keep] - b[keep]).abs() / b[keep]).mean()),
                "radius_percent": float(100 * ((ra - rb).abs() / rb).mean()),
                "height_percent": float(100 * abs(self.height_scale / truth.height_scale - 1))}


def path_matrix(parents) -> torch.Tensor:
    """``A (J, J)`` float64 with ``A[j, a] = 1`` where joint ``a ≥ 1`` lies on the path from the
    root to ``j`` (``j`` included): a sum of per-segment vectors along the tree is ``A @ v``.

    Raises:
        ShapeError: a parent does not come before its child.
    """
    J = len(parents)
    A = torch.zeros(J, J, dtype=torch.float64)
    for j in range(1, J):
        p = parents[j]
        if not 0 <= p < j:
            raise ShapeError(f"joint {j}'s parent {p} must come before it")
        A[j] = A[p]
        A[j, j] = 1.0
    return A


def shaped_rest(rest: torch.Tensor, parents, scale: torch.Tensor, factors: torch.Tensor,
                path: torch.Tensor | None = None) -> torch.Tensor:
    """Rest positions ``(J, 3)``: ``q_0 = s q⁰_0``, ``q_j = q_p + s f_j (q⁰_j − q⁰_p)`` (differentiable).

    Args:
        rest: ``(J, 3)`` template rest positions ``q⁰``.
        parents: parent index of each joint (parents before children, root ``-1``).
        scale: scalar tensor ``s``.
        factors: ``(J,)`` segment factors ``f`` (the root's is unused).
        path: :func:`path_matrix` of ``parents`` (computed when None).
    """
    A = (path_matrix(parents) if path is None else path).to(rest)
    seg = rest - rest[torch.as_tensor([max(p, 0) for p in parents])]     # q⁰_j − q⁰_p (root: 0)
    return scale * (rest[0] + A @ (factors[:, None] * seg))


class ShapeModel(nn.Module):
    """Differentiable subject shape for the body fit: template samples → shaped, posed samples.

    Parameters (``nn.Parameter``, log-factors, 0 = template): ``log_scale ()``,
    ``log_lengths (G_l,)`` over :func:`length_groups`, ``log_radii (G_r,)`` over
    :func:`radius_groups`. :meth:`shape` reads them back as a :class:`BodyShape`.

    Args:
        samples: :class:`~.mesh.SurfaceSamples` of ``BodyMesh(thesis31())`` (rest-pose points).
        dtype: float dtype of the computation.
    """

    def __init__(self, samples: SurfaceSamples, dtype: torch.dtype = torch.float64):
        super().__init__()
        t = thesis31()
        self.template = t
        self.chain = KinematicChain(t, dtype)
        self.lgroups, self.rgroups = length_groups(t), radius_groups(t)
        self.register_buffer("rest0", t.rest_positions.to(dtype))
        self.register_buffer("path", path_matrix(t.parents).to(dtype))
        self.register_buffer("parent", torch.tensor([max(p, 0) for p in t.parents]))
        self.register_buffer("joint_group", torch.tensor(
            [0] + [self.lgroups.index(side_less(n)) for n in t.joint_names[1:]]))
        bone = samples.bone_index.long()
        self.register_buffer("bone", bone)
        self.register_buffer("bone_joint", self.chain.bone_joints[bone])
        self.register_buffer("bone_group", torch.tensor(
            [self.rgroups.index(side_less(n)) for n in t.bone_names])[bone])
        j0, j1, anchor = primitive_anchors(samples.points, bone)
        self.register_buffer("j0", j0)
        self.register_buffer("j1", j1)
        p = samples.points.to(dtype)
        anchor = anchor.to(dtype)
        self.register_buffer("anchor", anchor - self.rest0[j0])  # (N, 3) m from q_{j0}
        self.register_buffer("offset", p - anchor)               # (N, 3) m from the primitive's axis
        self.log_scale = nn.Parameter(torch.zeros((), dtype=dtype))
        self.log_lengths = nn.Parameter(torch.zeros(len(self.lgroups), dtype=dtype))
        self.log_radii = nn.Parameter(torch.zeros(len(self.rgroups), dtype=dtype))

    def rest(self) -> torch.Tensor:
        """``(J, 3)`` shaped rest positions."""
        f = self.log_lengths.exp()[self.joint_group]
        return shaped_rest(self.rest0, self.template.parents, self.log_scale.exp(), f, self.path)

    def points(self, rest: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, 3)`` shaped rest-pose sample points."""
        rest = self.rest() if rest is None else rest
        ratio = ((rest[self.j1] - rest[self.j0]).norm(dim=-1, keepdim=True)
                 / (self.rest0[self.j1] - self.rest0[self.j0]).norm(dim=-1, keepdim=True))
        r = self.log_radii.exp()[self.bone_group][:, None]
        return rest[self.j0] + ratio * (self.anchor + r * self.offset)

    def posed(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posed joints ``(B, J, 3)`` and samples ``(B, N, 3)`` of poses ``x (B, D)`` on the shape."""
        q, posed, _ = self.posed_with_rotations(x)
        return q, posed

    def posed_with_rotations(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`posed` and the bones' world rotations ``(B, n_bones, 3, 3)`` (``skeleton.bone_names``
        order; they do not depend on the shape) from the same forward kinematics."""
        st = self.chain.state(x, axes=False)
        rest = self.rest()
        t_root = st.positions[:, 0] - (st.R[:, 0] @ self.rest0[0])
        # q_j = q_p + R_p (rest_j − rest_p) summed along the tree: one product with the path matrix
        seg = torch.einsum("bjkl,jl->bjk", st.R[:, self.parent], rest - rest[self.parent])
        q = ((st.R[:, 0] @ rest[0]) + t_root)[:, None] + torch.einsum("ja,bak->bjk", self.path, seg)
        jb = self.bone_joint
        pts = self.points(rest)
        posed = q[:, jb] + (st.R[:, jb] * (pts - rest[jb])[None, :, None, :]).sum(-1)
        return q, posed, st.R[:, self.chain.bone_joints]

    def shape(self) -> BodyShape:
        """The current parameters as a :class:`BodyShape`."""
        with torch.no_grad():
            return BodyShape(float(self.log_scale.exp()),
                             {g: float(v) for g, v in zip(self.lgroups, self.log_lengths.exp(), strict=True)},
                             {g: float(v) for g, v in zip(self.rgroups, self.log_radii.exp(), strict=True)})
