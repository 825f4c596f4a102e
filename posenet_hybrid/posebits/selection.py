"""Greedy forward selection of posebits by mixed information gain (§6.3.4, §6.7.2, Eq. 6.7–6.11),
or by the pipeline's own 3D error (:func:`select_by_error`, issue 15).

At level ``i`` the chosen posebits split the poses into posebyte classes and the
next posebit maximises ``I_i = I_i^C + µ I_i^R`` (Eq. 6.7):

* clustering gain ``I_i^C = H_{i−1} − H_i`` (Eq. 6.8) with the expected class
  "entropy" ``H_i = Σ_c |S_c|/|S| H(S_c)`` (Eq. 6.9) replaced, as in §6.7.2, by
  the cluster variance ``H(S_c) = mean_{x∈S_c} ‖x − μ_c‖²`` of the poses
  (flattened normalised joint positions, m²). We report it relative to the
  root variance ``H_0`` so that ``I^C`` is dimensionless (a rescaling of µ).
* reliability gain ``I_i^R = D_{i−1} − D_i`` (Eq. 6.10) with
  ``D_i = KL(Q_opt ‖ Q)`` (Eq. 6.11) for one-component mixtures (footnote of
  §6.3.4): ``Q_opt(x) = p(x | a)`` at the true posebyte ``a`` of a labelled pose
  and ``Q(x) = p(x | â)`` at the classifier's posebyte ``â``. Class densities
  ``p(x | c)`` are isotropic Gaussians at the class mean of the unlabelled set
  with one shared variance, the root variance per coordinate ``H_0 / F`` (a
  class without poses falls back to the root mean). A per-class variance would
  make tight, well separated classes punish every error without bound and let
  an uninformative bit (whose errors cost nothing) beat an informative one;
  with the shared variance a misclassified pose costs its squared distance to
  the wrong class mean relative to the spread of all poses — errors far from
  the class border cost more (Fig. 6.6). The labelled poses are samples of
  ``Q_opt``, so the KL is estimated by the Monte Carlo mean
  ``D = mean_i log p(x_i|a_i) / p(x_i|â_i)`` (Eq. 6.11's weights ``p(x_i|a_i)``
  are the sampling density itself), in nats per coordinate.

The classifier is not retrained per candidate (§6.7.2): each candidate posebit
brings a precomputed reliability — an accuracy or a 2×2 confusion matrix —
from which the predicted bits ``â`` of the labelled poses are drawn once with
a seeded generator (common random numbers for every candidate and level).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..errors import ShapeError


@dataclass
class SelectionResult:
    """Ranked posebits and the gain curve of :func:`select_posebits`.

    Attributes:
        order: pool indices of the selected posebits, best first.
        names: their names (when names were given).
        gain: ``(n,)`` mixed gain ``I_i = I_i^C + µ I_i^R`` of each step (Eq. 6.7).
        clustering_gain: ``(n,)`` ``I_i^C / H_0`` (Eq. 6.8).
        reliability_gain: ``(n,)`` ``I_i^R`` (Eq. 6.10), nats per coordinate.
        variance: ``(n + 1,)`` expected cluster variance ``H_i`` (m²), ``H_0`` first (Eq. 6.9).
        kl: ``(n + 1,)`` ``D_i`` (nats per coordinate), ``D_0 = 0``.
    """

    order: list[int]
    names: list[str]
    gain: torch.Tensor
    clustering_gain: torch.Tensor
    reliability_gain: torch.Tensor
    variance: torch.Tensor
    kl: torch.Tensor


def confusion_from_reliability(reliability: torch.Tensor, M: int) -> torch.Tensor:
    """``(M, 2, 2)`` confusion matrices ``P(predicted = v | true = u)`` (row ``u``).

    Args:
        reliability: ``(M,)`` accuracies in ``[0, 1]`` (symmetric errors) or ``(M, 2, 2)``
            confusion matrices (counts or probabilities; each row is normalised).
    """
    r = torch.as_tensor(reliability, dtype=torch.float64)
    if r.shape == (M,):
        if ((r < 0) | (r > 1)).any():
            raise ShapeError("accuracies must lie in [0, 1]")
        return torch.stack([torch.stack([r, 1 - r], -1), torch.stack([1 - r, r], -1)], 1)
    if r.shape == (M, 2, 2):
        if (r < 0).any():
            raise ShapeError("confusion matrices must be non-negative")
        s = r.sum(-1, keepdim=True)
        if (s <= 0).any():
            raise ShapeError("every confusion-matrix row needs a positive total")
        return r / s
    raise ShapeError(f"reliability must have shape ({M},) or ({M}, 2, 2), got {tuple(r.shape)}")


def simulate_predictions(bits: torch.Tensor, confusion: torch.Tensor,
                         generator: torch.Generator) -> torch.Tensor:
    """Classifier outputs ``(N, M)`` bool drawn bit-wise from ``confusion`` ``(M, 2, 2)``."""
    p_true = confusion[torch.arange(bits.shape[1])[None, :], bits.long(), 1]  # P(â = 1 | a)
    u = torch.rand(bits.shape, generator=generator, dtype=torch.float64)
    return u < p_true


def _compact(*codes: torch.Tensor) -> list[torch.Tensor]:
    """Relabel int64 codes of several arrays jointly to ``0 … C−1``."""
    _, inv = torch.unique(torch.cat(codes), return_inverse=True)
    return list(inv.split([c.numel() for c in codes]))


def _class_stats(X: torch.Tensor, ids: torch.Tensor, G: int):
    """Counts ``(G,)``, means ``(G, F)`` and within-class sums of squares ``(G,)``."""
    F = X.shape[1]
    n = torch.zeros(G, dtype=X.dtype).index_add_(0, ids, torch.ones_like(ids, dtype=X.dtype))
    s1 = torch.zeros(G, F, dtype=X.dtype).index_add_(0, ids, X)
    s2 = torch.zeros(G, dtype=X.dtype).index_add_(0, ids, (X * X).sum(1))
    mean = s1 / n.clamp_min(1)[:, None]
    ss = (s2 - (s1 * mean).sum(1)).clamp_min(0)
    return n, mean, ss


def cluster_variance(X: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
    """Expected cluster variance ``Σ_c |S_c|/|S| · mean_{x∈S_c} ‖x − μ_c‖²`` (Eq. 6.9, §6.7.2).

    Args:
        X: ``(N, F)`` pose features.
        ids: ``(N,)`` int64 class of each pose.
    """
    (ids,) = _compact(ids)
    _, _, ss = _class_stats(X.double(), ids, int(ids.max()) + 1)
    return ss.sum() / X.shape[0]


def _summed_sq_distance(XL, sqL, ids, mean, F):
    """``Σ_i ‖x_i − μ_{c_i}‖²`` from per-class sums of the points (no per-point gather):
    ``Σ_{i∈c} ‖x_i − μ_c‖² = Σ‖x_i‖² − 2 μ_c·Σx_i + n_c ‖μ_c‖²``."""
    G = mean.shape[0]
    n = torch.zeros(G, dtype=XL.dtype).index_add_(0, ids, torch.ones_like(sqL))
    s1 = torch.zeros(G, F, dtype=XL.dtype).index_add_(0, ids, XL)
    s2 = torch.zeros(G, dtype=XL.dtype).index_add_(0, ids, sqL)
    return (s2 - 2 * (s1 * mean).sum(1) + n * (mean * mean).sum(1)).sum()


def select_posebits(bits: torch.Tensor, poses: torch.Tensor, reliability: torch.Tensor,
                    n_select: int = 10, mu: float = 1.0, seed: int = 0,
                    labelled: tuple[torch.Tensor, torch.Tensor] | None = None,
                    n_draws: int = 1, names: Sequence[str] | None = None) -> SelectionResult:
    """Rank posebits greedily by ``I = I^C + µ I^R`` (Eq. 6.7–6.11; see the module docstring).

    Args:
        bits: ``(N, M)`` bool posebits of the unlabelled poses ``U`` (e.g.
            ``MoCapDatabase.posebits(pool)``).
        poses: ``(N, J, 3)`` normalised joint positions of ``U`` (or ``(N, F)`` features).
        reliability: per candidate ``(M,)`` classifier accuracies or ``(M, 2, 2)`` confusion
            matrices ``P(predicted | true)`` (rows: true false/true).
        n_select: how many posebits to retain (``≤ M``).
        mu: weight µ of the reliability gain (the thesis gives no value; with µ = 1 and
            accuracies 0.8 the THESIS_POOL ranking on the CMU + DeepMimic database shares
            8 of its top 10 with Fig. 6.11).
        seed: seed of the simulated classifier outputs.
        labelled: optional ``(bits_L (N_L, M), poses_L)`` labelled set ``L`` for the KL term
            (default: ``U`` itself).
        n_draws: simulated classifier outputs per labelled pose.
        names: optional ``M`` posebit names for the result.

    Returns:
        :class:`SelectionResult`.
    """
    if bits.dim() != 2:
        raise ShapeError(f"bits must have shape (N, M), got {tuple(bits.shape)}")
    N, M = bits.shape
    X = poses.reshape(poses.shape[0], -1).double()
    if X.shape[0] != N:
        raise ShapeError(f"poses has {X.shape[0]} rows, bits {N}")
    if not 1 <= n_select <= M:
        raise ShapeError(f"n_select must be in [1, {M}], got {n_select}")
    if names is not None and len(names) != M:
        raise ShapeError(f"{len(names)} names for {M} posebits")
    conf = confusion_from_reliability(reliability, M)
    bL, XL = (bits, X) if labelled is None else labelled
    XL = XL.reshape(XL.shape[0], -1).double()
    if bL.shape[1:] != (M,) or XL.shape != (bL.shape[0], X.shape[1]):
        raise ShapeError("labelled set must be (bits (N_L, M), poses with the features of U)")
    gen = torch.Generator().manual_seed(int(seed))
    bL = bL.bool().repeat(n_draws, 1)
    XL = XL.repeat(n_draws, 1)
    pL = simulate_predictions(bL, conf, gen)
    bits = bits.bool()
    F = X.shape[1]
    sqL = (XL * XL).sum(1)

    _, mean0, ss0 = _class_stats(X, torch.zeros(N, dtype=torch.long), 1)
    H0 = float(ss0[0]) / N
    var0 = H0 / F
    code_u = torch.zeros(N, dtype=torch.long)
    code_t = torch.zeros(XL.shape[0], dtype=torch.long)
    code_p = torch.zeros(XL.shape[0], dtype=torch.long)
    chosen: list[int] = []
    H_prev, D_prev = H0, 0.0
    gains, gc, gr, Hs, Ds = [], [], [], [H0], [0.0]
    for _ in range(n_select):
        best = None
        for c in range(M):
            if c in chosen:
                continue
            u, t, p = _compact(2 * code_u + bits[:, c], 2 * code_t + bL[:, c], 2 * code_p + pL[:, c])
            G = int(max(u.max(), t.max(), p.max())) + 1
            n, mean, ss = _class_stats(X, u, G)
            H = float(ss.sum()) / N
            mean = torch.where((n == 0)[:, None], mean0.expand_as(mean), mean)
            # log N(x; μ_t, v I) − log N(x; μ_p, v I) with the shared variance v = H_0 / F
            d_t = _summed_sq_distance(XL, sqL, t, mean, F)
            d_p = _summed_sq_distance(XL, sqL, p, mean, F)
            D = float(d_p - d_t) / (2 * var0) / (XL.shape[0] * F) if var0 > 0 else 0.0
            ic = (H_prev - H) / H0 if H0 > 0 else 0.0
            ir = D_prev - D
            score = ic + mu * ir
            if best is None or score > best[0] + 1e-12:
                best = (score, c, ic, ir, H, D)
        score, c, ic, ir, H, D = best
        chosen.append(c)
        code_u, code_t, code_p = _compact(2 * code_u + bits[:, c], 2 * code_t + bL[:, c],
                                          2 * code_p + pL[:, c])
        H_prev, D_prev = H, D
        gains.append(score)
        gc.append(ic)
        gr.append(ir)
        Hs.append(H)
        Ds.append(D)
    t64 = lambda v: torch.tensor(v, dtype=torch.float64)
    return SelectionResult(chosen, [names[i] for i in chosen] if names is not None else [],
                           t64(gains), t64(gc), t64(gr), t64(Hs), t64(Ds))


@dataclass
class ErrorSelection:
    """Result of :func:`select_by_error`: ``order`` pool indices best first, ``error`` ``(n + 1,)``
    the criterion after each step (``error[0]``: no posebit)."""

    order: list[int]
    error: torch.Tensor


def select_by_error(error_of, n_pool: int, n_select: int = 10, progress: str | None = None,
                    shortlist: int | None = None) -> ErrorSelection:
    """Greedy forward selection that adds, at every step, the pool posebit whose addition gives
    the lowest ``error_of(subset)`` (e.g. the pipeline's mean 3D error on held-out motions with
    the classifiers' real predictions; ties: the lower pool index).

    Args:
        error_of: callable ``list[int] → float`` (pool indices in selection order).
        n_pool: pool size ``M``.
        n_select: number of steps (``≤ M``).
        progress: tqdm label (``None``: no bar).
        shortlist: after the first step (which scores the whole pool) only the ``shortlist``
            candidates with the lowest error when last scored are scored again (``None``: all;
            exact for a criterion whose gains keep their order, an approximation otherwise).
    """
    if not 1 <= n_select <= n_pool:
        raise ShapeError(f"n_select must be in [1, {n_pool}], got {n_select}")
    from tqdm import tqdm

    chosen: list[int] = []
    errs = [float(error_of([]))]
    last = {c: 0.0 for c in range(n_pool)}  # each candidate's error when it was last scored
    for step in tqdm(range(n_select), desc=progress, disable=progress is None, unit="step"):
        free = sorted((e, c) for c, e in last.items() if c not in chosen)
        if step and shortlist is not None:
            free = free[:max(1, int(shortlist))]
        scored = sorted((float(error_of(chosen + [c])), c) for _, c in free)
        last.update({c: e for e, c in scored})
        e, c = scored[0]
        chosen.append(c)
        errs.append(e)
    return ErrorSelection(chosen, torch.tensor(errs, dtype=torch.float64))
