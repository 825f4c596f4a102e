"""The default posebit pipeline (issue 15): one-bit classifiers → soft prior over the database +
camera posebits per (candidate, yaw) hypothesis → 2D-joint fit.

1. Features ``r`` (:func:`~.model.posebit_features`: spatial-pyramid HOG, the 2D-joint features
   of :mod:`.joint_features` weighted by ``joint_weight``, a constant 1).
2. One linear one-bit SVM per selected posebit, margins ``s_i = b_iᵀ r`` (float64), Platt-scaled
   into ``p_i = σ(a_i s_i + c_i)``, the probability that posebit ``i`` is true.
3. Body posebits: ``M`` candidates drawn from the soft prior ``Q(x|r) ∝ Π p(a_i(x)|r)`` over
   the whole database (:func:`~.proposals.soft_proposals`, the thesis' Eq. 6.4 without the
   hard gate; ``proposals="soft"``), or the thesis' gate from the same classifiers
   (``proposals="gated"``, :func:`gated_estimate`: the ``N`` best posebytes of the additive
   margins × the ``K`` k-medoids of each class, Eq. 6.4–6.6). Camera posebits weigh every
   (candidate, yaw) hypothesis of the fit (:func:`~.estimate.camera_log_prior`).
4. The fit of the unlabelled 2D joints (Eq. 6.13–6.14) with ``β = 1 / (2 (σ h)²)``, ``h`` the
   2D joints' height (pixels), over ``n_yaw`` yaws.

:func:`soft_estimate` is steps 3–4 from given probabilities: ``scripts/eval_posebits.py``
(through :class:`~.eval_arms.Evaluator`) and :meth:`~.model.PosebitModel.estimate` both run it
(and :func:`gated_estimate`, its gated twin), so the model file reproduces the evaluated pipeline.
:class:`SoftClassifiers` is what a model keeps of steps 1–2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..errors import ConfigError, ShapeError
from .database import ClassMedoids, MoCapDatabase
from .definitions import Posebit
from .evaluation import estimate_in_chunks, independent_top_k, platt_prob
from .proposals import Proposals, proposals, soft_proposals


def one_bit_weights(svms: Sequence) -> torch.Tensor:
    """``(M, d)`` float64 hyperplanes ``b_i`` of ``M`` one-bit :class:`~.ssvm.StructuredSVM` s (no
    pairwise term): the margin ``s_i = (G(r, +1) − G(r, −1)) / 2`` is ``b_iᵀ r``."""
    for s in svms:
        if s.n_bits != 1 or s.pairwise_weight.numel():
            raise ShapeError("one_bit_weights needs one-bit SVMs without a pairwise term")
    return torch.cat([s.unary_weight.detach().double().cpu() for s in svms])


def margins_of(features: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``(B, M)`` float64 margins ``F bᵀ`` of features ``(B, d)`` and hyperplanes ``(M, d)``."""
    if features.dim() != 2 or features.shape[1] != weights.shape[1]:
        raise ShapeError(f"features must be (B, {weights.shape[1]}), got {tuple(features.shape)}")
    return features.double() @ weights.T


def likelihood_beta(joints2d: torch.Tensor, sigma: float) -> torch.Tensor:
    """``(B,)`` ``β = 1 / (2 (σ h)²)`` of 2D joints ``(B, J, 2)`` (``h``: their vertical extent)."""
    h = joints2d[:, :, 1].amax(1) - joints2d[:, :, 1].amin(1)
    return 1.0 / (2 * (sigma * h.double()).clamp_min(1e-6) ** 2)


def split_kinds(posebits: Sequence[Posebit]) -> tuple[list[int], list[int]]:
    """Column indices of the body posebits and of the camera posebits."""
    body = [i for i, p in enumerate(posebits) if p.kind != "camera"]
    return body, [i for i, p in enumerate(posebits) if p.kind == "camera"]


