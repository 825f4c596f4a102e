"""Structural SVM over posebytes (thesis §6.3.2: Eqs. 6.1–6.3 and the QP below them).

Encoding. A posebyte is ``m ≤ 14`` posebits. Labels are booleans ``y`` ``(..., m)``;
the model uses the thesis' values ``a_i = 2 y_i − 1 ∈ A = {−1, +1}`` (§6.3.2). The
labeling index of ``y`` is ``t = Σ_i y_i 2^i`` (:func:`labels_to_index`).

Score (Eqs. 6.2–6.3)::

    G(r, a) = aᵀ B r + Σ_{i<k} β_ik ψ_ik(a_i, a_k) = ⟨w, Φ(r, a)⟩,
    Φ(r, a) = (vec(a rᵀ), ψ_ik(a_i, a_k) for i<k),   w = (vec(B), β)

with ``B`` ``(m, d)`` the per-bit hyperplanes (rows ``b_i``, unary term
``Σ_i a_i b_iᵀ r`` of Eq. 6.1) and ``ψ_ik`` the mean- and variance-normalised 2×2
co-occurrence histogram of bits ``i, k`` learned from MoCap posebits
(:func:`cooccurrence_frequencies`, :func:`normalise_cooccurrence`). The thesis
indexes the pairwise weights by the pair (``b_{a_i,a_k}``): one learned weight per
pair (``pairwise=True``); ``pairwise="global"`` shares one weight, ``False`` drops
the term. There is no bias term (Eq. 6.2 has none): append a constant feature.

Learning (the QP under Eq. 6.3, n-slack, slack rescaling, Hamming loss Δ)::

    min_w ½‖w‖² + C/n Σ_i ξ_i,   ξ_i = max_a Δ(a_i, a) (1 − ⟨w, Φ(r_i, a_i) − Φ(r_i, a)⟩)

(``rescaling="margin"``: ``ξ_i = max_a Δ(a_i, a) − ⟨w, Φ(r_i, a_i) − Φ(r_i, a)⟩``).
The thesis does not name its solver (it cites SVM-struct). Used here:

* ``rescaling="slack"`` (the thesis): the **1-slack cutting-plane** method of
  Joachims, Finley & Yu (2009, Alg. 4 "slack rescaling"), whose 1-slack problem is
  equivalent to the n-slack one above. Block-coordinate Frank-Wolfe does not apply:
  its closed-form line search needs the dual of a margin-rescaled problem, where
  each oracle answer is a corner of a simplex. The dual over the working set is
  solved in torch (float64) by an active-set method polished by pairwise
  Frank-Wolfe (SMO) with exact line search.
* ``rescaling="margin"``: **block-coordinate Frank-Wolfe** (Lacoste-Julien et al.
  2013) with the closed-form line search; each example's block is kept in the
  compact form ``w_i = (c_i r_iᵀ, p_i)``, so a step costs O(m d + 2^m m).
  ``solver="cutting_plane"`` also works with margin rescaling.

Both stop when the duality gap ``primal − dual`` of the objective above falls to
``tol · C`` (``tol`` is the ε of Joachims et al., in units of the mean loss; the
objective itself grows with C). Inference and loss-augmented inference are exact: all ``2^m``
posebytes are enumerated at once, ``scores (B, 2^m) = (F Bᵀ) Aᵀ + Ψ_pair β`` with the
(2^m, m) table ``A`` of all labelings and the precomputed pairwise feature table.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import torch
from torch import nn
from tqdm import tqdm

from ..errors import ConfigError, FormatError, ShapeError

__all__ = ["MAX_BITS", "Score", "StructuredSVM", "all_labelings", "bit_pairs",
           "cooccurrence_frequencies", "index_to_labels", "labels_to_index",
           "normalise_cooccurrence", "pairwise_feature_table"]

MAX_BITS = 14
_CHUNK = 1 << 17          # entries of one (rows, 2^m) score block (fits a CPU cache)
_INACTIVE_WINDOW = 50     # cutting plane: drop a constraint unused for this many iterations


class Score(NamedTuple):
    """Accuracy of predicted posebytes: mean per-bit (1 − Hamming/m) and exact-match rate."""

    bit_accuracy: float
    exact_match: float


# --------------------------------------------------------------------------- labelings and prior
def all_labelings(m: int, device=None) -> torch.Tensor:
    """``(2^m, m)`` bool table of every posebyte; row ``t`` has bit ``i`` = ``(t >> i) & 1``."""
    t = torch.arange(1 << m, device=device)
    return ((t[:, None] >> torch.arange(m, device=device)) & 1).bool()


def labels_to_index(y: torch.Tensor) -> torch.Tensor:
    """Labeling index ``Σ_i y_i 2^i`` ``(...)`` int64 of bool posebytes ``y`` ``(..., m)``."""
    return (y.long() << torch.arange(y.shape[-1], device=y.device)).sum(-1)


def index_to_labels(t: torch.Tensor, m: int) -> torch.Tensor:
    """Bool posebytes ``(..., m)`` of labeling indices ``t`` ``(...)`` (inverse of labels_to_index)."""
    return ((t[..., None] >> torch.arange(m, device=t.device)) & 1).bool()


def bit_pairs(m: int, device=None) -> torch.Tensor:
    """``(P, 2)`` int64 pairs ``(i, k)``, ``i < k``, ``P = m(m−1)/2``, row-major order."""
    return torch.triu_indices(m, m, offset=1, device=device).T.contiguous()


def cooccurrence_frequencies(labels: torch.Tensor, dtype=torch.float32) -> torch.Tensor:
    """Co-occurrence histogram of every bit pair ``(P, 2, 2)`` (prior of Eq. 6.3).

    ``freq[p, u, v]`` is the fraction of the ``N`` rows of ``labels`` ``(N, m)`` (bool;
    e.g. the posebits of MoCap poses) with ``y_i = u`` and ``y_k = v`` for pair
    ``p = (i, k)`` of :func:`bit_pairs` (index 0: bit false, a = −1; 1: true, a = +1).
    """
    y = _check_labels("labels", labels, None)
    if y.ndim != 2 or y.shape[0] == 0:
        raise ShapeError(f"labels must have shape (N, m) with N >= 1, got {tuple(y.shape)}")
    y1 = y.to(torch.float64)
    ik, ys = bit_pairs(y.shape[1], y.device), (1.0 - y1, y1)
    counts = [[(yu.T @ yv)[ik[:, 0], ik[:, 1]] for yv in ys] for yu in ys]
    return (torch.stack([torch.stack(row, -1) for row in counts], -2) / y.shape[0]).to(dtype)


def normalise_cooccurrence(freq: torch.Tensor) -> torch.Tensor:
    """Mean- and variance-normalised histograms ``ψ`` ``(..., 2, 2)`` of Eq. (6.3).

    Each pair's 4 bins are shifted to zero mean and scaled to unit (population)
    standard deviation; a flat histogram (std below 1e-12, independent uniform bits)
    gives ψ = 0 instead of 0/0.
    """
    if freq.shape[-2:] != (2, 2):
        raise ShapeError(f"freq must have shape (..., 2, 2), got {tuple(freq.shape)}")
    if freq.numel() == 0:
        return freq.clone()
    mean = freq.mean((-2, -1), keepdim=True)
    std = freq.std((-2, -1), correction=0, keepdim=True)
    ok = std > 1e-12
    return torch.where(ok, (freq - mean) / torch.where(ok, std, torch.ones_like(std)),
                       torch.zeros_like(freq))


def pairwise_feature_table(psi: torch.Tensor, labelings: torch.Tensor) -> torch.Tensor:
    """``(K, P)`` pairwise features ``ψ_ik(a_i, a_k)`` of ``K`` labelings ``(K, m)`` bool.

    ``psi`` ``(P, 2, 2)`` are the normalised histograms of :func:`normalise_cooccurrence`.
    """
    m = labelings.shape[-1]
    ik = bit_pairs(m, labelings.device)
    if psi.shape != (ik.shape[0], 2, 2):
        raise ShapeError(f"psi must have shape ({ik.shape[0]}, 2, 2) for m = {m}, got {tuple(psi.shape)}")
    y = labelings.long()
    return psi[torch.arange(ik.shape[0], device=psi.device), y[:, ik[:, 0]], y[:, ik[:, 1]]]


def _row_max(S: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(max, first argmax)`` of each row of ``S`` ``(n, K)``, K a power of two.

    Same result as ``S.max(1)``; for long rows it takes the maximum of √K-wide groups
    first (``amax`` is vectorised, ``argmax`` is not) and searches only the best group.
    """
    n, K = S.shape
    if K < 256:
        return S.max(1)
    g = 1 << ((K.bit_length() - 1) // 2)
    V = S.view(n, K // g, g)
    top, grp = V.amax(2).max(1)
    return top, grp * g + V[torch.arange(n, device=S.device), grp].argmax(1)


def _check_labels(name: str, y: torch.Tensor, m: int | None) -> torch.Tensor:
    """Bool version of ``y`` ``(..., m)``; bool or integer 0/1 accepted, else ShapeError."""
    if not isinstance(y, torch.Tensor):
        raise ShapeError(f"{name} must be a torch.Tensor, got {type(y).__name__}")
    if y.ndim < 1 or (m is not None and y.shape[-1] != m):
        raise ShapeError(f"{name} must have shape (..., {m if m is not None else 'm'}), got {tuple(y.shape)}")
    if y.dtype == torch.bool:
        return y
    if y.is_floating_point() or y.is_complex() or ((y != 0) & (y != 1)).any():
        raise ShapeError(f"{name} must be bool (or integer 0/1), got dtype {y.dtype}")
    return y.bool()


# --------------------------------------------------------------------------- the model
class StructuredSVM(nn.Module):
    """Posebyte classifier ``â = argmax_a G(r, a)`` trained as a structural SVM (§6.3.2).

    Args:
        n_bits: ``m``, 1 ≤ m ≤ 14 (2^m posebytes are enumerated).
        feature_dim: ``d``, length of the image feature ``r`` (spatial-pyramid HOG).
        C: regularisation constant of the QP under Eq. (6.3) (``C/n Σ ξ_i``).
        loss: ``"hamming"`` (number of differing bits, the thesis) or ``"zero_one"``.
        rescaling: ``"slack"`` (the thesis) or ``"margin"``.
        pairwise: ``True``/``"pair"`` one weight per bit pair (Eq. 6.3), ``"global"``
            one shared weight, ``False`` no co-occurrence term.
        prior: optional ``(N, m)`` bool label matrix for :meth:`set_prior`; without
            one, :meth:`fit` uses its training labels.
        solver: ``"auto"`` (cutting plane for slack, BCFW for margin rescaling),
            ``"bcfw"`` (margin only) or ``"cutting_plane"``.
        dtype: float dtype of weights and computations (float32 default).

    Buffers: ``unary_weight`` ``(m, d)`` (``B``), ``pairwise_weight`` ``(P_w,)`` (``β``),
    ``prior_frequencies`` ``(P, 2, 2)``, ``has_prior``. ``history`` holds one dict
    per solver iteration (see :meth:`fit`).
    """

    def __init__(self, n_bits: int, feature_dim: int, C: float = 1.0, loss: str = "hamming",
                 rescaling: str = "slack", pairwise: bool | str = True,
                 prior: torch.Tensor | None = None, solver: str = "auto",
                 dtype: torch.dtype = torch.float32, device=None):
        super().__init__()
        modes = {True: "pair", "pair": "pair", "global": "global", False: "none", "none": "none"}
        for ok, msg in (
                (isinstance(n_bits, int) and 1 <= n_bits <= MAX_BITS, f"n_bits must be in [1, {MAX_BITS}]"),
                (isinstance(feature_dim, int) and feature_dim >= 1, "feature_dim must be a positive int"),
                (isinstance(C, (int, float)) and math.isfinite(C) and C > 0, "C must be positive, finite"),
                (loss in ("hamming", "zero_one"), "loss must be 'hamming' or 'zero_one'"),
                (rescaling in ("slack", "margin"), "rescaling must be 'slack' or 'margin'"),
                (pairwise in modes, "pairwise must be True, False, 'pair' or 'global'"),
                (solver in ("auto", "bcfw", "cutting_plane"), "solver must be auto, bcfw or cutting_plane"),
                (not (solver == "bcfw" and rescaling == "slack"), "solver 'bcfw' needs rescaling='margin'"),
                (dtype in (torch.float32, torch.float64), "dtype must be torch.float32 or float64")):
            if not ok:
                raise ConfigError(f"{msg}; got n_bits={n_bits!r}, feature_dim={feature_dim!r}, C={C!r}, "
                                  f"loss={loss!r}, rescaling={rescaling!r}, pairwise={pairwise!r}, "
                                  f"solver={solver!r}, dtype={dtype}")
        self.n_bits, self.feature_dim, self.C = n_bits, feature_dim, float(C)
        self.loss_name, self.rescaling, self.solver = loss, rescaling, solver
        self.pairwise_mode = modes[pairwise]
        self.n_pairs = n_bits * (n_bits - 1) // 2
        npw = {"pair": self.n_pairs, "global": min(1, self.n_pairs), "none": 0}[self.pairwise_mode]
        kw = dict(dtype=dtype, device=device)
        self.register_buffer("unary_weight", torch.zeros(n_bits, feature_dim, **kw))
        self.register_buffer("pairwise_weight", torch.zeros(npw, **kw))
        self.register_buffer("prior_frequencies", torch.full((self.n_pairs, 2, 2), 0.25, **kw))
        self.register_buffer("has_prior", torch.zeros((), dtype=torch.bool, device=device))
        self.register_buffer("labelings", all_labelings(n_bits, device), persistent=False)
        self.register_buffer("_signs", torch.zeros(1 << n_bits, n_bits, **kw), persistent=False)
        self.register_buffer("_pair_feat", torch.zeros(1 << n_bits, npw, **kw), persistent=False)
        self.history: list[dict] = []
        self._refresh_tables()
        if prior is not None:
            self.set_prior(prior)

    # ------------------------------------------------------------------ tables and prior
    def _refresh_tables(self) -> None:
        """Recompute the ±1 labeling table and the pairwise feature table from the prior."""
        dt = self.unary_weight.dtype
        self.labelings = all_labelings(self.n_bits, self.unary_weight.device)
        self._signs = self.labelings.to(dt) * 2 - 1
        q = pairwise_feature_table(self.prior_table, self.labelings)
        q = q.sum(1, keepdim=True) if self.pairwise_mode == "global" else q
        self._pair_feat = q[:, :self.pairwise_weight.numel()].to(dt).contiguous()

    @property
    def prior_table(self) -> torch.Tensor:
        """``(P, 2, 2)`` normalised co-occurrence potentials ``ψ_ik(u, v)`` (Eq. 6.3)."""
        return normalise_cooccurrence(self.prior_frequencies)

    def set_prior(self, labels: torch.Tensor) -> None:
        """Set the co-occurrence prior from a ``(N, m)`` bool label matrix (e.g. MoCap posebits)."""
        y = _check_labels("labels", labels, self.n_bits)
        freq = cooccurrence_frequencies(y.to(self.prior_frequencies.device), self.prior_frequencies.dtype)
        self.prior_frequencies.copy_(freq)
        self.has_prior.fill_(True)
        self._refresh_tables()

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """:meth:`nn.Module.load_state_dict`, then rebuild the derived tables."""
        out = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self._refresh_tables()
        return out

    # ------------------------------------------------------------------ input checks
    def _features(self, f: torch.Tensor) -> torch.Tensor:
        """``f`` ``(..., d)`` as ``(n, d)`` in the model dtype; ShapeError on bad input."""
        if not isinstance(f, torch.Tensor) or f.ndim < 1 or f.shape[-1] != self.feature_dim:
            shape = tuple(f.shape) if isinstance(f, torch.Tensor) else type(f).__name__
            raise ShapeError(f"features must have shape (..., {self.feature_dim}), got {shape}")
        if not f.is_floating_point():
            raise ShapeError(f"features must be floating point, got dtype {f.dtype}")
        if f.numel() and not bool(torch.isfinite(torch.stack(torch.aminmax(f))).all()):
            raise ShapeError("features must be finite (got NaN or inf)")   # aminmax propagates NaN
        return f.reshape(-1, self.feature_dim).to(self.unary_weight)

    def _index(self, y: torch.Tensor, lead: tuple) -> torch.Tensor:
        y = _check_labels("labels", y, self.n_bits)
        if tuple(y.shape[:-1]) != tuple(lead):
            raise ShapeError(f"labels must have shape {(*lead, self.n_bits)}, got {tuple(y.shape)}")
        return labels_to_index(y.reshape(-1, self.n_bits).to(self.labelings.device))

    # ------------------------------------------------------------------ scores and inference
    @property
    def joint_dim(self) -> int:
        """Length of ``w`` and ``Φ``: ``m d + P_w``."""
        return self.n_bits * self.feature_dim + self.pairwise_weight.numel()

    def weight_vector(self) -> torch.Tensor:
        """``w = (vec(B), β)`` ``(m d + P_w,)``, the layout of :meth:`joint_feature`."""
        return torch.cat((self.unary_weight.flatten(), self.pairwise_weight))

    def joint_feature(self, f: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Joint feature ``Φ(r, a) = (vec(a rᵀ), ψ_pair(a))`` ``(..., m d + P_w)`` (Eq. 6.3).

        ``f`` ``(..., d)`` features, ``y`` ``(..., m)`` bool posebytes.
        """
        F = self._features(f)
        lead = f.shape[:-1]
        t = self._index(y, lead)
        unary = self._signs[t][:, :, None] * F[:, None, :]
        return torch.cat((unary.flatten(1), self._pair_feat[t]), 1).reshape(*lead, self.joint_dim)

    def _score_blocks(self, F: torch.Tensor, rows: int | None = None):
        """Yield ``(slice, G (rows, 2^m))`` score blocks of features ``F`` ``(n, d)`` (Eq. 6.2).

        ``G = (F Bᵀ) Aᵀ + Ψ_pair β`` with the ±1 labeling table ``A``; blocks keep
        ``rows · 2^m`` small enough for a CPU cache.
        """
        U = F @ self.unary_weight.T
        q = self._pair_feat @ self.pairwise_weight
        rows = rows or max(1, _CHUNK >> self.n_bits)
        for s in range(0, max(len(U), 1), rows):
            yield slice(s, s + rows), torch.addmm(q, U[s:s + rows], self._signs.T)

    def decision_scores(self, f: torch.Tensor) -> torch.Tensor:
        """Score ``G(r, a)`` of every posebyte ``(..., 2^m)``, column = labeling index."""
        F = self._features(f)
        _, S = next(self._score_blocks(F, rows=max(len(F), 1)))
        return S.reshape(*f.shape[:-1], 1 << self.n_bits)

    def predict(self, f: torch.Tensor) -> torch.Tensor:
        """Exact ``argmax_a G(r, a)`` (Eq. 6.2) ``(..., m)`` bool for features ``(..., d)``."""
        idx = torch.cat([_row_max(S)[1] for _, S in self._score_blocks(self._features(f))])
        return self.labelings[idx].reshape(*f.shape[:-1], self.n_bits)

    def top_k(self, f: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``n`` best posebytes ``(..., n, m)`` bool and their scores ``(..., n)``, best first."""
        if not (isinstance(n, int) and 1 <= n <= 1 << self.n_bits):
            raise ShapeError(f"n must be an integer in [1, {1 << self.n_bits}], got {n!r}")
        parts = [torch.topk(S, n, dim=1) for _, S in self._score_blocks(self._features(f))]
        vals = torch.cat([p.values for p in parts])
        idx = torch.cat([p.indices for p in parts])
        lead = f.shape[:-1]
        return self.labelings[idx].reshape(*lead, n, self.n_bits), vals.reshape(*lead, n)

    def _loss_rows(self, t: torch.Tensor) -> torch.Tensor:
        """``(n, 2^m)`` loss ``Δ(y_t, y)`` against every labeling (Hamming count or 0/1)."""
        if self.loss_name == "hamming":      # (m − a_tᵀ a) / 2
            return torch.addmm(self._signs.new_full((1,), self.n_bits * 0.5), self._signs[t],
                               self._signs.T, alpha=-0.5)
        return (t[:, None] != torch.arange(1 << self.n_bits, device=t.device)).to(self._signs)

    def _oracle(self, F: torch.Tensor, t: torch.Tensor):
        """Batched loss-augmented argmax at the current ``w``: (ŷ index, ξ_i, prediction index)."""
        out = ([], [], [])
        for rows, S in self._score_blocks(F):
            tt = t[rows]
            pred = _row_max(S)[1]
            L = self._loss_rows(tt)
            s_true = S.gather(1, tt[:, None])
            if self.rescaling == "margin":   # Δ + G(a) − G(y)
                val, idx = _row_max(L.add_(S))
                val -= s_true[:, 0]
            else:                            # Δ (1 + G(a) − G(y))
                val, idx = _row_max(L.mul_(S.sub_(s_true - 1)))
            for o, v in zip(out, (idx, val, pred), strict=True):
                o.append(v)
        return tuple(torch.cat(o) for o in out)

    def loss_augmented_inference(self, f: torch.Tensor, y: torch.Tensor, return_value: bool = False):
        """Most violating posebyte ``(..., m)`` bool, exact by enumeration.

        Slack rescaling: ``argmax_a Δ(y, a)(1 + G(r, a) − G(r, y))``; margin rescaling:
        ``argmax_a Δ(y, a) + G(r, a)``. With ``return_value`` also the maximum
        ``(...)``, which is the slack ``ξ`` of the example (≥ 0, attained by ``a = y``).
        """
        F = self._features(f)
        lead = f.shape[:-1]
        idx, val, _ = self._oracle(F, self._index(y, lead))
        labels = self.labelings[idx].reshape(*lead, self.n_bits)
        return (labels, val.reshape(lead)) if return_value else labels

    def score(self, f: torch.Tensor, y: torch.Tensor) -> Score:
        """Mean per-bit accuracy and exact-match rate of :meth:`predict` against ``y``."""
        y = _check_labels("y", y, self.n_bits)
        pred = self.predict(f)
        if pred.shape != y.shape:
            raise ShapeError(f"labels must have shape {tuple(pred.shape)}, got {tuple(y.shape)}")
        eq = pred == y.to(pred.device)
        return Score(float(eq.double().mean()), float(eq.all(-1).double().mean()))

    def primal_objective(self, f: torch.Tensor, y: torch.Tensor) -> float:
        """``½‖w‖² + C/n Σ_i ξ_i`` (QP under Eq. 6.3) at the current weights, ``f`` ``(n, d)``."""
        _, xi = self.loss_augmented_inference(f, y, return_value=True)
        return 0.5 * float(self.weight_vector().double().square().sum()) + self.C * float(xi.double().mean())

    # ------------------------------------------------------------------ training
    def fit(self, features: torch.Tensor, labels: torch.Tensor, max_iter: int = 1000,
            tol: float = 1e-2, generator: torch.Generator | None = None,
            progress: bool = True) -> StructuredSVM:
        """Train on ``features`` ``(N, d)`` and bool ``labels`` ``(N, m)`` from ``w = 0``.

        ``max_iter`` caps the passes over the data (BCFW) or the cutting planes;
        training stops once the duality gap of ``½‖w‖² + C/n Σ ξ_i`` is ≤ ``tol · C``
        (``tol``: ε of Joachims et al., mean-loss units). ``generator`` draws the BCFW
        example order. Without a :meth:`set_prior` the co-occurrences of ``labels`` are
        used. ``history`` gets one dict per iteration (iteration 0 is ``w = 0``):
        ``iteration``, ``primal``, ``dual``,
        ``gap``, ``train_error`` (fraction of wrong bits), ``exact_error`` (fraction
        of wrong posebytes), ``time`` (s); the final weights are those of the last entry.
        """
        F = self._features(features)
        if features.ndim != 2 or len(F) == 0:
            raise ShapeError(f"features must have shape (N, {self.feature_dim}), got {tuple(features.shape)}")
        t = self._index(labels, features.shape[:1])
        if not (isinstance(max_iter, int) and max_iter >= 0):
            raise ConfigError(f"max_iter must be a non-negative integer, got {max_iter!r}")
        if not tol > 0:
            raise ConfigError(f"tol must be positive, got {tol!r}")
        if self.pairwise_mode != "none" and not bool(self.has_prior):
            self.set_prior(self.labelings[t])
        self.unary_weight.zero_()
        self.pairwise_weight.zero_()
        self.history = []
        solver = self.solver if self.solver != "auto" else (
            "bcfw" if self.rescaling == "margin" else "cutting_plane")
        bar = tqdm(total=max_iter, desc=f"SSVM ({solver})", disable=not progress, leave=False)
        try:
            run = self._fit_bcfw if solver == "bcfw" else self._fit_cutting_plane
            run(F, t, max_iter, float(tol), generator, bar)
        finally:
            bar.close()
        return self

    def _record(self, it: int, F, t, dual: float, start: float, bar):
        """Append a history entry at the current ``w``; return its duality gap and the ŷ indices."""
        yhat, xi, pred = self._oracle(F, t)
        wn2 = float(self.weight_vector().double().square().sum())
        primal = 0.5 * wn2 + self.C * float(xi.double().mean())
        wrong = self.labelings[pred] != self.labelings[t]
        entry = dict(iteration=it, primal=primal, dual=dual, gap=primal - dual,
                     train_error=float(wrong.double().mean()),
                     exact_error=float(wrong.any(1).double().mean()), time=time.perf_counter() - start)
        self.history.append(entry)
        if it > 0:
            bar.update(1)
            bar.set_postfix(gap=f"{entry['gap']:.3g}", err=f"{entry['train_error']:.3f}")
        return entry["gap"], yhat

    def _fit_bcfw(self, F, t, max_iter, tol, generator, bar) -> None:
        """Block-coordinate Frank-Wolfe, margin rescaling (Lacoste-Julien et al. 2013, Alg. 3).

        Objective ``λ/2‖w‖² + 1/n Σ H_i(w)`` with ``λ = 1/C`` (the thesis' objective / C).
        Example ``i``'s block is ``w_i = (c_i r_iᵀ, p_i)``, stored as ``z_i = (c_i, p_i)``
        ``(m + P_w)``, with its loss part ``ℓ_i``; ``w = Σ w_i``, dual ``ℓ − λ/2‖w‖²``.
        The oracle's corner is ``z_s = (Ψ_t − Ψ_ŷ) / (λ n)`` with ``Ψ_y = (a_y, ψ_pair(y))``;
        ``‖w_i − w_s‖² = ‖Δc‖²‖r_i‖² + ‖Δp‖²``. One random permutation per pass.
        """
        start = time.perf_counter()
        n, m, lam = len(F), self.n_bits, 1.0 / self.C
        M = torch.cat((self._signs, self._pair_feat), 1)          # Ψ_y of every labeling
        Mt = M[t] / (lam * n)
        hamming, t_list, inv = self.loss_name == "hamming", t.tolist(), 1.0 / (lam * n)
        shift = torch.zeros_like(Mt)
        shift[:, :m] = 0.5 * self._signs[t] if hamming else 0.0
        metric = torch.ones_like(Mt)                               # (‖r_i‖², …, ‖r_i‖², 1, …, 1)
        metric[:, :m] = F.square().sum(1, keepdim=True)
        Z = torch.zeros_like(Mt)
        ell_i = [0.0] * n
        Bw, pw = self.unary_weight, self.pairwise_weight
        gap, _ = self._record(0, F, t, 0.0, start, bar)
        for it in range(1, max_iter + 1):
            if gap <= tol * self.C:
                break
            for i in torch.randperm(n, generator=generator).tolist():
                r = F[i]
                x = torch.cat((Bw @ r, pw))
                v = M @ (x - shift[i])          # Hamming: Δ + G = m/2 + Ψ_yᵀ(x − (a_i/2, 0))
                if not hamming:
                    v[t_list[i]] -= 1.0
                j = int(v.argmax())
                loss_j = float(bin(j ^ t_list[i]).count("1")) if hamming else float(j != t_list[i])
                dz = Z[i] - (Mt[i] - inv * M[j])
                num, den = torch.mv(torch.stack((x, dz * metric[i])), dz).tolist()
                num = lam * num - ell_i[i] + loss_j / n
                den *= lam
                gamma = min(max(num / den, 0.0), 1.0) if den > 0 else float(num > 0)
                if gamma == 0.0:
                    continue
                step = dz * -gamma
                Z[i] += step
                Bw.addr_(step[:m], r)
                pw += step[m:]
                ell_i[i] += gamma * (loss_j / n - ell_i[i])
            Bw.copy_(Z[:, :m].T @ F)           # w = Σ w_i exactly (no drift of the rank-1 updates)
            pw.copy_(Z[:, m:].sum(0))
            wn2 = float(self.weight_vector().double().square().sum())
            dual = self.C * (math.fsum(ell_i) - 0.5 * lam * wn2)
            gap, _ = self._record(it, F, t, dual, start, bar)

    def _fit_cutting_plane(self, F, t, max_iter, tol, generator, bar) -> None:
        """1-slack cutting plane (Joachims, Finley & Yu 2009, Alg. 3 margin / Alg. 4 slack).

        Constraint ``j``: ``⟨w, g_j⟩ ≥ h_j − ξ`` with ``g = 1/n Σ_i s_i δΦ_i(ŷ_i)``,
        ``h = 1/n Σ_i Δ_i(ŷ_i)`` (``s_i = Δ_i`` slack, 1 margin rescaling). Working-set
        dual ``max_α hᵀα − ½‖Σ α_j g_j‖²``, ``α ≥ 0``, ``Σα ≤ C``, ``w = Σ α_j g_j``;
        constraints inactive for 50 iterations are dropped (the dual value is kept).
        """
        start = time.perf_counter()
        n, m = len(F), self.n_bits
        A, Q = self._signs, self._pair_feat
        a_true, q_true = A[t], Q[t]
        cap, K, dual = 16, 0, 0.0
        G = F.new_zeros(cap, self.joint_dim)                # constraints g_j (on F's device)
        GG = torch.zeros(cap, cap, dtype=torch.float64)     # the small QP lives on the CPU
        h, alpha, idle = (torch.zeros(cap, dtype=dt) for dt in (torch.float64, torch.float64, torch.long))
        for it in range(max_iter + 1):
            gap, yhat = self._record(it, F, t, dual, start, bar)
            if gap <= tol * self.C or it == max_iter:
                break
            delta = (yhat != t).to(F.dtype) if self.loss_name == "zero_one" \
                else (m - (a_true * A[yhat]).sum(1)) * 0.5
            s = (delta if self.rescaling == "slack" else torch.ones_like(delta)) / n
            g = torch.cat((((s[:, None] * (a_true - A[yhat])).T @ F).flatten(),
                           (s[:, None] * (q_true - Q[yhat])).sum(0)))
            if K == cap:                    # grow the working set buffers
                cap *= 2
                G = torch.cat((G, torch.zeros_like(G)))
                GG = torch.nn.functional.pad(GG, (0, cap // 2, 0, cap // 2))
                h, alpha, idle = (torch.cat((x, torch.zeros_like(x))) for x in (h, alpha, idle))
            G[K] = g
            row = (G[:K + 1] @ g).double().cpu()
            GG[K, :K + 1], GG[:K + 1, K] = row, row
            h[K], alpha[K], idle[K] = float(delta.double().mean()), 0.0, 0
            K += 1
            alpha[:K] = _simplex_qp(GG[:K, :K], h[:K], alpha[:K], self.C, 0.1 * tol * self.C)
            idle[:K] = torch.where(alpha[:K] > 0, 0, idle[:K] + 1)
            keep = torch.nonzero(idle[:K] <= _INACTIVE_WINDOW)[:, 0]
            if len(keep) < K:
                K2 = len(keep)
                G[:K2] = G[keep.to(G.device)]
                h[:K2], alpha[:K2], idle[:K2] = h[keep], alpha[keep], idle[keep]
                GG[:K2, :K2] = GG[keep][:, keep]
                K = K2
            w = alpha[:K].to(F) @ G[:K]
            self.unary_weight.copy_(w[:m * self.feature_dim].view(m, self.feature_dim))
            self.pairwise_weight.copy_(w[m * self.feature_dim:])
            dual = float(alpha[:K] @ h[:K]) - 0.5 * float(w.double().square().sum())

    # ------------------------------------------------------------------ persistence
    def config(self) -> dict:
        """Constructor arguments (plain Python values) for :meth:`load`."""
        return dict(n_bits=self.n_bits, feature_dim=self.feature_dim, C=self.C, loss=self.loss_name,
                    rescaling=self.rescaling, pairwise={"pair": True, "none": False}.get(
                        self.pairwise_mode, self.pairwise_mode),
                    solver=self.solver, dtype=str(self.unary_weight.dtype).removeprefix("torch."))

    def save(self, path) -> None:
        """Write config, buffers and history with ``torch.save`` (loadable with ``weights_only=True``)."""
        torch.save({"format": "posenet_hybrid.StructuredSVM", "version": 1, "config": self.config(),
                    "state": self.state_dict(), "history": self.history}, path)

    @classmethod
    def load(cls, path, map_location=None) -> StructuredSVM:
        """Read a model written by :meth:`save` (``torch.load(weights_only=True)``)."""
        try:
            obj = torch.load(path, map_location=map_location, weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unpickling problem is a format error
            raise FormatError(path, f"not a torch.save file: {e}") from e
        if not isinstance(obj, dict) or obj.get("format") != "posenet_hybrid.StructuredSVM":
            raise FormatError(path, "not a StructuredSVM file (missing format tag)")
        try:
            cfg = dict(obj["config"])
            cfg["dtype"] = getattr(torch, cfg["dtype"])
            model = cls(**cfg)
            model.load_state_dict(obj["state"])
        except (KeyError, TypeError, RuntimeError, ConfigError) as e:
            raise FormatError(path, f"bad StructuredSVM contents: {e}") from e
        model.history = list(obj.get("history", []))
        return model


def _simplex_qp(G: torch.Tensor, h: torch.Tensor, alpha: torch.Tensor, C: float,
                tol: float) -> torch.Tensor:
    """``argmax_α hᵀα − ½ αᵀGα`` over ``{α ≥ 0, Σα ≤ C}`` (float64, CPU), warm-started at ``alpha``.

    The variables are extended by the slack ``C − Σα`` (zero gradient and curvature),
    which turns the set into the simplex ``{b ≥ 0, Σb = C}``. A primal active-set
    method solves the KKT system of the current face (``G_PP b_P + ν 1 = h_P``,
    ``Σ b_P = C``; least squares, as G may be singular) and moves to the boundary when
    a coordinate would turn negative; then pairwise Frank-Wolfe (SMO) with exact line
    search polishes until the Frank-Wolfe gap ``C max ∇ − bᵀ∇`` is ≤ ``tol``. The
    result is never worse than ``alpha``, so the cutting-plane dual never decreases.
    """
    Ge = torch.nn.functional.pad(G, (0, 1, 0, 1))
    he = torch.cat((h, h.new_zeros(1)))
    f = lambda b: float(he @ b - 0.5 * b @ (Ge @ b))
    b0 = torch.cat((alpha, (C - alpha.sum()).clamp(min=0).reshape(1)))
    b, P = b0.clone(), b0 > 0
    for _ in range(3 * len(he)):                       # active set
        idx = torch.nonzero(P)[:, 0]
        one = torch.ones(len(idx), 1, dtype=G.dtype)
        kkt = torch.cat((torch.cat((Ge[idx][:, idx], one), 1), torch.cat((one.T, one[:1] * 0), 1)))
        rhs = torch.cat((he[idx], he.new_tensor([C])))[:, None]
        sol = torch.linalg.lstsq(kkt, rhs, driver="gelsd").solution[:-1, 0]
        z = torch.zeros_like(b).index_put_((idx,), sol)
        if bool((sol > 0).all()):
            b = z
            grad = he - Ge @ b
            out = torch.where(P, -torch.inf, grad)
            j = int(out.argmax())
            if float(out[j]) - float(grad[idx].mean()) <= tol / C:
                break
            P[j] = True
        else:
            d = z - b
            step = torch.where(P & (d < 0), b / (-d).clamp(min=1e-300), torch.inf).min().clamp(max=1.0)
            b = (b + step * d).clamp(min=0)
            P &= b > 1e-14 * C
            b = torch.where(P, b, 0.0)
    if f(b) < f(b0):
        b = b0
    grad = he - Ge @ b
    for _ in range(20000):                             # SMO polish on the extended simplex
        j = int(grad.argmax())
        k = int(torch.where(b > 0, grad, torch.inf).argmin())
        if j == k or C * float(grad[j]) - float(b @ grad) <= tol:
            break
        curv = float(Ge[j, j] + Ge[k, k] - 2 * Ge[j, k])
        mass = float(b[k])
        step = mass if curv <= 0 else min(float(grad[j] - grad[k]) / curv, mass)
        b[j] += step
        b[k] = 0.0 if step >= mass else mass - step
        grad -= step * (Ge[:, j] - Ge[:, k])
    return b[:-1].clone()
