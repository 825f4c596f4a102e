"""A trained posebit model in one folder: image → posebits → 3D pose, and image retrieval (ch. 6).

:class:`PosebitModel` holds everything the test-time pipeline of §6.3–6.4 needs: the
pairwise structural SVM over the ``m`` selected posebits (Eq. 6.3, :mod:`.ssvm`), the
posebit definitions, the spatial-pyramid HOG settings and image size (:mod:`.hog`; the
feature is the HOG plus a constant 1, since Eq. 6.2 has no bias), the MoCap database with
its class medoids (:mod:`.database`) and the proposal / fit settings ``N``, ``K``, ``τ``
and the number of yaws (§6.7.3: 4, 10, 0.5, 32). :func:`train_posebit_model` builds one
from motions: rendered training images, one-bit SVMs whose validation confusion drives the
selection (§6.3.4), then the pairwise SSVM. Its steps (:func:`posebit_features`,
:func:`validation_split`, :func:`rank_posebits`, :func:`fit_one_bit_svms`,
:func:`fit_pairwise_ssvm`) are what ``scripts/eval_posebits.py`` runs too.

Folder layout (:meth:`PosebitModel.save`; no pickle: tensors by ``torch.save`` and read
with ``torch.load(weights_only=True)``, settings as JSON)::

    model.json    format tag, version, settings, posebit definitions, training summary
    ssvm.pt       the StructuredSVM (StructuredSVM.save)
    medoids.pt    the K code poses of every posebyte class (ClassMedoids tensors)
    database/     the MoCapDatabase (MoCapDatabase.save)
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import ConfigError, FormatError, ShapeError
from .database import ClassMedoids, MoCapDatabase
from .definitions import Posebit, evaluate
from .estimate import DETECTOR_JOINTS, estimate_pose
from .files import open_images
from .hog import SpatialPyramidHOG
from .imageset import ImageSet
from .joint_features import JOINT_FEATURE_DIM, joint_features
from .pipeline import SoftClassifiers
from .proposals import Proposals, proposals
from .retrieval import Retrieval, retrieve
from .ssvm import StructuredSVM

FORMAT, VERSION = "posenet_hybrid.PosebitModel", 2
#: Weight λ of the 2D-joint features beside the HOG (:mod:`.joint_features`; chosen on the
#: validation motions of ``scripts/eval_posebits.py``, RESULTS.md).
JOINT_WEIGHT = 10.0
PIPELINES = ("soft", "gated")
_FIELDS = ("name", "kind", "joints", "threshold", "greater", "direction", "question")


def posebit_to_dict(p: Posebit) -> dict:
    """The JSON form of a posebit definition (every :class:`Posebit` field)."""
    return {k: (list(p.joints) if k == "joints" else getattr(p, k)) for k in _FIELDS}


def posebit_from_dict(d: dict) -> Posebit:
    """Inverse of :func:`posebit_to_dict`; ShapeError on a bad definition."""
    if not isinstance(d, dict) or set(d) != set(_FIELDS) or not isinstance(d["joints"], list):
        raise ShapeError(f"a posebit definition needs exactly the keys {_FIELDS}, got {d!r}")
    return Posebit(**{**d, "joints": tuple(d["joints"]), "threshold": float(d["threshold"])})


@dataclass
class PosebitEstimate:
    """Result of :meth:`PosebitModel.estimate` for ``B`` images.

    Attributes:
        pose: ``(B, 31)`` thesis31 pose on the database template, root at the origin, turned by
            ``yaw`` (the estimator's camera looks along −x, image right = +y, §6.4).
        yaw: ``(B,)`` yaw θ* (rad) about the vertical.
        posebits: ``(B, m)`` bool, the best posebyte of the SSVM (soft pipeline: the one-bit SVMs'
            decisions, margin > 0).
        labelings: ``(B, N, m)`` bool, the top ``N`` posebytes; ``scores`` ``(B, N)`` their scores
            (soft pipeline: ``N = 1``, the most probable posebyte and its log-probability).
        index: ``(B,)`` database index of the chosen code pose.
        probabilities: ``(B, m)`` float64 ``p(posebit true)`` (soft pipeline; None for gated).
        posebit_defs: the ``m`` posebits the columns of ``posebits`` refer to.
        pipeline: ``"soft"`` or ``"gated"``.
    """

    pose: torch.Tensor
    yaw: torch.Tensor
    posebits: torch.Tensor
    labelings: torch.Tensor
    scores: torch.Tensor
    index: torch.Tensor
    probabilities: torch.Tensor | None = None
    posebit_defs: tuple = ()
    pipeline: str = "gated"


@dataclass
class ImageMatches:
    """Result of :meth:`PosebitModel.retrieve`: ``files[b]`` the matching files of query ``b``
    (relative to ``root``, best posebyte first), ``retrieval`` the raw :class:`~.retrieval.Retrieval`
    and ``labels`` ``"annotated"`` or ``"predicted"`` (what the image set's posebits were)."""

    files: list[list[str]]
    retrieval: Retrieval
    labels: str
    root: Path


class PosebitModel:
    """Posebit classifier + MoCap database + settings: ``estimate`` 3D poses, ``retrieve`` images.

    Two pipelines (:meth:`estimate`): ``"soft"`` (the default when the model has
    :class:`~.pipeline.SoftClassifiers`: one-bit classifiers over HOG + 2D-joint features, soft
    prior over the database, camera posebits per yaw hypothesis — what ``scripts/eval_posebits.py``
    measures as its default) and ``"gated"`` (the thesis: pairwise SSVM top-N posebytes × K class
    medoids; the only one of version-1 model folders).

    Args:
        svm: trained :class:`~.ssvm.StructuredSVM` over ``m`` posebits, ``feature_dim`` = HOG + 1.
        posebits: the ``m`` posebits in the SVM's bit order.
        database: MoCap database of the code poses (thesis31 template).
        image_size: ``(H, W)`` pixels of the person crops (128 × 64 in §6.7.1).
        cells: HOG cell sizes (px); orientations, block size and norm are
            :class:`~.hog.SpatialPyramidHOG`'s defaults.
        n_mix, k_codes, tau, n_yaw: ``N`` top posebytes, ``K`` code poses, temperature ``τ``
            (Eq. 6.5), yaw angles of the fit (§6.4).
        medoid_max_points: class size above which k-medoids run on a random subset.
        medoids: precomputed :class:`~.database.ClassMedoids` (default: computed on first use).
        info: JSON-able training summary kept in ``model.json``.
        soft: the default pipeline's classifiers (None: the model runs the gated pipeline only).
        one_bit_medoids: precomputed :attr:`one_bit_medoids` (default: computed on first use).
    """

    def __init__(self, svm: StructuredSVM, posebits: Sequence[Posebit], database: MoCapDatabase,
                 image_size=(128, 64), cells=(8, 16, 32), n_mix: int = 4, k_codes: int = 10,
                 tau: float = 0.5, n_yaw: int = 32, medoid_max_points: int = 1000,
                 medoids: ClassMedoids | None = None, info: dict | None = None,
                 soft: SoftClassifiers | None = None, one_bit_medoids: ClassMedoids | None = None):
        self.svm, self.posebits, self.database = svm, tuple(posebits), database
        self.image_size, self.cells = (int(image_size[0]), int(image_size[1])), tuple(int(c) for c in cells)
        self.n_mix, self.k_codes, self.tau, self.n_yaw = int(n_mix), int(k_codes), float(tau), int(n_yaw)
        self.medoid_max_points, self.info = int(medoid_max_points), dict(info or {})
        self.hog = SpatialPyramidHOG(cells=self.cells, image_size=self.image_size)
        if svm.n_bits != len(self.posebits) or svm.feature_dim != self.hog.feature_dim() + 1:
            raise ConfigError(f"the SVM ({svm.n_bits} bits, {svm.feature_dim} features) does not fit "
                              f"{len(self.posebits)} posebits and HOG + 1 = {self.hog.feature_dim() + 1}")
        if not (self.n_mix >= 1 and self.k_codes >= 1 and self.n_yaw >= 1 and self.tau > 0):
            raise ConfigError(f"need n_mix, k_codes, n_yaw ≥ 1 and tau > 0, got {n_mix}, {k_codes}, "
                              f"{n_yaw}, {tau}")
        evaluate(self.posebits, database.joints[:1], database.skeleton)  # joint names exist
        self.soft = soft
        if soft is not None:
            want = self.hog.feature_dim() + (JOINT_FEATURE_DIM if soft.joint_weight > 0 else 0) + 1
            if soft.feature_dim != want:
                raise ConfigError(f"the soft classifiers read {soft.feature_dim} features, HOG"
                                  f"{' + joints' if soft.joint_weight > 0 else ''} + 1 = {want}")
            evaluate(list(soft.posebits), database.joints[:1], database.skeleton)
        self._db_cam = self._db_bits = None  # the database's camera vectors / body posebits
        self._medoids = medoids
        self._one_bit_medoids = one_bit_medoids
        self._det = [database.skeleton.joint_index(j) for j in DETECTOR_JOINTS]

    def __repr__(self) -> str:
        soft = f"soft pipeline over {len(self.soft.posebits)} posebits, " if self.soft else ""
        return (f"PosebitModel({soft}gated over {len(self.posebits)} posebits, {len(self.database)} "
                f"database poses, images {self.image_size[0]}×{self.image_size[1]})")

    @property
    def pipeline(self) -> str:
        """The default pipeline: ``"soft"`` when the model has soft classifiers, else ``"gated"``."""
        return "soft" if self.soft is not None else "gated"

    @property
    def names(self) -> list[str]:
        """The ``m`` posebit names, in bit order."""
        return [p.name for p in self.posebits]

    @property
    def medoids(self) -> ClassMedoids:
        """The ``K`` code poses of every posebyte class of the database (§6.3.3)."""
        if self._medoids is None:
            self._medoids = self.database.class_medoids(self.posebits, K=self.k_codes,
                                                        max_points=self.medoid_max_points)
        return self._medoids

    @property
    def one_bit_medoids(self) -> ClassMedoids:
        """The ``K`` code poses of every class of the soft classifiers' body posebits (the gate of
        ``proposals="gated"``)."""
        if self._one_bit_medoids is None:
            self._one_bit_medoids = self.database.class_medoids(
                self.soft.body_posebits, K=self.k_codes, max_points=self.medoid_max_points)
        return self._one_bit_medoids

    # ------------------------------------------------------------------ inference
    def _check_images(self, images) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(images)) if not isinstance(images, torch.Tensor) else images
        H, W = self.image_size
        if x.dim() != 4 or x.shape[-1] != 3 or x.dtype != torch.uint8:
            raise ShapeError(f"images must be (B, {H}, {W}, 3) uint8 RGB, got {tuple(x.shape)} {x.dtype}")
        if tuple(x.shape[1:3]) != (H, W):
            raise ShapeError(f"this model reads {H}×{W} (height × width) person crops, got "
                             f"{x.shape[1]}×{x.shape[2]}: crop the person box and resize it to {W}×{H}")
        return x

    def features(self, images, batch: int = 256, joints2d=None) -> torch.Tensor:
        """``(B, d + 1)`` float32 spatial-pyramid HOG plus a constant 1 of ``(B, H, W, 3)`` uint8 images
        (the gated pipeline's SSVM); with ``joints2d`` ``(B, 15, 2)`` the soft classifiers'
        ``[HOG, λ · joint features, 1]``."""
        x = self._check_images(images)
        if joints2d is None:
            return posebit_features(self.hog, x, batch)
        lam = self.soft.joint_weight if self.soft is not None else 0.0
        return posebit_features(self.hog, x, batch, joints2d if lam > 0 else None, lam)

    def top_k(self, images, n: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``n`` (default ``N``, at most ``2^m``) best posebytes ``(B, n, m)`` bool and their
        scores ``(B, n)``, best first (Eq. 6.2)."""
        n = min(self.n_mix if n is None else int(n), 1 << len(self.posebits))
        with torch.no_grad():
            return self.svm.top_k(self.features(images), n)

    def predict(self, images) -> torch.Tensor:
        """``(B, m)`` bool posebits of ``(B, H, W, 3)`` uint8 images: ``argmax_a G(r, a)`` (Eq. 6.2)."""
        with torch.no_grad():
            return self.svm.predict(self.features(images))

    def proposals(self, labelings: torch.Tensor, scores: torch.Tensor) -> Proposals:
        """``N·K`` weighted code poses per image from ranked posebytes (Eq. 6.4–6.6)."""
        return proposals(labelings, scores, self.database, self.posebits, N=labelings.shape[1],
                         K=self.k_codes, tau=self.tau, medoids=self.medoids)

    def _check_joints(self, joints2d, B: int | None) -> torch.Tensor:
        j = torch.as_tensor(joints2d, dtype=torch.float32)
        J = len(DETECTOR_JOINTS)
        if j.dim() != 3 or j.shape[1:] != (J, 2) or (B is not None and j.shape[0] != B):
            raise ShapeError(f"joints2d must be ({'B' if B is None else B}, {J}, 2) pixel positions of the "
                             f"{J} detector joints ({', '.join(DETECTOR_JOINTS)}), got {tuple(j.shape)}")
        if not bool(torch.isfinite(j).all()):
            raise ShapeError("joints2d hold NaN or inf")
        if len(j) and bool(((j[..., 1].amax(1) - j[..., 1].amin(1)) <= 0).any()):
            raise ShapeError("joints2d must span a positive height (all joints on one image row)")
        return j

    def estimate(self, images, joints2d, pipeline: str | None = None, labelled: bool = False
                 ) -> PosebitEstimate:
        """3D poses from person crops and their 2D joints (§6.4, Eq. 6.12–6.14).

        Args:
            images: ``(B, H, W, 3)`` uint8 RGB person crops of :attr:`image_size`.
            joints2d: ``(B, 15, 2)`` pixel positions of the :data:`~.estimate.DETECTOR_JOINTS`
                (unlabelled by default: each point matches its nearest model joint, and the
                2D-joint features do not read the left/right labels).
            pipeline: ``"soft"`` or ``"gated"`` (default :attr:`pipeline`).
            labelled: fit joint by joint with the given labels (``Σ_i ‖m_i − P_i‖²``, e.g. a
                detector's labelled joints) instead of Eq. 6.14.
        """
        pipeline = self.pipeline if pipeline is None else pipeline
        if pipeline not in PIPELINES:
            raise ConfigError(f"pipeline must be one of {PIPELINES}, got {pipeline!r}")
        if pipeline == "soft" and self.soft is None:
            raise ConfigError("this model has no soft classifiers (a version-1 model folder): use "
                              "pipeline='gated' or retrain it with posenet-hybrid posebit-model")
        x = self._check_images(images)
        j = self._check_joints(joints2d, len(x))
        ar = torch.arange(len(j))
        if pipeline == "soft":
            return self._estimate_soft(x, j, labelled)
        lab, sc = self.top_k(x)
        pr = self.proposals(lab, sc)
        est = estimate_pose(j, pr.poses, pr.weights, n_yaw=self.n_yaw,
                            candidate_joints=pr.joints[:, :, self._det], labelled=labelled)
        return PosebitEstimate(est.pose, est.yaw, lab[:, 0], lab, sc, pr.index[ar, est.candidate],
                               posebit_defs=self.posebits, pipeline="gated")

    def _estimate_soft(self, images, j, labelled: bool) -> PosebitEstimate:
        from .evaluation import platt_prob

        s = self.soft
        with torch.no_grad():
            margins = s.margins(self.features(images, joints2d=j))
        prob = platt_prob(margins, s.platt)
        (pose, yaw, k), pr = self.fit_probabilities(j, margins, prob, labelled)
        bits = margins > 0  # the SVMs' decisions (what the accuracies of eval_posebits measure)
        logp = torch.where(bits, prob, 1 - prob).clamp_min(1e-12).log().sum(1, keepdim=True)
        ar = torch.arange(len(j))
        return PosebitEstimate(pose, yaw, bits, bits[:, None], logp, pr.index[ar, k], prob, s.posebits,
                               "soft")

    def fit_probabilities(self, joints2d: torch.Tensor, margins: torch.Tensor, prob: torch.Tensor,
                          labelled: bool = False):
        """Steps 3–4 of the ``"soft"`` pipeline (:mod:`.pipeline`) from the one-bit classifiers'
        margins and probabilities ``(B, m)``: the proposals of :attr:`SoftClassifiers.proposals
        <.pipeline.SoftClassifiers.proposals>` (soft prior or gate) and the 2D-joint fit.

        Returns:
            ``((pose (B, D), yaw (B,), candidate (B,)), proposals)`` as
            :func:`~.pipeline.soft_estimate`.
        """
        from .definitions import camera_vectors
        from .pipeline import gated_estimate, soft_estimate, split_kinds

        s = self.soft
        _, cam = split_kinds(s.posebits)
        if cam and self._db_cam is None:
            self._db_cam = camera_vectors([s.posebits[i] for i in cam], self.database.joints.double(),
                                          self.database.skeleton).float()
        if s.proposals == "gated":
            return gated_estimate(joints2d, margins, prob, s.posebits, self.database, self._det, s.sigma,
                                  self.one_bit_medoids, n_mix=self.n_mix, tau=self.tau, n_yaw=self.n_yaw,
                                  db_camera=self._db_cam, labelled=labelled)
        if self._db_bits is None:  # the database's body posebits, once per model
            self._db_bits = self.database.posebits(s.body_posebits)
        return soft_estimate(joints2d, prob, s.posebits, self.database, self._det, s.sigma,
                             M=min(s.budget, len(self.database)), n_yaw=self.n_yaw, seed=s.seed,
                             db_bits=self._db_bits, db_camera=self._db_cam, labelled=labelled)

    def estimate_without_posebits(self, joints2d, chunk: int = 8, block: int = 64
                                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The 0-posebit baseline (Fig. 6.12): the fit over the whole database, equal weights.

        Returns ``(pose (B, 31), yaw (B,), database index (B,))`` as :meth:`estimate`.
        """
        from .evaluation import estimate_in_chunks

        j = self._check_joints(joints2d, None)
        B, N = len(j), len(self.database)
        cand = self.database.poses[None].expand(B, -1, -1)
        cj = self.database.joints[:, self._det][None].expand(B, -1, -1, -1)
        return estimate_in_chunks(j, cand, torch.full((1, N), 1.0 / N).expand(B, N), cj, self.n_yaw,
                                  chunk=chunk, block=block)

    def retrieve(self, images, image_set: ImageSet | str | Path, k: int = 8, n_top: int = 2,
                 labels: str = "auto") -> ImageMatches:
        """Images of ``image_set`` whose posebyte is one of the query's top ``n_top`` (Fig. 6.15).

        Args:
            images: ``(B, H, W, 3)`` uint8 query crops.
            image_set: an :class:`~.imageset.ImageSet`, its folder, or a folder of PNG/JPEG files
                (no ``labels.csv``: their posebits are predicted).
            k: matches per query.
            n_top: top-ranked posebytes to match (2 in the thesis).
            labels: ``"annotated"`` (the set's labels of the model's posebits), ``"predicted"``
                (this model on the set's images, resized to :attr:`image_size`) or ``"auto"``
                (annotated when every label of the model's posebits is known).
        """
        ds = image_set if isinstance(image_set, ImageSet) else open_images(image_set)
        have = all(n in ds.names for n in self.names)
        cols = [ds.names.index(n) for n in self.names] if have else []
        if labels not in ("auto", "annotated", "predicted"):
            raise ConfigError(f"labels must be 'auto', 'annotated' or 'predicted', got {labels!r}")
        annotated = have and bool(ds.known[:, cols].all()) and labels != "predicted"
        if labels == "annotated" and not annotated:
            raise ConfigError(f"{ds.root}: the image set lacks labels of {self.names}")
        db = ds.labels[:, cols] if annotated else self.predict(ds.read_images(size=self.image_size))
        res = retrieve(self.top_k(images, max(n_top, 1)), db, k, min(n_top, 1 << len(self.posebits)))
        files = [[ds.files[i] for i in row if i >= 0] for row in res.index.tolist()]
        return ImageMatches(files, res, "annotated" if annotated else "predicted", Path(ds.root))

    # ------------------------------------------------------------------ storage
    def settings(self) -> dict:
        """The JSON settings of ``model.json``."""
        h = self.hog
        return {"image_size": list(self.image_size), "cells": list(self.cells),
                "hog": {"orientations": h.orientations, "cells_per_block": list(h.cells_per_block),
                        "block_norm": h.block_norm},
                "n_mix": self.n_mix, "k_codes": self.k_codes, "tau": self.tau, "n_yaw": self.n_yaw,
                "medoid_max_points": self.medoid_max_points}

    def _soft_meta(self) -> dict | None:
        if self.soft is None:
            return None
        return {**self.soft.settings(), "posebits": [posebit_to_dict(p) for p in self.soft.posebits]}

    def save(self, path: str | Path) -> Path:
        """Write the model into the folder ``path`` (see the module docstring); returns ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.svm.save(path / "ssvm.pt")
        self.database.save(path / "database")
        _save_medoids(self.medoids, path / "medoids.pt")
        if self.soft is not None:
            torch.save(self.soft.state(), path / "soft.pt")
            if self.soft.proposals == "gated":
                _save_medoids(self.one_bit_medoids, path / "medoids_one_bit.pt")
        meta = {"format": FORMAT, "version": VERSION, "settings": self.settings(),
                "posebits": [posebit_to_dict(p) for p in self.posebits], "soft": self._soft_meta(),
                "info": self.info}
        (path / "model.json").write_text(json.dumps(meta, indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path) -> PosebitModel:
        """Read a model written by :meth:`save`; FormatError (naming the file) on a broken or foreign
        folder."""
        path = Path(path)
        mj = path / "model.json"
        if not mj.is_file():
            raise FormatError(mj, "missing: not a posenet-hybrid posebit model folder "
                                  "(make one with posenet-hybrid posebit-model)")
        try:
            meta = json.loads(mj.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise FormatError(mj, f"invalid JSON: {e}", getattr(e, "lineno", None)) from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise FormatError(mj, f"not a {FORMAT} file (format tag missing or different)")
        if not isinstance(meta.get("version"), int) or meta["version"] > VERSION:
            raise FormatError(mj, f"unsupported version {meta.get('version')!r} (reads ≤ {VERSION})")
        try:
            s = meta["settings"]
            bits = [posebit_from_dict(d) for d in meta["posebits"]]
            kw = dict(image_size=s["image_size"], cells=s["cells"], n_mix=s["n_mix"], k_codes=s["k_codes"],
                      tau=s["tau"], n_yaw=s["n_yaw"], medoid_max_points=s["medoid_max_points"])
            if len(kw["image_size"]) != 2 or s["hog"] != {"orientations": 9, "cells_per_block": [2, 2],
                                                           "block_norm": "L2-Hys"}:
                raise ConfigError("image_size must be [H, W]; HOG must be 9 bins, 2×2 blocks, L2-Hys")
        except (KeyError, TypeError, ValueError, ShapeError) as e:
            raise FormatError(mj, f"bad settings or posebit definitions: {e}") from None
        svm = StructuredSVM.load(path / "ssvm.pt")
        db = MoCapDatabase.load(path / "database")
        med = _load_medoids(path / "medoids.pt", bits, len(db))
        soft = _load_soft(path, meta.get("soft"))
        med1 = None
        if soft is not None and soft.proposals == "gated":
            med1 = _load_medoids(path / "medoids_one_bit.pt", soft.body_posebits, len(db))
        try:
            return cls(svm, bits, db, medoids=med, info=meta.get("info"), soft=soft, one_bit_medoids=med1,
                       **kw)
        except (KeyError, TypeError, ValueError) as e:  # ConfigError, ShapeError: ValueErrors
            raise FormatError(mj, f"the parts do not fit together: {e}") from None


def _load_soft(path: Path, meta) -> SoftClassifiers | None:
    """The soft classifiers of a model folder (None in version-1 folders)."""
    if meta is None:
        return None
    f = path / "soft.pt"
    try:
        t = torch.load(f, weights_only=True)
        return SoftClassifiers(tuple(posebit_from_dict(d) for d in meta["posebits"]), t["weights"],
                               t["platt"], float(meta["sigma"]), int(meta["budget"]), int(meta["seed"]),
                               float(meta["joint_weight"]), str(meta.get("proposals", "soft")))
    except FileNotFoundError:
        raise FormatError(f, "missing: model.json names soft classifiers") from None
    except Exception as e:  # noqa: BLE001 - any unpickling, key or layout problem is a format error
        raise FormatError(f, f"cannot read the soft classifiers: {e}") from None


def _save_medoids(m: ClassMedoids, path: Path) -> None:
    torch.save({"classes": m.classes, "medoids": m.medoids, "counts": m.counts, "sizes": m.sizes}, path)


def _load_medoids(path: Path, bits, n_db: int) -> ClassMedoids | None:
    if not path.exists():
        return None
    try:
        t = torch.load(path, weights_only=True)
        c, m, n, s = (t[k] for k in ("classes", "medoids", "counts", "sizes"))
        C = c.shape[0]
        ok = (c.dim() == 1 and m.dim() == 2 and m.shape[0] == C and n.shape == s.shape == (C,)
              and (m < n_db).all() and (m >= -1).all() and (c >= 0).all() and (c < (1 << len(bits))).all())
    except Exception as e:  # noqa: BLE001 - any unpickling or layout problem is a format error
        raise FormatError(path, f"cannot read the class medoids: {e}") from None
    if not ok:
        raise FormatError(path, "class medoids do not fit the database and posebits")
    return ClassMedoids(tuple(bits), c.long(), m.long(), n.long(), s.long())


# ---------------------------------------------------------------------------- features
def posebit_features(hog: SpatialPyramidHOG, images: torch.Tensor, batch: int = 256,
                     joints2d: torch.Tensor | None = None, joint_weight: float = JOINT_WEIGHT
                     ) -> torch.Tensor:
    """``(N, d + 1)`` float32 spatial-pyramid HOG of ``(N, H, W, 3)`` uint8 images plus a constant 1
    (Eq. 6.2 has no bias), computed ``batch`` images at a time; with ``joints2d`` ``(N, 15, 2)``
    (the :data:`~.estimate.DETECTOR_JOINTS`, pixels) ``(N, d + 315 + 1)``: ``[HOG, λ · J, 1]`` with
    ``J`` the unlabelled :func:`~.joint_features.joint_features` and ``λ = joint_weight``."""
    F = torch.cat([hog(images[i:i + batch]) for i in range(0, len(images), batch)]) if len(images) \
        else torch.zeros(0, hog.feature_dim())
    parts = [F]
    if joints2d is not None:
        if len(joints2d) != len(F):
            raise ShapeError(f"{len(joints2d)} joint sets for {len(F)} images")
        parts.append(joint_weight * joint_features(torch.as_tensor(joints2d, dtype=torch.float32)))
    parts.append(torch.ones(len(F), 1, dtype=F.dtype))
    return torch.cat(parts, 1)


__all__ = ["FORMAT", "JOINT_WEIGHT", "PIPELINES", "ImageMatches", "PosebitEstimate", "PosebitModel",
           "posebit_features", "posebit_from_dict", "posebit_to_dict"]