def soft_estimate(joints2d: torch.Tensor, prob: torch.Tensor, posebits: Sequence[Posebit],
                  database: MoCapDatabase, det: Sequence[int], sigma: float, M: int = 40, n_yaw: int = 32,
                  seed: int = 0, db_bits: torch.Tensor | None = None,
                  db_camera: torch.Tensor | None = None, chunk: int = 64, labelled: bool = False
                  ) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], Proposals]:
    """Steps 3–4 of the module docstring.

    Args:
        joints2d: ``(B, 15, 2)`` unlabelled 2D joints (pixels).
        prob: ``(B, m)`` probability that each of ``posebits`` is true.
        posebits: the ``m`` posebits (body and camera kinds, any order).
        database: the MoCap database.
        det: database-skeleton indices of the 15 fitted joints.
        sigma: 2D noise as a fraction of the person's height.
        M, n_yaw, seed: candidates, yaws, seed of the Gumbel draws.
        db_bits: optional ``(N, m_body)`` precomputed body posebits of the database.
        db_camera: optional ``(N, m_cam, 3)`` :func:`~.definitions.camera_vectors` of the database.
        labelled: fit joint by joint (:func:`~.estimate.estimate_pose`).

    Returns:
        ``((pose (B, D), yaw (B,), candidate (B,)), proposals)``; ``candidate`` indexes
        ``proposals.index``.
    """
    posebits = list(posebits)
    if prob.dim() != 2 or prob.shape != (joints2d.shape[0], len(posebits)):
        raise ShapeError(f"prob must be ({joints2d.shape[0]}, {len(posebits)}), got {tuple(prob.shape)}")
    body, _ = split_kinds(posebits)
    pr = soft_proposals(prob[:, body], database, [posebits[i] for i in body], M=M, seed=seed, bits=db_bits)
    return _fit(joints2d, prob, posebits, database, det, sigma, pr, n_yaw, db_camera, chunk, labelled), pr


def gated_estimate(joints2d: torch.Tensor, margins: torch.Tensor, prob: torch.Tensor,
                   posebits: Sequence[Posebit], database: MoCapDatabase, det: Sequence[int], sigma: float,
                   medoids: ClassMedoids, n_mix: int = 4, tau: float = 0.5, n_yaw: int = 32,
                   db_camera: torch.Tensor | None = None, chunk: int = 64, labelled: bool = False
                   ) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], Proposals]:
    """Steps 3–4 with the thesis' gate (``proposals="gated"``): the ``min(n_mix, 2^m_body)`` best
    posebytes of the body posebits' additive margins (:func:`~.evaluation.independent_top_k`)
    × the ``K`` k-medoids of each class (:func:`~.proposals.proposals`, Eq. 6.4–6.6, softmax
    temperature ``tau`` over the posebyte scores); camera posebits weigh the hypotheses as in
    :func:`soft_estimate`.

    Args:
        margins: ``(B, m)`` one-bit SVM margins of ``posebits`` (``> 0``: true).
        prob: ``(B, m)`` their Platt probabilities (the camera posebits' are used).
        medoids: :class:`~.database.ClassMedoids` of the body posebits (in ``posebits`` order).
        joints2d, posebits, database, det, sigma, n_yaw, db_camera, labelled: as
            :func:`soft_estimate` takes them.

    Returns:
        As :func:`soft_estimate`.
    """
    posebits = list(posebits)
    B = joints2d.shape[0]
    if margins.shape != (B, len(posebits)) or prob.shape != margins.shape:
        raise ShapeError(f"margins and prob must be ({B}, {len(posebits)}), got {tuple(margins.shape)} "
                         f"and {tuple(prob.shape)}")
    body, _ = split_kinds(posebits)
    bits = [posebits[i] for i in body]
    if tuple(medoids.posebits) != tuple(bits):
        raise ShapeError("medoids were computed for other posebits than the body posebits")
    n = min(n_mix, 2 ** len(body))
    lab, sc = independent_top_k(margins[:, body], n)
    pr = proposals(lab, sc, database, bits, N=n, K=medoids.K, tau=tau, medoids=medoids)
    return _fit(joints2d, prob, posebits, database, det, sigma, pr, n_yaw, db_camera, chunk, labelled), pr


