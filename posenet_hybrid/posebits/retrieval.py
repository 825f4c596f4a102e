"""Semantic image retrieval by posebytes (§6.8 "Image Retrieval", Fig. 6.15).

"Here we retrieve images with posebyte annotations that match any of the top 2
ranked posebytes given by our model": the classifier ranks the posebytes of
a query image; database images (annotated or predicted posebits) whose
posebyte equals one of the top ``n_top`` are returned, those matching the best
ranked posebyte first, in database order within one posebyte.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import ShapeError
from .database import pack_bits


@dataclass
class Retrieval:
    """Result of :func:`retrieve`.

    Attributes:
        index: ``(B, k)`` database indices, ``−1`` where fewer than ``k`` images match.
        mask: ``(B, k)`` bool, true for real matches.
        rank: ``(B, k)`` which of the top posebytes each match has (0 = best), ``−1`` padding.
        posebytes: ``(B, n_top)`` int64 the top posebyte indices of each query.
        n_matches: ``(B,)`` total number of matching database images.
    """

    index: torch.Tensor
    mask: torch.Tensor
    rank: torch.Tensor
    posebytes: torch.Tensor
    n_matches: torch.Tensor


def top_posebytes(query_scores, n_top: int, m: int) -> torch.Tensor:
    """``(B, n_top)`` posebyte indices ``Σ_i a_i 2^i`` of the best ranked posebytes.

    ``query_scores`` is either ``(B, 2^m)`` scores of every posebyte (column = posebyte
    index, as ``StructuredSVM.decision_scores``) or the ``(labelings (B, n, m), scores (B, n))``
    pair of ``StructuredSVM.top_k``.
    """
    if isinstance(query_scores, tuple | list):
        lab, sc = query_scores
        if lab.dim() != 3 or lab.shape[-1] != m or sc.shape != lab.shape[:2]:
            raise ShapeError(f"top_k output must be ((B, n, {m}), (B, n)), got "
                             f"{tuple(lab.shape)}, {tuple(sc.shape)}")
        if lab.shape[1] < n_top:
            raise ShapeError(f"need at least {n_top} ranked posebytes, got {lab.shape[1]}")
        order = sc.argsort(dim=-1, descending=True, stable=True)[:, :n_top]
        return pack_bits(torch.gather(lab.bool(), 1, order[..., None].expand(-1, -1, m)))
    s = query_scores
    if s.dim() != 2 or s.shape[1] != 2 ** m:
        raise ShapeError(f"query_scores must have shape (B, {2 ** m}), got {tuple(s.shape)}")
    if n_top > s.shape[1]:
        raise ShapeError(f"n_top = {n_top} exceeds the {s.shape[1]} posebytes")
    return s.argsort(dim=-1, descending=True, stable=True)[:, :n_top]


def retrieve(query_scores, database_labels: torch.Tensor, k: int, n_top: int = 2) -> Retrieval:
    """Database images whose posebyte is one of the query's top ``n_top`` (Fig. 6.15).

    Args:
        query_scores: ``(B, 2^m)`` posebyte scores or a ``StructuredSVM.top_k`` pair (see
            :func:`top_posebytes`).
        database_labels: ``(N, m)`` bool posebits of the database images (annotated or
            predicted).
        k: images returned per query.
        n_top: how many top-ranked posebytes to match (2 in the thesis).

    Returns:
        :class:`Retrieval`; matches of the best posebyte come first, then the next, each in
        database order.
    """
    if database_labels.dim() != 2:
        raise ShapeError(f"database_labels must have shape (N, m), got {tuple(database_labels.shape)}")
    if k < 1 or n_top < 1:
        raise ShapeError(f"k and n_top must be ≥ 1, got {k}, {n_top}")
    N, m = database_labels.shape
    top = top_posebytes(query_scores, n_top, m)  # (B, n_top)
    dev = top.device
    codes = pack_bits(database_labels.bool()).to(dev)  # (N,)
    hit = codes[None, None, :] == top[:, :, None]  # (B, n_top, N)
    # rank of the matched posebyte (n_top if none); duplicates in top keep the first rank
    r = torch.where(hit, torch.arange(n_top, device=dev)[None, :, None], n_top).amin(1)  # (B, N)
    key = r * (N + 1) + torch.arange(N, device=dev)[None, :]
    kk = min(k, N)
    order = key.argsort(dim=-1, stable=True)[:, :kk]
    rank = torch.gather(r, 1, order)
    mask = rank < n_top
    B = top.shape[0]
    index = torch.full((B, k), -1, dtype=torch.long, device=dev)
    ranks = torch.full((B, k), -1, dtype=torch.long, device=dev)
    index[:, :kk] = torch.where(mask, order, -1)
    ranks[:, :kk] = torch.where(mask, rank, -1)
    full_mask = torch.zeros(B, k, dtype=torch.bool, device=dev)
    full_mask[:, :kk] = mask
    return Retrieval(index, full_mask, ranks, top, (r < n_top).sum(-1))
