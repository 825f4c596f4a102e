"""Body surface mesh rigged to the skeleton (thesis §2.3, Eq. 2.50, 2.60).

The surface is the zero level set of an implicit body: one signed distance
field per bone, built from geometric primitives (§2.3.1: tapered capsules,
rounded elliptic cylinders, ellipsoids), with a smooth minimum joining each
bone to its neighbours and a hard minimum between the rest (so an arm does not
web onto the torso). It is extracted with marching cubes
(:func:`skimage.measure.marching_cubes`) on a voxel grid of about 1.7 cm, which
gives one watertight triangle mesh of about 7–8k vertices for ``thesis31``;
no mesh boolean backend is needed. Every vertex gets the bone whose primitive
is nearest (rigid skinning, Eq. 2.50: ``p' = G_b(x) p``) and linear blend
skinning weights (Eq. 2.60: ``p' = Σ_b w_b G_b(x) p``) that fall off smoothly
near the joints.

World frame of the rest pose as in :mod:`.skeleton` (presets: x forward, y
left, z up, metres). Rest-pose vertices are world points; the bone transforms
of :class:`~.kinematics.KinematicChain` map them to posed world points.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import trimesh
from matplotlib.colors import hsv_to_rgb
from scipy.spatial.transform import Rotation
from torch import nn

from ..errors import FormatError, ShapeError
from ._mesh_sdf import _Part, smooth_min
from .kinematics import KinematicChain
from .skeleton import Skeleton

SKIN_SIGMA = 0.015
"""Falloff length σ of the skin weights in metres at 1.75 m (scales with the skeleton)."""


# -------------------------------------------------------- thesis31 anatomy
# Reference geometry in the rest pose of thesis31(1.75) (x forward, y left, z
# up, metres). Row: (bone, frame joints j0, j1, kind, a, b, radii, scale) with
# kind "cone" (a → b, radii (r1, r2)), "cyl" (radii (r1, r2, rounding)) or
# "ell" (centre a, semi-axes). A row naming "~x" exists once per side as
# "left_x"/"right_x" with y mirrored. A skeleton with these names gets each row
# mapped by the similarity taking its reference segment j0 → j1 onto the
# skeleton's, so the radii scale with the bone lengths.
_ROWS = [
    ("pelvis", "root", "neck", "cyl", (-.01, 0, .84), (-.005, 0, 1.03), (.15, .135, .06), (1, .72)),
    ("abdomen", "root", "neck", "cyl", (0, 0, 1.0), (0, 0, 1.22), (.13, .135, .06), (1, .84)),
    ("chest", "root", "neck", "cyl", (.01, 0, 1.18), (0, 0, 1.47), (.14, .13, .08), (1, .9)),
    ("neck", "neck", "head", "cone", (-.01, 0, 1.46), (0, 0, 1.60), (.058, .052), (1, 1)),
    ("head", "head", "head_end", "ell", (.015, 0, 1.648), None, (.10, .08, .102), None),
    ("head", "head", "head_end", "ell", (.035, 0, 1.595), None, (.065, .06, .055), None),
    ("~hip", "root", "neck", "ell", (-.045, .065, .885), None, (.065, .075, .08), None),
    ("~thigh", "~hip", "~knee", "cone", (0, .09, .90), (0, .09, .50), (.084, .052), (.75, 1)),
    ("~shin", "~knee", "~ankle", "cone", (0, .09, .49), (-.01, .09, .09), (.05, .032), (1, 1)),
    ("~shin", "~knee", "~ankle", "ell", (-.015, .09, .34), None, (.058, .052, .12), None),
    ("~foot", "~ankle", "~toe", "ell", (-.03, .09, .04), None, (.045, .034, .04), None),
    ("~foot", "~ankle", "~toe", "ell", (.035, .09, .035), None, (.08, .042, .035), None),
    ("~toes", "~toe", "~toes_end", "cone", (.12, .09, .022), (.178, .09, .02), (.045, .028),
     (1, .45)),
    ("~clavicle", "~sternoclavicular", "~shoulder", "cone", (-.01, .05, 1.46),
     (-.005, .185, 1.44), (.055, .045), (1, 1)),
    ("~upper_arm", "~shoulder", "~elbow", "cone", (0, .2, 1.43), (0, .2, 1.15), (.045, .034),
     (1, 1)),
    ("~forearm", "~elbow", "~wrist", "cone", (0, .2, 1.14), (0, .2, .895), (.037, .027), (.7, 1)),
    ("~hand", "~wrist", "~knuckles", "cone", (0, .2, .885), (0, .2, .805), (.028, .04), (.4, 1)),
    ("~fingers", "~knuckles", "~fingers_end", "cone", (0, .2, .80), (.005, .2, .725),
     (.038, .018), (.45, 1)),
]
# bone: (bones it is smoothly joined to, blend width k in metres at 1.75 m)
_BLENDS = {
    "abdomen": (("pelvis",), .04), "chest": (("abdomen",), .04), "neck": (("chest",), .03),
    "head": (("neck",), .03), "~hip": (("pelvis",), .03), "~thigh": (("~hip", "pelvis"), .03),
    "~shin": (("~thigh",), .03), "~foot": (("~shin",), .02), "~toes": (("~foot",), .015),
    "~clavicle": (("chest", "neck"), .04), "~upper_arm": (("~clavicle",), .03),
    "~forearm": (("~upper_arm",), .02), "~hand": (("~forearm",), .012),
    "~fingers": (("~hand",), .01),
}


def primitive_anchors(points, bone_index) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For rest-pose points on ``BodyMesh(thesis31())``: the primitive each lies on and its anchor.

    Each point gets the primitive of its bone whose surface is nearest; its anchor is the
    point's projection onto the primitive's axis segment ``a → b`` (cones, cylinders) or the
    centre (ellipsoids). A body with other lengths and radius factors moves the point to
    ``q'_{j0} + s (c − q_{j0}) + s f (p − c)`` (``s`` the ratio of the primitive's reference
    segment ``j0 → j1``, ``f`` its radius factor), which is how the primitives are built.

    Args:
        points: ``(N, 3)`` rest points (metres) of the template thesis31(1.75).
        bone_index: ``(N,)`` bone of each point.

    Returns:
        ``j0 (N,)``, ``j1 (N,)`` joint indices of the reference segment, ``anchor (N, 3)`` float64.
    """
    from .presets import thesis31

    sk = thesis31()
    rows, _ = _anatomy()
    parts, _ = _anatomy_parts(sk, np.ones(sk.n_bones))
    p = np.asarray(torch.as_tensor(points, dtype=torch.float64))
    bone = np.asarray(torch.as_tensor(bone_index)).astype(np.int64)
    best = np.full(len(p), np.inf)
    j0, j1, anchor = np.zeros(len(p), np.int64), np.zeros(len(p), np.int64), p.copy()
    for row, part in zip(rows, parts, strict=True):
        sel = np.nonzero(bone == part.bone)[0]
        if not len(sel):
            continue
        d = np.abs(part.sdf(p[sel]))
        win = d < best[sel]
        idx = sel[win]
        best[idx] = d[win]
        j0[idx], j1[idx] = sk.joint_index(row[1]), sk.joint_index(row[2])
        if part.kind == "ell":
            anchor[idx] = part.a
        else:
            u = part.b - part.a
            L = float(np.linalg.norm(u))
            t = np.clip((p[idx] - part.a) @ u / L, 0.0, L)
            anchor[idx] = part.a + t[:, None] * (u / L)
    return torch.from_numpy(j0), torch.from_numpy(j1), torch.from_numpy(anchor)


