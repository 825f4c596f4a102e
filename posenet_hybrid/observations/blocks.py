"""Surface-sample blocks for the silhouette cost (§2.4.1, §5.4.4).

Samples are grouped in blocks of about 20 points; each block moves with its
bones (linear blend skinning, Eq. 2.60, or rigidly, Eq. 2.50), whose transforms
come from :meth:`~posenet_hybrid.body.kinematics.KinematicChain.bone_transforms_batch_last`.
Used by :class:`~posenet_hybrid.observations.likelihoods.SilhouetteCost`.
"""

from __future__ import annotations

import torch
from torch import nn

from ..body.mesh import BodyMesh
from ..body.skeleton import Skeleton
from ..errors import ShapeError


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
    """Per bone, the bone of its joint's rigid anchor (:attr:`Skeleton.rigid_anchors`: the first
    joint up the tree with a DoF, or the root).

    Bones of one group always move together (a joint without DoFs is rigid).
    """
    return [skeleton.joint_bone[skeleton.rigid_anchors[j]] for j in skeleton.bone_joints]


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
