"""Pose proposals conditioned on inferred posebits (§6.3.3, Eq. 6.4–6.6).

The proposal distribution ``Q(x|r) = Σ_a p(x|a) p(a|r)`` (Eq. 6.4) keeps the
top ``N`` posebytes of the classifier and weighs them by a softmax of their
scores with temperature ``τ`` (Eq. 6.5); each class ``a_n`` is represented by
its ``K`` code poses (k-medoids of the MoCap class, equally probable), so that
``Q(x|r) = {w_{k,a_n}, x_{k,a_n}}`` with ``w_{k,a_n} = π_{a_n} / K`` (Eq. 6.6).
Defaults follow §6.7.3: ``N = 4``, ``K = 10``, ``τ = 0.5``.

:func:`soft_proposals` (the default of ``scripts/eval_posebits.py``, issue 15) drops the hard
gate: every database pose is weighed by the probability of its own posebits,
``Q(x|r) ∝ Π_i p(a_i(x) | r)`` with ``p(a_i = 1 | r)`` from the classifier (:func:`soft_prior`),
so a pose whose posebyte the classifier ranks low but not impossible keeps a weight, and
no class can be empty. The search then evaluates a budget of ``M`` of them, drawn from ``Q``
without replacement (Gumbel top-``M``), each with its weight ``Q(x|r)``: the estimate is the
MAP ``argmax p(z|x) Q(x|r)`` over those. With ``p ∈ {0, 1}`` ``Q`` is uniform on the poses of
the one posebyte the classifier names — the gate of Eq. 6.4 with ``N = 1`` and every class
member a code pose.

Two cases the thesis does not meet are handled here: a class with fewer than
``K`` poses keeps all of them, each with weight ``π_n / K_n`` (slots beyond
``K_n`` repeat its first code pose with weight 0); a posebyte with no pose in
the database is replaced by the present class nearest in Hamming distance
(ties: the larger class).
"""

from __future__ import annotations

import math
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


def soft_prior(prob: torch.Tensor, bits: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """``(B, N)`` log ``Q(x_n | r) = Σ_i log p(a_i(x_n) | r) − log Σ_n (…)`` over the database.

    Args:
        prob: ``(B, m)`` probability that each posebit is true in each image.
        bits: ``(N, m)`` bool posebits of the database poses (:meth:`MoCapDatabase.posebits`).
        eps: ``p`` is clamped to ``[eps, 1 − eps]`` (finite at ``p = 0`` or ``1``).

    Returns:
        Log-weights normalised over the ``N`` poses of every row (``logsumexp = 0``).
    """
    if prob.dim() != 2 or bits.dim() != 2 or prob.shape[1] != bits.shape[1]:
        raise ShapeError(f"prob (B, m) and bits (N, m) must share m, got {tuple(prob.shape)} and "
                         f"{tuple(bits.shape)}")
    p = prob.double().clamp(eps, 1 - eps)
    b = bits.to(p.device, torch.float64)
    logq = p.log() @ b.T + (1 - p).log() @ (1 - b).T  # (B, N)
    return logq - torch.logsumexp(logq, dim=1, keepdim=True)


def soft_proposals(prob: torch.Tensor, database: MoCapDatabase, posebits: Sequence[Posebit],
                   M: int = 40, seed: int = 0, bits: torch.Tensor | None = None,
                   eps: float = 1e-6) -> Proposals:
    """``M`` weighted candidates from the soft prior over the whole database (see the module
    docstring): ``M`` poses drawn from ``Q(x|r)`` without replacement by the Gumbel top-``M``
    trick (``torch.Generator().manual_seed(seed)``; one Gumbel noise row for all images, so an
    image's candidates depend on its probabilities and the seed only, not on its position in a
    batch), weights ``Q(x|r)`` renormalised over them.

    Args:
        prob: ``(B, m)`` probability that each posebit is true (e.g. Platt-scaled SVM margins).
        database: the MoCap database.
        posebits: the ``m`` posebits, in the columns' order (body posebits: camera posebits
            depend on the yaw and weigh the estimator's hypotheses instead).
        M: candidates per image (the budget), ``≤ len(database)``.
        seed: seed of the Gumbel noise.
        bits: optional precomputed ``(N, m)`` posebits of the database.
        eps: probability floor of :func:`soft_prior`.

    Returns:
        :class:`Proposals` with one component per image (``component`` 0, ``posebytes`` the
        most probable posebyte ``p > 0.5``, ``pi`` 1).
    """
    if prob.dim() != 2 or prob.shape[1] != len(posebits):
        raise ShapeError(f"prob must have shape (B, {len(posebits)}), got {tuple(prob.shape)}")
    N = len(database)
    if not 1 <= M <= N:
        raise ShapeError(f"M must be in [1, {N}] (the database size), got {M}")
    B, dev = prob.shape[0], prob.device
    b = database.posebits(posebits) if bits is None else bits
    if len(posebits) == 0:
        logq = torch.full((B, N), -math.log(N), dtype=torch.float64)
    else:
        logq = soft_prior(prob.cpu(), b.cpu(), eps)
    g = torch.Generator().manual_seed(int(seed))
    # one noise row shared by every image: an image's candidates do not depend on its batch
    u = torch.rand(1, N, generator=g, dtype=torch.float64).clamp(1e-300, 1.0).expand(B, N)
    idx = (logq - torch.log(-torch.log(u))).topk(M, dim=1).indices  # Gumbel top-M
    lw = logq.gather(1, idx)
    w = torch.softmax(lw, dim=1)
    return Proposals(
        poses=database.poses[idx].to(dev), joints=database.joints[idx].to(dev),
        weights=w.to(dev, database.poses.dtype), index=idx.to(dev),
        component=torch.zeros(B, M, dtype=torch.long, device=dev),
        posebytes=pack_bits(prob > 0.5)[:, None] if len(posebits) else torch.zeros(B, 1, dtype=torch.long),
        pi=torch.ones(B, 1, dtype=torch.float64, device=dev))


def sample(prop: Proposals, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Monte Carlo samples from ``Q(x|r)`` (§6.3.3, "Sampling"): ``(B, n)`` candidate indices
    into ``prop.poses`` drawn with replacement by :attr:`Proposals.weights`."""
    return torch.multinomial(prop.weights.double().cpu(), n, replacement=True,
                             generator=generator).to(prop.weights.device)