def _sided(name: str, side: str) -> str:
    return f"{side}_{name[1:]}" if name.startswith("~") else name


def _anatomy():
    """Rows and blends with the sides expanded (y of the points mirrored for the right)."""
    rows, blends = [], {}
    for r in _ROWS:
        for side, sy in (("left", 1.0), ("right", -1.0)) if r[0][0] == "~" else (("", 1.0),):
            a, b = [None if q is None else np.array(q, float) * (1, sy, 1) for q in r[4:6]]
            rows.append((_sided(r[0], side), _sided(r[1], side), _sided(r[2], side), r[3], a, b,
                         r[6], r[7]))
    for name, (qs, k) in _BLENDS.items():
        for side in ("left", "right") if name[0] == "~" else ("",):
            blends[_sided(name, side)] = (tuple(_sided(q, side) for q in qs), k)
    return rows, blends


@functools.lru_cache(maxsize=1)
def _reference_positions() -> dict[str, np.ndarray]:
    from .presets import thesis31

    sk = thesis31(1.75)
    return {n: sk.rest_positions[i].numpy() for i, n in enumerate(sk.joint_names)}


def _anatomy_parts(sk: Skeleton, factor: np.ndarray):
    """Primitives and blends for a skeleton with thesis31 names, or ``None`` if names differ."""
    (rows, blends), ref = _anatomy(), _reference_positions()
    if not all(r[0] in sk.bone_names and {r[1], r[2]} <= set(sk.joint_names) for r in rows):
        return None
    P = {n: sk.rest_positions[i].numpy() for i, n in enumerate(sk.joint_names)}
    parts, bone_scale = [], {}
    for bone, j0, j1, kind, a, b, radii, scale in rows:
        e0, e1 = ref[j1] - ref[j0], P[j1] - P[j0]
        s = float(np.linalg.norm(e1) / np.linalg.norm(e0))
        R, k = Rotation.align_vectors([e1], [e0])[0].as_matrix(), sk.bone_index(bone)
        bone_scale.setdefault(k, s)
        a = P[j0] + s * R @ (a - ref[j0])
        rad = tuple(factor[k] * s * np.asarray(radii, float))
        if kind == "ell":
            parts.append(_Part(k, kind, a, a, rad, (1.0, 1.0), R))
        else:
            b = P[j0] + s * R @ (b - ref[j0])
            parts.append(_Part(k, kind, a, b, rad, tuple(scale), R @ np.array([0.0, 1.0, 0.0])))
    idx = sk.bone_index
    return parts, [(idx(b), tuple(idx(q) for q in qs), k * bone_scale[idx(b)])
                   for b, (qs, k) in blends.items()]