def _fit(joints2d, prob, posebits, database, det, sigma, pr: Proposals, n_yaw, db_camera, chunk, labelled):
    """Step 4 on the proposals ``pr``, with the camera posebits of ``posebits`` (if any)."""
    from .definitions import camera_vectors

    _, cam = split_kinds(posebits)
    extra = {}
    if cam:
        cb = [posebits[i] for i in cam]
        V = db_camera if db_camera is not None else camera_vectors(
            cb, database.joints.double(), database.skeleton).float()
        extra = dict(camera_posebits=cb, camera_vectors=V[pr.index], camera_prob=prob[:, cam])
    cj = database.joints[pr.index][:, :, list(det)]
    return estimate_in_chunks(joints2d, pr.poses, pr.weights, cj, n_yaw, chunk=chunk,
                              beta=likelihood_beta(joints2d, sigma), labelled=labelled, **extra)


#: the proposals of the one-bit-classifier pipeline (:attr:`SoftClassifiers.proposals`)
PROPOSALS = ("soft", "gated")


@dataclass
class SoftClassifiers:
    """Steps 1–2 of the default pipeline as a model keeps them.

    Attributes:
        posebits: the ``m`` selected posebits (body and camera), in column order.
        weights: ``(m, d)`` float64 hyperplanes of the one-bit SVMs (``d``: feature length).
        platt: ``(m, 2)`` float64 Platt parameters ``(a, c)``.
        sigma: 2D noise of the likelihood (fraction of the person's height).
        budget: candidates drawn from the soft prior per image.
        seed: seed of the draws.
        joint_weight: weight ``λ`` of the 2D-joint features (0: HOG only).
        proposals: ``"soft"`` (the soft prior, :func:`soft_estimate`) or ``"gated"`` (the thesis'
            gate from the same classifiers, :func:`gated_estimate`); ``scripts/eval_posebits.py``
            chooses it on the validation motions.
    """

    posebits: tuple[Posebit, ...]
    weights: torch.Tensor
    platt: torch.Tensor
    sigma: float
    budget: int = 40
    seed: int = 0
    joint_weight: float = 0.0
    proposals: str = "soft"

    def __post_init__(self):
        m = len(self.posebits)
        self.posebits = tuple(self.posebits)
        self.weights = torch.as_tensor(self.weights, dtype=torch.float64)
        self.platt = torch.as_tensor(self.platt, dtype=torch.float64)
        if m < 1 or self.weights.dim() != 2 or self.weights.shape[0] != m or self.platt.shape != (m, 2):
            raise ConfigError(f"{m} posebits need weights (m, d) and platt (m, 2), got "
                              f"{tuple(self.weights.shape)} and {tuple(self.platt.shape)}")
        if not (self.sigma > 0 and self.budget >= 1 and self.joint_weight >= 0):
            raise ConfigError(f"need sigma > 0, budget ≥ 1, joint_weight ≥ 0, got {self.sigma}, "
                              f"{self.budget}, {self.joint_weight}")
        if self.proposals not in PROPOSALS:
            raise ConfigError(f"proposals must be one of {PROPOSALS}, got {self.proposals!r}")

    @property
    def body_posebits(self) -> list[Posebit]:
        """The body posebits (distance, angle, relative) of :attr:`posebits`, in column order: the
        ones that gate or weigh the database (step 3)."""
        body, _ = split_kinds(self.posebits)
        return [self.posebits[i] for i in body]

    @property
    def feature_dim(self) -> int:
        return int(self.weights.shape[1])

    def margins(self, features: torch.Tensor) -> torch.Tensor:
        """``(B, m)`` float64 margins ``s_i`` of features ``(B, d)`` (``s_i > 0``: the SVM says true)."""
        return margins_of(features, self.weights)

    def probabilities(self, features: torch.Tensor) -> torch.Tensor:
        """``(B, m)`` float64 ``p_i`` of features ``(B, d)``."""
        return platt_prob(self.margins(features), self.platt)

    def state(self) -> dict:
        """Tensors for ``torch.save`` (read back with ``weights_only=True``)."""
        return {"weights": self.weights, "platt": self.platt}

    def settings(self) -> dict:
        return {"sigma": self.sigma, "budget": self.budget, "seed": self.seed,
                "joint_weight": self.joint_weight, "proposals": self.proposals}


__all__ = ["PROPOSALS", "SoftClassifiers", "gated_estimate", "likelihood_beta", "margins_of",
           "one_bit_weights", "soft_estimate", "split_kinds"]
