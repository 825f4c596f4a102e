"""Pose proposals conditioned on inferred posebits (§6.3.3, Eq. 6.4–6.6).

The proposal distribution ``Q(x|r) = Σ_a p(x|a) p(a|r)`` (Eq. 6.4) keeps the
top ``N`` posebytes of the classifier and weighs them by a softmax of their
scores with temperature ``τ`` (Eq. 6.5); each class ``a_n`` is represented by
its ``K`` code poses (k-medoids of the MoCap class, equally probable), so that
``Q(x|r) = {w_{k,a_n}, x_{k,a_n}}`` with ``w_{k,a_n} = π_{a_n} / K`` (Eq. 6.6).
Defaults follow §6.7.3: ``N = 4``, ``K = 10``, ``τ = 0.5``.

Two cases the thesis does not meet are handled here: a class with fewer than
``K`` poses keeps all of them, each with weight ``π_n / K_n`` (slots beyond
``K_n`` repeat its first code pose with weight 0); a posebyte with no pose in
the database is replaced by the present class nearest in Hamming distance
(ties: the larger class).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..errors import ShapeError
from .database import ClassMedoids, MoCapDatabase, pack_bits, unpack_bits
from .definitions import Posebit


@dataclass
class Proposals:
    """Weighted pose proposals ``Q(x|r)`` (Eq. 6.6) for a batch of images.

    Attributes:
        poses: ``(B, N·K, D)`` candidate pose vectors (thesis31 template, normalised §6.5).
        joints: ``(B, N·K, J, 3)`` their joint positions (m).
        weights: ``(B, N·K)`` weights ``w_{k,a_n}``; each row sums to 1.
        index: ``(B, N·K)`` database index of each candidate.
        component: ``(B, N·K)`` mixture component ``n`` of each candidate.
        posebytes: ``(B, N)`` int64 posebyte index used for each component (after the
            empty-class fallback).
        pi: ``(B, N)`` mixture weights ``π_{a_n}`` (Eq. 6.5).
    """

    poses: torch.Tensor
    joints: torch.Tensor
    weights: torch.Tensor
    index: torch.Tensor
    component: torch.Tensor
    posebytes: torch.Tensor
    pi: torch.Tensor


def mixture_weights(scores: torch.Tensor, tau: float = 0.5) -> torch.Tensor:
    """``π_i = exp(G_i/τ) / Σ_j exp(G_j/τ)`` over the last dim of ``scores`` ``(..., N)`` (Eq. 6.5)."""
    if not tau > 0:
        raise ShapeError(f"temperature tau must be positive, got {tau}")
    return torch.softmax(scores / tau, dim=-1)


def nearest_present(posebytes: torch.Tensor, medoids: ClassMedoids) -> torch.Tensor:
    """Row of :attr:`ClassMedoids.classes` for each posebyte ``(...)``: the class itself when
    present, else the present class at the smallest Hamming distance (ties: the larger class)."""
    rows = medoids.rows(posebytes)
    missing = rows < 0
    if missing.any():
        m = len(medoids.posebits)
        want = unpack_bits(posebytes[missing], m)  # (q, m)
        have = unpack_bits(medoids.classes.to(posebytes.device), m)  # (C, m)
        ham = (want[:, None, :] != have[None, :, :]).sum(-1).double()  # (q, C)
        size = medoids.sizes.to(ham.device).double()
        ham = ham - size[None, :] / (size.max() + 1)  # break ties towards larger classes
        rows = rows.clone()
        rows[missing] = ham.argmin(-1)
    return rows


def proposals(labelings: torch.Tensor, scores: torch.Tensor, database: MoCapDatabase,
              posebits: Sequence[Posebit], N: int = 4, K: int = 10, tau: float = 0.5,
              medoids: ClassMedoids | None = None) -> Proposals:
    """Proposal distribution ``Q(x|r)`` from the classifier's top posebytes (Eq. 6.4–6.6).

    Args:
        labelings: ``(B, n, m)`` bool posebytes ranked best first, as returned by
            ``StructuredSVM.top_k(features, n)`` (``n ≥ N``; the first ``N`` are used).
        scores: ``(B, n)`` their scores ``G(a, r)``.
        database: the MoCap database of the code poses.
        posebits: the ``m`` posebits of the classifier, in its bit order.
        N: number of mixture components (top posebytes).
        K: code poses per class (k-medoids, :meth:`MoCapDatabase.class_medoids`).
        tau: softmax temperature τ (Eq. 6.5).
        medoids: precomputed :class:`ClassMedoids` (default: computed and cached by the
            database).

    Returns:
        :class:`Proposals` with ``N·K`` weighted candidates per image.
    """
    if labelings.dim() != 3 or labelings.shape[-1] != len(posebits):
        raise ShapeError(f"labelings must have shape (B, n, {len(posebits)}), "
                         f"got {tuple(labelings.shape)}")
    B, n, _ = labelings.shape
    if scores.shape != (B, n):
        raise ShapeError(f"scores must have shape ({B}, {n}), got {tuple(scores.shape)}")
    if not 1 <= N <= n:
        raise ShapeError(f"N must be in [1, {n}] (the number of ranked posebytes), got {N}")
    med = medoids if medoids is not None else database.class_medoids(posebits, K)
    if tuple(med.posebits) != tuple(posebits):
        raise ShapeError("medoids were computed for other posebits")
    K = med.K
    pi = mixture_weights(scores[:, :N].double(), tau)  # (B, N)
    codes = pack_bits(labelings[:, :N].bool())  # (B, N)
    rows = nearest_present(codes, med).cpu()  # (B, N)
    idx = med.medoids[rows]  # (B, N, K)
    cnt = med.counts[rows]  # (B, N)
    valid = idx >= 0
    idx = torch.where(valid, idx, idx[..., :1])
    w = torch.where(valid, pi.cpu()[..., None] / cnt[..., None].double(), torch.zeros(()).double())
    flat = idx.reshape(B, N * K)
    comp = torch.arange(N).repeat_interleave(K).expand(B, N * K)
    dev = labelings.device
    return Proposals(
        poses=database.poses[flat].to(dev), joints=database.joints[flat].to(dev),
        weights=w.reshape(B, N * K).to(dev, database.poses.dtype), index=flat.to(dev),
        component=comp.to(dev), posebytes=med.classes[rows].to(dev), pi=pi.to(dev))


def sample(prop: Proposals, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Monte Carlo samples from ``Q(x|r)`` (§6.3.3, "Sampling"): ``(B, n)`` candidate indices
    into ``prop.poses`` drawn with replacement by :attr:`Proposals.weights`."""
    return torch.multinomial(prop.weights.double().cpu(), n, replacement=True,
                             generator=generator).to(prop.weights.device)