def _segments(sk: Skeleton):
    """Bone segments: ``(starts (S, 3), ends (S, 3), bone (S,))``; a childless bone is a point."""
    P = sk.rest_positions.numpy()
    a, b, bone = [], [], []
    for k, j in enumerate(sk.bone_joints):
        for c in sk.children[j] or (j,):
            a, b, bone = a + [P[j]], b + [P[c]], bone + [k]
    return np.array(a), np.array(b), np.array(bone)


def _extent(sk: Skeleton) -> float:
    P = sk.rest_positions.numpy()
    return max(float(np.ptp(P, axis=0).max()), 1e-3)


def _generic_parts(sk: Skeleton, factor: np.ndarray):
    """Tapered capsules along every parent→child segment (radius ∝ segment length)."""
    H = _extent(sk)
    A, B, bone = _segments(sk)
    parts, rad = [], {}
    y = np.array([0.0, 1.0, 0.0])
    for a, b, k in zip(A, B, bone, strict=True):
        L = float(np.linalg.norm(b - a))
        r = float(np.clip(0.15 * L, 0.012 * H, 0.06 * H)) * factor[k]
        rad.setdefault(int(k), []).append(r)  # a childless bone (L = 0) is a sphere
        parts.append(_Part(int(k), "cone", a, b, (r, 0.8 * r), (1.0, 1.0), y))
    return parts, [(k, (sk.joint_bone[sk.parents[j]],), 0.6 * float(np.mean(rad[k])))
                   for k, j in enumerate(sk.bone_joints) if j != 0]


