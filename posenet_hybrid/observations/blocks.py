"""Fast rigid/LBS kinematics of surface-sample blocks for the silhouette cost (§2.4.1, §5.4.4).

Samples are grouped in blocks of about 20 points; each block moves with its
bones (linear blend skinning, Eq. 2.60, or rigidly, Eq. 2.50). Used by
:class:`~posenet_hybrid.observations.likelihoods.SilhouetteCost`.
"""

from __future__ import annotations

import torch
from torch import nn

from ..body.mesh import BodyMesh
from ..body.skeleton import Skeleton
from ..errors import ShapeError
from ..geometry import so3


# --------------------------------------------------------------------------- kinematics
def _mm3(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Products of ``(m, 3, 3, P)`` matrix stacks (particles last)."""
    C = A[:, :, 0, None] * B[:, None, 0]
    C = C + A[:, :, 1, None] * B[:, None, 1]
    return C + A[:, :, 2, None] * B[:, None, 2]


def _mv3(A: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``(m, 3, 3, P) × (m, 3, P or 1) -> (m, 3, P)``."""
    return A[:, :, 0] * v[:, None, 0] + A[:, :, 1] * v[:, None, 1] + A[:, :, 2] * v[:, None, 2]


def _root_motion(xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``se3.exp`` of root twists ``xi (B, 6)`` (Eq. 2.19) as ``R (1, 3, 3, B)``, ``t (1, 3, B)``.

    ``R = I + A ŵ + B ŵ²``, ``t = v + B (w × v) + C (w × (w × v))`` with the
    coefficients (and their small-angle series) of :mod:`~posenet_hybrid.geometry.so3`.
    """
    v, w = xi[:, :3].t(), xi[:, 3:].t()                                   # (3, B)
    A, Bc, Cc = so3.theta_coefficients((w * w).sum(0))
    zero = torch.zeros_like(w[0])
    W = torch.stack([torch.stack([zero, -w[2], w[1]]), torch.stack([w[2], zero, -w[0]]),
                     torch.stack([-w[1], w[0], zero])])                   # (3, 3, B)
    W2 = w[:, None] * w[None] - (w * w).sum(0) * torch.eye(3, dtype=w.dtype, device=w.device)[..., None]
    R = torch.eye(3, dtype=w.dtype, device=w.device)[..., None] + A * W + Bc * W2
    wv = torch.linalg.cross(w, v, dim=0)
    t = v + Bc * wv + Cc * torch.linalg.cross(w, wv, dim=0)
    return R[None], t[None]


class FastKinematics(nn.Module):
    """Product-of-exponentials forward kinematics (Eq. 2.50) with particles as the last axis.

    The same map as :class:`~posenet_hybrid.body.kinematics.KinematicChain`
    (root ``G = se3.exp(x[:6])``, revolute DoFs ``exp(θ_i ω̂_i)`` about their
    joints, applied in listed order), evaluated level by level over the tree on
    ``(joints, 3, 3, B)`` stacks so that every elementwise op is vectorised over
    the particles. Differentiable.
    """

    def __init__(self, skeleton: Skeleton, dtype: torch.dtype | None = None):
        super().__init__()
        dtype = dtype or torch.get_default_dtype()
        self.skeleton = skeleton
        J, n = skeleton.n_joints, skeleton.n_dofs
        K = so3.hat(skeleton.axes(torch.float64))
        self.register_buffer("K", K.to(dtype)[..., None])                 # (n, 3, 3, 1)
        self.register_buffer("K2", (K @ K).to(dtype)[..., None])
        rest = skeleton.rest_positions.to(torch.float64)
        self.register_buffer("rest", rest.to(dtype))
        # moving joints (the root and joints with DoFs) are chained level by level; a rigid
        # joint moves with its nearest moving ancestor (its anchor)
        has = {d.joint for d in skeleton.dofs}
        moving = [j for j in range(J) if j == 0 or j in has]
        mpos = {j: i for i, j in enumerate(moving)}

        def anchor(j):
            a = skeleton.parents[j]
            while a not in mpos:
                a = skeleton.parents[a]
            return a

        per_joint = [[i for i, d in enumerate(skeleton.dofs) if d.joint == j] for j in moving]
        self.width = max([len(p) for p in per_joint] + [1])
        # slot k: moving joints with more than k DoFs and their (k+1)-th DoF (index n = identity)
        for k in range(self.width):
            sel = [i for i, p in enumerate(per_joint) if len(p) > k] if k else list(range(len(moving)))
            dof = [per_joint[i][k] if len(per_joint[i]) > k else n for i in sel]
            self.register_buffer(f"_sel{k}", torch.tensor(sel, dtype=torch.long))
            self.register_buffer(f"_dof{k}", torch.tensor(dof, dtype=torch.long))
        mdepth = {0: 0}
        for j in moving[1:]:
            mdepth[j] = mdepth[anchor(j)] + 1
        levels = [[j for j in moving if mdepth[j] == d] for d in range(max(mdepth.values()) + 1)]
        self._n_levels = len(levels)
        for d, lev in enumerate(levels):
            if d:
                pos = {j: i for i, j in enumerate(levels[d - 1])}
                par = [anchor(j) for j in lev]
                self.register_buffer(f"_par{d}", torch.tensor([pos[q] for q in par]))
                self.register_buffer(f"_off{d}", (rest[lev] - rest[par]).to(dtype)[..., None])
            self.register_buffer(f"_lev{d}", torch.tensor([mpos[j] for j in lev]))
        order = [j for lev in levels for j in lev]
        bj = list(skeleton.bone_joints)
        rigid = [j for j in bj if j not in mpos]
        self.register_buffer("_anchor", torch.tensor([order.index(anchor(j)) for j in rigid],
                                                     dtype=torch.long))
        self.register_buffer("_rigid_off", (rest[rigid] - rest[[anchor(j) for j in rigid]]
                                            ).to(dtype)[..., None] if rigid else torch.zeros(0, 3, 1))
        out = order + rigid
        self.register_buffer("_bone_pos", torch.tensor([out.index(j) for j in bj]))
        self.register_buffer("bone_rest", rest[bj].to(dtype))
        self.register_buffer("_root_rest", rest[0].to(dtype)[None, :, None])

    def bone_frames(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World rotations ``(n_bones, 3, 3, B)`` and joint positions ``(n_bones, 3, B)`` of the
        bones (``skeleton.bone_names`` order) for poses ``x (B, D)``."""
        if x.dim() != 2 or x.shape[1] != self.skeleton.pose_dim:
            raise ShapeError(f"pose must have shape (B, {self.skeleton.pose_dim}), got "
                             f"{tuple(x.shape)}")
        B = x.shape[0]
        th = x[:, 6:].t().contiguous()
        eye = torch.eye(3, dtype=x.dtype, device=x.device)[None, :, :, None]
        Rd = eye + self.K * th.sin()[:, None, None] + self.K2 * (1 - th.cos())[:, None, None]
        Rd = torch.cat([Rd, eye.expand(1, 3, 3, B)], 0)
        Rl = Rd.index_select(0, self._dof0)                                # (moving, 3, 3, B)
        for k in range(1, self.width):
            sel = getattr(self, f"_sel{k}")
            prod = _mm3(Rl.index_select(0, sel), Rd.index_select(0, getattr(self, f"_dof{k}")))
            Rl.index_copy_(0, sel, prod)
        R0, t0 = _root_motion(x[:, :6])
        Rs, ps = [], []
        for d in range(self._n_levels):
            lev = getattr(self, f"_lev{d}")
            if d == 0:
                Rp, pp = R0, _mv3(R0, self._root_rest) + t0
            else:
                par = getattr(self, f"_par{d}")
                Rp = Rs[-1].index_select(0, par)
                pp = _mv3(Rp, getattr(self, f"_off{d}")) + ps[-1].index_select(0, par)
            Rs.append(_mm3(Rp.expand(len(lev), 3, 3, B), Rl.index_select(0, lev)))
            ps.append(pp)
        R, p = torch.cat(Rs), torch.cat(ps)
        Ra = R.index_select(0, self._anchor)
        R = torch.cat([R, Ra])
        p = torch.cat([p, _mv3(Ra, self._rigid_off) + p.index_select(0, self._anchor)])
        return R.index_select(0, self._bone_pos), p.index_select(0, self._bone_pos)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Bone transforms ``[R | t]`` as ``(n_bones, 3, 4, B)`` (rest-pose world → posed world)."""
        Rb, pb = self.bone_frames(x)
        t = pb - _mv3(Rb, self.bone_rest[..., None])
        return torch.cat([Rb, t[:, :, None]], 2)


# --------------------------------------------------------------------------- sample blocks
class SampleBlocks(nn.Module):
    """Surface samples grouped into blocks of ``k`` points that move together.

    Buffers: ``offsets (nblk, k, 4)`` rest-pose offsets from the block centre
    (metres) with a homogeneous 1; ``centers (nblk, 4)`` rest-pose block
    centres (homogeneous); ``blend (nblk, n_bones)``: a block moves with
    ``Σ_b blend_b G_b`` (rigid: one-hot; linear blend skinning, Eq. 2.60: the
    block's mean skin weights); ``weights (nblk·k,)`` sample weights (sum 1;
    0 for padding). The first ``splat`` samples of each block are spread over
    it (farthest-point order): they are splatted by the image → model term.
    """

    def __init__(self, offsets, centers, blend, weights):
        super().__init__()
        for name, t in (("offsets", offsets), ("centers", centers), ("blend", blend),
                        ("weights", weights / weights.sum())):
            self.register_buffer(name, t)

    def points(self) -> torch.Tensor:
        """Rest-pose sample points ``(nblk·k, 3)`` (metres)."""
        return (self.offsets[..., :3] + self.centers[:, None, :3]).reshape(-1, 3)


def _split(feat: torch.Tensor, m: int, k: int) -> list[torch.Tensor]:
    """Indices of ``m·k`` points ``feat (m·k, f)`` in ``m`` groups of ``k`` by principal-axis bisection."""
    if m == 1:
        return [torch.arange(feat.shape[0])]
    c = feat - feat.mean(0)
    axis = torch.linalg.eigh(c.T @ c)[1][:, -1]
    order = torch.argsort(c @ axis)
    m1 = m // 2
    lo, hi = order[:m1 * k], order[m1 * k:]
    return ([lo[i] for i in _split(feat[lo], m1, k)] + [hi[i] for i in _split(feat[hi], m - m1, k)])


def _farthest_first(p: torch.Tensor) -> torch.Tensor:
    """Permutation of ``p (k, 3)`` in farthest-point order (starting at the point farthest out)."""
    first = int(torch.argmax((p - p.mean(0)).norm(dim=1)))
    order, dist = [first], (p - p[first]).norm(dim=1)
    dist[first] = -1
    for _ in range(p.shape[0] - 1):
        i = int(torch.argmax(dist))
        order.append(i)
        dist = torch.minimum(dist, (p - p[i]).norm(dim=1))
        dist[order] = -1                                   # each point once (ties, repeats)
    return torch.tensor(order)


def _assemble(groups, n_mix: int, dtype, n_bones: int) -> SampleBlocks:
    """``groups``: list of ``(points (k, 3), weights (k,), bone weights (k, nb))`` per block."""
    offs, cens, blend, ws = [], [], torch.zeros(len(groups), n_bones, dtype=torch.float64), []
    for j, (pts, w, bw) in enumerate(groups):
        if pts.shape[0] > 2:
            order = _farthest_first(pts)
            pts, w = pts[order], w[order]
        c = pts.mean(0)
        offs.append(torch.cat([pts - c, torch.ones(pts.shape[0], 1, dtype=pts.dtype)], 1))
        cens.append(torch.cat([c, c.new_ones(1)]))
        top = torch.topk(bw.mean(0), n_mix)                  # the block's main bones
        blend[j, top.indices] = top.values / top.values.sum()
        ws.append(w)
    return SampleBlocks(torch.stack(offs).to(dtype), torch.stack(cens).to(dtype), blend.to(dtype),
                        torch.cat(ws).to(dtype))


def rigid_groups(skeleton: Skeleton) -> list[int]:
    """Per bone, the first bone up the tree whose joint has a DoF (or the root bone).

    Bones of one group always move together (a joint without DoFs is rigid).
    """
    has_dof = {d.joint for d in skeleton.dofs}
    out = []
    for j in skeleton.bone_joints:
        while j not in has_dof and skeleton.parents[j] >= 0:
            j = skeleton.parents[j]
        out.append(skeleton.joint_bone[j])
    return out


def make_sample_blocks(body: BodyMesh, n: int = 500, block_size: int = 20, skinning: bool = True,
                       generator: torch.Generator | int | None = None, n_mix: int = 3,
                       area_power: float = 0.5, area_weighted: bool = False) -> SampleBlocks:
    """About ``n`` surface samples of ``body`` in blocks of ``block_size`` that move together.

    Samples are drawn per triangle by area. Bones that always move together
    (:func:`rigid_groups`) are pooled; group ``g`` gets
    ``max(1, round(n·A_g^a / (Σ A^a · k)))`` blocks (``A_g`` its surface area,
    ``a = area_power``), formed by principal-axis bisection of (position,
    5 cm × skin weights) into compact blocks. With ``skinning`` each block
    moves with the blend of its ``n_mix`` largest mean group weights (Eq. 2.60),
    else rigidly with its group (Eq. 2.50). Sample weights: equal, or the
    share of the area each sample stands for (``area_weighted``).

    The defaults (``a = ½``, equal weights) give hands, feet and forearms
    relatively more samples than their area: a 5 cm move of a fingertip or toe
    changes the silhouette of a small part only, and area weighting would
    drown it in the torso's samples.
    """
    if n < 1 or block_size < 1:
        raise ShapeError(f"n and block_size must be ≥ 1, got {n}, {block_size}")
    if not isinstance(generator, torch.Generator):
        generator = torch.Generator().manual_seed(0 if generator is None else int(generator))
    V = body.vertices.detach().cpu().double()
    faces = body.faces.cpu()
    nb = body.skeleton.n_bones
    group = torch.tensor(rigid_groups(body.skeleton))
    onehot = torch.zeros(nb, nb, dtype=torch.float64)
    onehot[torch.arange(nb), group] = 1
    W = body.skin_weights.detach().cpu().double() @ onehot            # weights per group
    fg = group[body.face_bone.cpu()]
    tri = V[faces]
    area = 0.5 * torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1).norm(dim=-1)
    A = torch.zeros(nb, dtype=area.dtype).index_add_(0, fg, area)
    k = int(block_size)
    groups = []
    share = A ** area_power / (A ** area_power).sum()
    for g in torch.nonzero(A > 0).squeeze(1).tolist():
        m = max(1, int(round(float(share[g]) * n / k)))
        fi = torch.multinomial(torch.where(fg == g, area, 0.0), m * k, replacement=True,
                               generator=generator)
        r = torch.rand(m * k, 2, generator=generator, dtype=torch.float64)
        s = r[:, 0].sqrt()
        bary = torch.stack([1 - s, s * (1 - r[:, 1]), s * r[:, 1]], -1)
        pts = (bary[..., None] * tri[fi]).sum(1)
        bw = (bary[..., None] * W[faces[fi]]).sum(1) if skinning else onehot[g].expand(m * k, nb)
        wt = torch.full((k,), float(A[g] / A.sum()) / (m * k) if area_weighted else 1.0,
                        dtype=torch.float64)
        for idx in _split(torch.cat([pts, 0.05 * bw], 1), m, k):
            groups.append((pts[idx], wt, bw[idx]))
    return _assemble(groups, n_mix if skinning else 1, body.vertices.dtype, nb)


def blocks_from_samples(points: torch.Tensor, bone_index: torch.Tensor, n_bones: int,
                        block_size: int = 20) -> SampleBlocks:
    """Rigid blocks of given rest-pose samples ``points (N, 3)`` on bones ``bone_index (N,)``.

    Each bone's samples are split into ``ceil(N_b / k)`` compact blocks; the
    last one is padded with repeats of weight 0. All real samples weigh ``1/N``.
    """
    if points.dim() != 2 or points.shape[1] != 3 or bone_index.shape != points.shape[:1]:
        raise ShapeError(f"points must be (N, 3) with bone_index (N,), got {tuple(points.shape)} "
                         f"and {tuple(bone_index.shape)}")
    k = int(block_size)
    p = points.detach().cpu().double()
    groups = []
    for b in torch.unique(bone_index.cpu()).tolist():
        q = p[bone_index.cpu() == b]
        m = -(-q.shape[0] // k)
        w = torch.zeros(m * k, dtype=torch.float64)
        w[:q.shape[0]] = 1.0
        pad = torch.arange(m * k) % q.shape[0]
        qq = q[pad]
        bw = torch.zeros(m * k, n_bones, dtype=torch.float64)
        bw[:, b] = 1
        for idx in _split(qq + 1e-9 * torch.arange(m * k)[:, None], m, k):
            groups.append((qq[idx], w[idx], bw[idx]))
    return _assemble(groups, 1, points.dtype if points.is_floating_point() else torch.float32,
                     n_bones)


# --------------------------------------------------------------------------- per-frame maps
