"""Tables of the compiled silhouette cost (``torch.ops.posenet_hybrid_silhouette_cost.silhouette_terms``).

The C++ op (``posenet_hybrid/_ext/silhouette_cost.cpp``, built by
:func:`posenet_hybrid._ext.load`) evaluates
:meth:`~posenet_hybrid.observations.likelihoods.SilhouetteCost.terms` for all
particles in one call, parallel over particles: forward kinematics, block
transforms, linearised projection, code-map lookups and the occupancy term.
These helpers flatten the cost's kinematic chain, sample blocks and per-frame
maps into the plain contiguous CPU tensors the op reads (geometry in float64,
the code map in the cost's dtype). The eager torch path stays the reference;
``tests/observations/test_silhouette_cost_compiled.py`` checks both agree.
"""

from __future__ import annotations

import torch

from ..body.kinematics import KinematicChain
from .blocks import SampleBlocks

__all__ = ["kinematic_tables", "block_tables", "map_tables", "silhouette_terms"]


def kinematic_tables(chain: KinematicChain) -> dict[str, torch.Tensor]:
    """The chain's forward kinematics as flat tables (the same tree levels and DoF order as
    :meth:`~posenet_hybrid.body.kinematics.KinematicChain.bone_frames_batch_last`).

    Moving joints (root and joints with DoFs) come in tree-level order; per joint its DoFs in
    product order (``-1`` padding), the index of its parent in that order (``-1``: root), and
    its offset from the parent (root: its rest position). Per bone the level-order index of
    its anchor joint, the anchor offset and its joint's rest position (metres).
    """
    sk = chain.skeleton
    moving = chain._moving.tolist()
    pos_of = {j: k for k, j in enumerate(moving)}
    per_joint: list[list[int]] = [[] for _ in moving]
    for i, d in enumerate(sk.dofs):
        per_joint[pos_of[d.joint]].append(i)
    order = torch.cat([getattr(chain, f"_level{d}") for d in range(chain._n_levels)]).tolist()
    where = {k: i for i, k in enumerate(order)}
    width = max([len(p) for p in per_joint] + [1])
    dofs = torch.full((len(order), width), -1, dtype=torch.long)
    parent = torch.full((len(order),), -1, dtype=torch.long)
    offset = chain.offsets.detach().cpu().double()[order].clone()
    for i, k in enumerate(order):
        dofs[i, :len(per_joint[k])] = torch.tensor(per_joint[k], dtype=torch.long)
        if chain._mparent[k] >= 0:
            parent[i] = where[chain._mparent[k]]
        else:
            offset[i] = chain.rest[0].detach().cpu().double()
    n = sk.n_dofs
    f = lambda t: t.detach().cpu().double().contiguous()          # noqa: E731
    return {"dof_K": f(chain.K).reshape(n, 3, 3), "dof_K2": f(chain.K2).reshape(n, 3, 3),
            "joint_dofs": dofs, "joint_parent": parent, "joint_offset": offset.contiguous(),
            "bone_anchor": chain._bone_level_pos.cpu().long().contiguous(),
            "bone_offset": f(chain._bone_anchor_offset),
            "bone_rest": f(chain.rest.index_select(0, chain.bone_joints))}


def block_tables(blocks: SampleBlocks) -> dict[str, torch.Tensor] | None:
    """Blocks as the op reads them, or ``None`` when an offset is not homogeneous (4th
    coordinate ≠ 1; the op assumes it is, as :func:`~.blocks.make_sample_blocks` and
    :func:`~.blocks.blocks_from_samples` build them).

    ``block_bones / block_blend (nblk, m)``: the non-zero blend weights of each block
    (``-1`` padding); ``block_center (nblk, 3)``; ``block_offsets (nblk, 3, k')`` (x, y, z rows)
    and ``sample_w (nblk, k')``, ``k`` samples padded to ``k'`` (a multiple of 4) with samples
    of weight 0 at the block centre, after the splatted ones.
    """
    off = blocks.offsets.detach().cpu().double()
    if not bool((off[..., 3] == 1).all()):
        return None
    blend = blocks.blend.detach().cpu().double()
    nnz = (blend != 0).sum(1)
    m = max(1, int(nnz.max()))
    bones = torch.full((blend.shape[0], m), -1, dtype=torch.long)
    weights = torch.zeros(blend.shape[0], m, dtype=torch.float64)
    for j in range(blend.shape[0]):
        idx = torch.nonzero(blend[j]).squeeze(1)
        bones[j, :len(idx)], weights[j, :len(idx)] = idx, blend[j, idx]
    nblk, k = off.shape[:2]
    kp = -(-k // 4) * 4                  # padded to whole 4-lane vectors: weight 0, at the centre
    off3 = torch.zeros(nblk, kp, 3, dtype=torch.float64)
    off3[:, :k] = off[..., :3]
    w = torch.zeros(nblk, kp, dtype=torch.float64)
    w[:, :k] = blocks.weights.detach().cpu().double().reshape(nblk, k)
    return {"block_bones": bones, "block_blend": weights,
            "block_center": blocks.centers.detach().cpu().double()[:, :3].contiguous(),
            "block_offsets": off3.permute(0, 2, 1).contiguous(), "sample_w": w}


def map_tables(code: torch.Tensor, obs: torch.Tensor, obs_w: torch.Tensor,
               grid_shape: tuple[int, int]) -> dict:
    """Per-frame tables: the code map ``(C, Hr, Wr)`` (cell id + ½·distance, the cost's
    dtype), a lookup from the code's cell ids to bits of the op's per-camera occupancy
    bitmap (the cost's ``Hc × Wc`` cells, rows of ``⌈Wc/64⌉`` 64-bit words; the code's
    border ring, never looked up, maps to the nearest inner cell), the observed cells
    ``(C, M)`` as bits of that bitmap and their weights ``(C, M)``."""
    C = code.shape[0]
    Hc, Wc = grid_shape
    words = -(-Wc // 64)
    cy = torch.arange(Hc + 2).clamp(1, Hc) - 1
    cx = torch.arange(Wc + 2).clamp(1, Wc) - 1
    lut = (cy[:, None] * (64 * words) + cx[None, :]).reshape(-1).repeat(C).to(torch.int32)
    return {"code": code.detach().cpu().reshape(C, *code.shape[-2:]).contiguous(),
            "cell_lut": lut.contiguous(),
            "obs_cells": lut[obs.cpu()].reshape(C, -1).contiguous(),
            "obs_w": obs_w.detach().cpu().double().reshape(C, -1).contiguous(),
            "grid_h": Hc, "grid_w": Wc}


_ARGS = ("dof_K", "dof_K2", "joint_dofs", "joint_parent", "joint_offset", "bone_anchor",
         "bone_offset", "bone_rest", "block_bones", "block_blend", "block_center",
         "block_offsets", "sample_w", "proj", "code", "cell_lut", "obs_cells", "obs_w")


def silhouette_terms(op, x: torch.Tensor, tables: dict, splat: int, levels: int
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the compiled op on poses ``x (B, D)`` (CPU, the code map's dtype) with the tables
    of :func:`kinematic_tables`, :func:`block_tables`, :func:`map_tables` and ``proj
    (C, 3, 4)`` float64: ``(model→image (B, C), image→model (B, C))``."""
    return op(x.contiguous(), *(tables[a] for a in _ARGS), int(tables["grid_h"]),
              int(tables["grid_w"]), int(splat), int(levels))