def _bone_distances(parts, blends, n_bones: int, p: np.ndarray, far: float) -> np.ndarray:
    """``(n_bones, N)`` signed distance per bone (its parts smoothly joined), at most ``far``."""
    k_of = {b: k for b, _, k in blends}
    D = np.full((n_bones, len(p)), far)
    for part in parts:
        lo, hi = part.bounds()
        pad = k_of.get(part.bone, 0.02) + 0.1 * far
        m = np.all((p >= lo - pad) & (p <= hi + pad), axis=1)
        if m.any():
            d = np.minimum(part.sdf(p[m]), far)
            D[part.bone, m] = smooth_min(D[part.bone, m], d, k_of.get(part.bone, 0.02))
    return D


def _body_field(D: np.ndarray, blends) -> np.ndarray:
    """Union: hard minimum over bones, smooth minimum of each bone with its blend partners."""
    d = D.min(0)
    for b, partners, k in blends:
        for q in partners:
            d = np.minimum(d, smooth_min(D[b], D[q], k))
    return d


def _soft_weights(dist: np.ndarray, own: np.ndarray, sk: Skeleton, sigma: float) -> np.ndarray:
    """Skin weights ``(V, n_bones)`` (Eq. 2.60) from bone-segment distances ``dist (V, n_bones)``.

    Over the vertex's bone ``own`` and its tree neighbours ``N``: ``w_b ∝
    exp(−(d_b − min_N d)/σ)``, zero elsewhere; rows sum to 1. At a joint the
    distances to both segments agree (equal weights); along the bone they part
    quadratically, so the blend fades within a few cm of the joint.
    """
    adj = np.eye(sk.n_bones, dtype=bool)
    for k, j in enumerate(sk.bone_joints):
        if j != 0:
            q = sk.joint_bone[sk.parents[j]]
            adj[k, q] = adj[q, k] = True
    cand = adj[own]
    d = np.where(cand, dist, np.inf)
    w = np.where(cand, np.exp(-(d - d.min(1, keepdims=True)) / sigma), 0.0)
    return w / w.sum(1, keepdims=True)


def _segment_distances(points: np.ndarray, sk: Skeleton) -> np.ndarray:
    """``(N, n_bones)`` distance of each point to the nearest segment of each bone."""
    A, B, bone = _segments(sk)
    ab = B - A
    t = np.einsum("nsk,sk->ns", points[:, None] - A, ab) / np.maximum((ab * ab).sum(1), 1e-18)
    closest = A + np.clip(t, 0.0, 1.0)[..., None] * ab
    d = np.linalg.norm(points[:, None] - closest, axis=-1)
    out = np.full((len(points), sk.n_bones), np.inf)
    for k in range(sk.n_bones):
        out[:, k] = d[:, bone == k].min(1)
    return out


def _shape_factors(sk: Skeleton, shape) -> np.ndarray:
    f = np.ones(sk.n_bones)
    if shape is None:
        return f
    if isinstance(shape, dict):
        for name, v in shape.items():
            if name not in sk.bone_names:
                raise ShapeError(f"shape: no bone {name!r}; bones: {', '.join(sk.bone_names)}")
            f[sk.bone_index(name)] = float(v)
    else:
        f *= float(shape)
    if not np.all(np.isfinite(f) & (f > 0)):
        raise ShapeError(f"shape factors must be positive and finite, got {shape!r}")
    return f


@functools.lru_cache(maxsize=16)
def _build_surface(sk_key, shape_key, voxel):
    """Cached marching-cubes surface; returns read-only ``(vertices, faces, bone_dist)``."""
    import skimage.measure

    names, parents, rest, bones, dofs = sk_key
    sk = Skeleton(names, parents, np.array(rest), dofs, bone_names=bones)
    factor = np.array(shape_key)
    parts, blends = _anatomy_parts(sk, factor) or _generic_parts(sk, factor)
    H = _extent(sk)
    h = voxel if voxel is not None else H / 100.0
    kmax = max([k for _, _, k in blends] + [0.02])
    lo = np.min([p.bounds()[0] for p in parts], axis=0) - kmax - 3 * h
    hi = np.max([p.bounds()[1] for p in parts], axis=0) + kmax + 3 * h
    n = np.ceil((hi - lo) / h).astype(int) + 1
    axes = [lo[i] + h * np.arange(n[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    far = 10 * h
    field = _body_field(_bone_distances(parts, blends, sk.n_bones, grid, far), blends)
    field = np.where(field == 0.0, 1e-12, field).reshape(*n)
    if field.min() >= 0:
        raise ShapeError("the body primitives enclose no voxel; use a smaller voxel_size")
    v, f, _, _ = skimage.measure.marching_cubes(field, 0.0, spacing=(h, h, h),
                                                allow_degenerate=False)
    mesh = trimesh.Trimesh(v + lo, f, process=True)
    if mesh.volume < 0:
        mesh.invert()
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    dist = _bone_distances(parts, blends, sk.n_bones, vertices, np.inf).T
    for a in (vertices, faces, dist):
        a.setflags(write=False)
    return vertices, faces, dist


def part_colors(n_parts: int) -> np.ndarray:
    """A fixed, distinct RGB colour per body part: ``(n_parts, 3)`` uint8.

    Hues step by the golden angle; saturation and brightness alternate, so
    neighbouring indices differ strongly.
    """
    i = np.arange(n_parts)
    hsv = np.stack([(i * 0.6180339887498949) % 1.0, np.where(i // 2 % 2 == 0, 0.85, 0.6),
                    np.where(i % 2 == 0, 0.95, 0.7)], axis=-1)
    return np.round(hsv_to_rgb(hsv.reshape(-1, 3)) * 255).astype(np.uint8)


class SurfaceSamples(NamedTuple):
    """Points sampled on the rest-pose surface.

    Attributes:
        points: ``(n, 3)`` rest-pose world points, metres.
        normals: ``(n, 3)`` outward unit normals (of the sampled triangle).
        bone_index: ``(n,)`` bone of each point (that of the triangle corner
            with the largest barycentric coordinate).
        face_index: ``(n,)`` sampled triangle.
        barycentric: ``(n, 3)`` barycentric coordinates in that triangle.
    """

    points: torch.Tensor
    normals: torch.Tensor
    bone_index: torch.Tensor
    face_index: torch.Tensor
    barycentric: torch.Tensor


def _as_weights(weights, path, n_vertices: int, n_bones: int) -> np.ndarray:
    if isinstance(weights, (str, Path)):
        try:
            weights = np.load(weights, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise FormatError(weights, f"cannot read skin weights as .npy: {e}") from None
    w = weights.detach().cpu().numpy() if torch.is_tensor(weights) else np.asarray(weights)
    if w.shape != (n_vertices, n_bones):
        raise ShapeError(f"skin weights for {path} must have shape ({n_vertices}, {n_bones}) "
                         f"(vertices, bones), got {w.shape}")
    w = w.astype(np.float64)
    if not np.all(np.isfinite(w)) or (w < 0).any():
        raise ShapeError("skin weights must be finite and non-negative")
    s = w.sum(1, keepdims=True)
    if (s <= 0).any():
        raise ShapeError(f"skin weights of vertex {int(np.argmin(s[:, 0]))} sum to zero")
    return w / s


class BodyMesh(nn.Module):
    """A watertight body surface rigged to a :class:`Skeleton` (§2.3, Eq. 2.50, 2.60).

    Built from primitives per bone (see the module docstring): for a skeleton
    with the ``thesis31`` names an anatomical layout whose radii scale with
    the bone lengths, otherwise tapered capsules along every parent→child
    segment. Construction is cached in memory by skeleton rest positions,
    shape and voxel size.

    Args:
        skeleton: the skeleton (rest pose = the mesh's pose).
        shape: ``None``, a global radius scale factor, or ``{bone name:
            factor}`` (factors > 0) multiplying that bone's primitive radii.
        voxel_size: marching-cubes grid step in metres (default: skeleton
            extent / 100, ≈ 1.7 cm at 1.75 m).
        vertices, faces, skin_weights: use this surface instead (``(V, 3)``
            rest-pose metres, ``(F, 3)`` vertex indices, optional ``(V,
            n_bones)`` weights; default nearest bone segment). See
            :meth:`from_file`.

    Buffers: ``vertices (V, 3)``, ``faces (F, 3)`` long, ``vertex_bone (V,)``
    long (index into ``skeleton.bone_names``), ``skin_weights (V, n_bones)``
    (rows sum to 1), ``face_bone (F,)`` long. ``chain`` is the
    :class:`KinematicChain`.
    """

    def __init__(self, skeleton: Skeleton, shape=None, *, voxel_size: float | None = None,
                 vertices=None, faces=None, skin_weights=None):
        super().__init__()
        self.skeleton = skeleton
        nb = skeleton.n_bones
        sigma = SKIN_SIGMA * _extent(skeleton) / 1.73
        if vertices is None:
            key = (skeleton.joint_names, skeleton.parents,
                   tuple(map(tuple, skeleton.rest_positions.tolist())),
                   tuple(skeleton.joint_names[j] if skeleton.is_end_site[j]
                         else skeleton.bone_names[skeleton.joint_bone[j]]
                         for j in range(skeleton.n_joints)),
                   skeleton.dofs)
            factor = tuple(_shape_factors(skeleton, shape).tolist())
            v, f, dist = _build_surface(key, factor, None if voxel_size is None
                                        else float(voxel_size))
            vb = dist.argmin(1)
            w = _soft_weights(_segment_distances(v, skeleton), vb, skeleton, sigma)
        else:
            v = np.asarray(vertices, dtype=np.float64)
            f = np.asarray(faces, dtype=np.int64)
            if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
                raise ShapeError(f"vertices must have shape (V, 3), got {v.shape}")
            if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
                raise ShapeError(f"faces must be (F, 3) indices into {len(v)} vertices")
            if skin_weights is None:
                dist = _segment_distances(v, skeleton)
                vb = dist.argmin(1)
                w = _soft_weights(dist, vb, skeleton, sigma)
            else:
                w = _as_weights(skin_weights, "the mesh", len(v), nb)
                vb = w.argmax(1)
        # face bone: majority of the corners; ties broken by the summed skin weights
        score = np.zeros((len(f), nb))
        np.add.at(score, (np.repeat(np.arange(len(f)), 3), vb[f].ravel()), 1.0)
        score += 1e-3 * w[f].sum(1)
        dt = torch.get_default_dtype()
        self.register_buffer("vertices", torch.tensor(v, dtype=dt))
        self.register_buffer("faces", torch.tensor(f, dtype=torch.long))
        self.register_buffer("vertex_bone", torch.tensor(vb, dtype=torch.long))
        self.register_buffer("skin_weights", torch.tensor(w, dtype=dt))
        self.register_buffer("face_bone", torch.tensor(score.argmax(1), dtype=torch.long))
        self.chain = KinematicChain(skeleton).to(dt)

    # ------------------------------------------------------------- basics
    @property
    def n_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]

    def face_geometry(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Rest-pose outward unit face normals ``(F, 3)`` and face areas ``(F,)`` (m²)."""
        tri = self.vertices[self.faces]
        cross = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
        area2 = cross.norm(dim=-1)
        return cross / area2.clamp_min(torch.finfo(area2.dtype).tiny)[:, None], 0.5 * area2

    def part_colors(self) -> np.ndarray:
        """``(n_bones, 3)`` uint8: one distinct RGB colour per bone (:func:`part_colors`)."""
        return part_colors(self.skeleton.n_bones)

    def _pose(self, x) -> tuple[torch.Tensor, tuple[int, ...]]:
        """Flatten ``(..., D)`` poses, cast to the mesh's dtype and device."""
        x = torch.as_tensor(x, dtype=self.vertices.dtype, device=self.vertices.device)
        D = self.skeleton.pose_dim
        if x.shape[-1:] != (D,):
            raise ShapeError(f"pose must have shape (..., {D}), got {tuple(x.shape)}")
        return x.reshape(-1, D), tuple(x.shape[:-1])

    def _transforms(self, x: torch.Tensor, weights, bone) -> torch.Tensor:
        """``(B, N, 3, 4)`` per-point ``[R | t]``: rigid (Eq. 2.50) or blended (Eq. 2.60)."""
        G = self.chain(x)[..., :3, :]  # (B, n_bones, 3, 4)
        if weights is None:
            return G[:, bone]
        return torch.einsum("nk,bkij->bnij", weights, G)

    # ------------------------------------------------------------- posing
    def posed_vertices(self, x: torch.Tensor, skinning: bool = False) -> torch.Tensor:
        """Vertices in pose ``x``: ``(..., D) -> (..., V, 3)`` metres (``x`` cast to the mesh dtype).

        ``skinning=False``: rigid, ``v' = G_{bone(v)}(x) v`` (Eq. 2.50);
        ``skinning=True``: linear blend skinning ``v' = Σ_b w_vb G_b(x) v``
        (Eq. 2.60). ``G_b`` are the bone transforms of
        :meth:`KinematicChain.forward` (rest-pose world → posed world).
        """
        xf, lead = self._pose(x)
        M = self._transforms(xf, self.skin_weights if skinning else None, self.vertex_bone)
        p = (M[..., :3] @ self.vertices[..., None])[..., 0] + M[..., 3]
        return p.reshape(*lead, self.n_vertices, 3)

    def surface_samples(self, n: int, generator: torch.Generator | int | None = None
                        ) -> SurfaceSamples:
        """``n`` area-weighted random points on the rest-pose surface with normals and bones.

        Args:
            n: number of samples.
            generator: a :class:`torch.Generator` (on the mesh's device), or an
                int seed; ``None`` means seed 0 (deterministic).
        """
        if not isinstance(generator, torch.Generator):
            seed = 0 if generator is None else int(generator)
            generator = torch.Generator(device=self.vertices.device).manual_seed(seed)
        normals, areas = self.face_geometry()
        fi = torch.multinomial(areas, int(n), replacement=True, generator=generator)
        r = torch.rand(int(n), 2, generator=generator, device=self.vertices.device,
                       dtype=self.vertices.dtype)
        s = r[:, 0].sqrt()
        bary = torch.stack([1 - s, s * (1 - r[:, 1]), s * r[:, 1]], dim=-1)
        corners = self.faces[fi]  # (n, 3)
        pts = (bary[..., None] * self.vertices[corners]).sum(1)
        bone = self.vertex_bone[corners.gather(1, bary.argmax(1, keepdim=True))[:, 0]]
        return SurfaceSamples(pts, normals[fi], bone, fi, bary)

    def pose_samples(self, samples: SurfaceSamples, x: torch.Tensor, skinning: bool = False
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pose surface samples: ``(..., D) -> points (..., n, 3), normals (..., n, 3)``.

        Rigid (Eq. 2.50): ``p' = R_b p + t_b``, ``n' = R_b n`` with ``b`` the
        sample's bone. ``skinning=True`` blends the transforms with the
        barycentrically interpolated vertex weights (Eq. 2.60) and
        renormalises the normals.
        """
        xf, lead = self._pose(x)
        w = None
        if skinning:
            w = (samples.barycentric[..., None] * self.skin_weights[self.faces[samples.face_index]]
                 ).sum(1)
        M = self._transforms(xf, w, samples.bone_index)
        p = (M[..., :3] @ samples.points[..., None])[..., 0] + M[..., 3]
        nrm = (M[..., :3] @ samples.normals[..., None])[..., 0]
        if skinning:
            nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        k = samples.points.shape[0]
        return p.reshape(*lead, k, 3), nrm.reshape(*lead, k, 3)

    # ------------------------------------------------------------- export
    def to_trimesh(self, x: torch.Tensor | None = None, skinning: bool = False,
                   colors: bool = True) -> trimesh.Trimesh:
        """The mesh in pose ``x`` (``(D,)`` or ``(1, D)``; ``None``: rest) as a trimesh,
        with per-vertex part colours (:meth:`part_colors`) if ``colors``."""
        with torch.no_grad():
            if x is None:
                v = self.vertices
            else:
                x = torch.as_tensor(x)
                if x.numel() != self.skeleton.pose_dim:
                    raise ShapeError(f"export needs one pose (D,) or (1, D) with D = "
                                     f"{self.skeleton.pose_dim}, got {tuple(x.shape)}")
                v = self.posed_vertices(x.reshape(1, -1), skinning=skinning)[0]
        vc = None
        if colors:
            rgb = self.part_colors()[self.vertex_bone.cpu().numpy()]
            vc = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1)
        return trimesh.Trimesh(v.detach().cpu().double().numpy(), self.faces.cpu().numpy(),
                               vertex_colors=vc, process=False)

    def export(self, x: torch.Tensor | None, path: str | Path, skinning: bool = False) -> Path:
        """Write the mesh in pose ``x`` (``(D,)``/``(1, D)``; ``None``: rest) to ``path``.

        The format follows the extension: ``.ply``, ``.obj``, ``.glb`` (also
        ``.stl``, ``.off``). Returns the path.
        """
        path = Path(path)
        ext = path.suffix.lower().lstrip(".")
        if ext not in ("ply", "obj", "glb", "stl", "off"):
            raise FormatError(path, "unknown mesh format; use .ply, .obj, .glb, .stl or .off")
        self.to_trimesh(x, skinning=skinning).export(path, file_type=ext)
        return path

    @classmethod
    def from_file(cls, path: str | Path, skeleton: Skeleton, weights=None) -> BodyMesh:
        """Load a user mesh (any format trimesh reads) rigged to ``skeleton``.

        Args:
            path: mesh file, vertices in the skeleton's rest-pose world frame (metres).
            skeleton: the skeleton.
            weights: ``(V, n_bones)`` skin weights (array, tensor or ``.npy``
                path; non-negative, rows are normalised to sum 1), or ``None``
                for nearest-bone-segment assignment with smooth weights.

        Raises:
            FormatError: the file is missing or not a triangle mesh.
            ShapeError: the weights do not match ``(V, n_bones)``.
        """
        path = Path(path)
        if not path.is_file():
            raise FormatError(path, "no such mesh file")
        try:
            m = trimesh.load(path, force="mesh", process=False)
        except Exception as e:  # trimesh raises many kinds
            raise FormatError(path, f"trimesh cannot read this mesh: {e}") from None
        if not isinstance(m, trimesh.Trimesh) or len(m.vertices) == 0 or len(m.faces) == 0:
            raise FormatError(path, "the file holds no triangle mesh")
        w = None if weights is None else _as_weights(weights, path, len(m.vertices),
                                                     skeleton.n_bones)
        return cls(skeleton, vertices=np.asarray(m.vertices), faces=np.asarray(m.faces),
                   skin_weights=w)
