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
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import ConfigError, FormatError, ShapeError
from .database import ClassMedoids, MoCapDatabase
from .definitions import THESIS_POOL, Posebit, evaluate
from .estimate import DETECTOR_JOINTS, estimate_pose
from .files import open_images
from .hog import SpatialPyramidHOG
from .imageset import ImageSet, load_image_set
from .proposals import Proposals, proposals
from .retrieval import Retrieval, retrieve
from .selection import SelectionResult, select_posebits
from .ssvm import MAX_BITS, StructuredSVM

FORMAT, VERSION = "posenet_hybrid.PosebitModel", 1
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
        posebits: ``(B, m)`` bool, the best posebyte of the SSVM.
        labelings: ``(B, N, m)`` bool, the top ``N`` posebytes; ``scores`` ``(B, N)`` their scores.
        index: ``(B,)`` database index of the chosen code pose.
    """

    pose: torch.Tensor
    yaw: torch.Tensor
    posebits: torch.Tensor
    labelings: torch.Tensor
    scores: torch.Tensor
    index: torch.Tensor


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
    """

    def __init__(self, svm: StructuredSVM, posebits: Sequence[Posebit], database: MoCapDatabase,
                 image_size=(128, 64), cells=(8, 16, 32), n_mix: int = 4, k_codes: int = 10,
                 tau: float = 0.5, n_yaw: int = 32, medoid_max_points: int = 1000,
                 medoids: ClassMedoids | None = None, info: dict | None = None):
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
        self._medoids = medoids
        self._det = [database.skeleton.joint_index(j) for j in DETECTOR_JOINTS]

    def __repr__(self) -> str:
        return (f"PosebitModel({len(self.posebits)} posebits, {len(self.database)} database poses, "
                f"images {self.image_size[0]}×{self.image_size[1]})")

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

    def features(self, images, batch: int = 256) -> torch.Tensor:
        """``(B, d + 1)`` float32 spatial-pyramid HOG plus a constant 1 of ``(B, H, W, 3)`` uint8 images."""
        return posebit_features(self.hog, self._check_images(images), batch)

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

    def estimate(self, images, joints2d) -> PosebitEstimate:
        """3D poses from person crops and their unlabelled 2D joints (§6.4, Eq. 6.12–6.14).

        Args:
            images: ``(B, H, W, 3)`` uint8 RGB person crops of :attr:`image_size`.
            joints2d: ``(B, 15, 2)`` pixel positions of the :data:`~.estimate.DETECTOR_JOINTS`
                (order and labels are not used: each point matches its nearest model joint).
        """
        j = self._check_joints(joints2d, len(self._check_images(images)))
        lab, sc = self.top_k(images)
        pr = self.proposals(lab, sc)
        est = estimate_pose(j, pr.poses, pr.weights, n_yaw=self.n_yaw,
                            candidate_joints=pr.joints[:, :, self._det])
        ar = torch.arange(len(j))
        return PosebitEstimate(est.pose, est.yaw, lab[:, 0], lab, sc, pr.index[ar, est.candidate])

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

    def save(self, path: str | Path) -> Path:
        """Write the model into the folder ``path`` (see the module docstring); returns ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.svm.save(path / "ssvm.pt")
        self.database.save(path / "database")
        m = self.medoids
        torch.save({"classes": m.classes, "medoids": m.medoids, "counts": m.counts, "sizes": m.sizes},
                   path / "medoids.pt")
        meta = {"format": FORMAT, "version": VERSION, "settings": self.settings(),
                "posebits": [posebit_to_dict(p) for p in self.posebits], "info": self.info}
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
        try:
            return cls(svm, bits, db, medoids=med, info=meta.get("info"), **kw)
        except (KeyError, TypeError, ValueError) as e:  # ConfigError, ShapeError: ValueErrors
            raise FormatError(mj, f"the parts do not fit together: {e}") from None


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


# ---------------------------------------------------------------------------- training steps
# The steps of the training pipeline (§6.3.2–6.3.4), shared by train_posebit_model and
# scripts/eval_posebits.py.
def posebit_features(hog: SpatialPyramidHOG, images: torch.Tensor, batch: int = 256) -> torch.Tensor:
    """``(N, d + 1)`` float32 spatial-pyramid HOG of ``(N, H, W, 3)`` uint8 images plus a constant 1
    (Eq. 6.2 has no bias), computed ``batch`` images at a time."""
    F = torch.cat([hog(images[i:i + batch]) for i in range(0, len(images), batch)]) if len(images) \
        else torch.zeros(0, hog.feature_dim())
    return torch.cat([F, torch.ones(len(F), 1, dtype=F.dtype)], 1)


def validation_split(motion_names: Sequence[str], categories: Sequence[str], sources: Sequence[str],
                     seed: int = 0) -> torch.Tensor:
    """``(N,)`` bool: the training images (``sources[i]`` = the motion name of image ``i``) held
    out to measure the one-bit SVMs' reliabilities.

    The images of the last motion of each category with at least 3 motions; if that holds out
    none or all, a random quarter (``torch.rand(N, generator=Generator().manual_seed(seed)) < ¼``).

    Raises:
        ConfigError: the images are too few to split.
    """
    cats = list(categories)
    last = {c: name for name, c in zip(motion_names, cats, strict=True)}
    held = {last[c] for c in last if cats.count(c) >= 3}
    val = torch.tensor([s in held for s in sources], dtype=torch.bool)
    if not val.any() or val.all():
        val = torch.rand(len(sources), generator=torch.Generator().manual_seed(seed)) < 0.25
    if val.all() or not val.any():
        raise ConfigError(f"{len(sources)} training images are too few to split off a validation part")
    return val


def fit_one_bit_svms(F: torch.Tensor, y: torch.Tensor, C: float, progress: str | None = None
                     ) -> list[StructuredSVM]:
    """One one-bit :class:`~.ssvm.StructuredSVM` (no pairwise term) per column of ``y (N, M)`` on
    the features ``F (N, d)`` (§6.7.2); ``progress``: a tqdm label (None: no bar)."""
    cols = range(y.shape[1])
    if progress:
        from tqdm import tqdm

        cols = tqdm(cols, desc=progress, unit="posebit")
    return [StructuredSVM(1, F.shape[1], C=C, pairwise=False).fit(F, y[:, [i]], progress=False)
            for i in cols]


@dataclass
class PosebitRanking:
    """Result of :func:`rank_posebits`.

    Attributes:
        svms: the one-bit SVMs, fitted without the validation images.
        predictions: ``(V, M)`` bool, their predictions on the validation images.
        confusion: ``(M, 2, 2)`` float64 confusion counts ``[true, predicted]`` + 1 per cell.
        selection: the greedy selection (:class:`~.selection.SelectionResult`; ``order``: pool
            indices, best first).
    """

    svms: list
    predictions: torch.Tensor
    confusion: torch.Tensor
    selection: SelectionResult

    def validation_accuracy(self, y_val: torch.Tensor) -> torch.Tensor:
        """``(M,)`` float64 accuracy of each posebit on the validation labels ``y_val (V, M)``."""
        return (self.predictions == y_val).double().mean(0)


def rank_posebits(F: torch.Tensor, y: torch.Tensor, val: torch.Tensor, pool: Sequence[Posebit],
                  database: MoCapDatabase, C: float = 10.0, n_select: int = 10, mu: float = 1.0,
                  seed: int = 0, progress: str | None = None) -> PosebitRanking:
    """Rank the ``pool`` by reliability-weighted information gain (§6.3.4).

    One one-bit SVM per pool posebit on the images outside ``val``
    (:func:`fit_one_bit_svms`); their confusion on the ``val`` images (+1 per cell) are the
    reliabilities of the greedy selection ``I = I^C + µ I^R`` of ``n_select`` posebits over the
    database poses (:func:`~.selection.select_posebits`).

    Args:
        F: ``(N, d + 1)`` features (:func:`posebit_features`); y: ``(N, M)`` bool labels of the pool.
        val: ``(N,)`` bool validation images (:func:`validation_split`).
    """
    from .evaluation import stacked_margins

    pool = list(pool)
    svms = fit_one_bit_svms(F[~val], y[~val], C, progress)
    pred = stacked_margins(svms, F[val]) > 0
    conf = torch.ones(len(pool), 2, 2, dtype=torch.float64)  # +1 (Laplace) per cell
    for u in (0, 1):
        for v in (0, 1):
            conf[:, u, v] += ((y[val] == bool(u)) & (pred == bool(v))).sum(0)
    sel = select_posebits(database.posebits(pool), database.joints, conf, n_select=n_select, mu=mu,
                          seed=seed, names=[p.name for p in pool])
    return PosebitRanking(svms, pred, conf, sel)


def fit_pairwise_ssvm(F: torch.Tensor, y: torch.Tensor, order: Sequence[int], pool: Sequence[Posebit],
                      database: MoCapDatabase, C: float, progress: bool = True) -> StructuredSVM:
    """The pairwise structural SVM (Eq. 6.3) over the pool posebits ``order`` (indices, in bit
    order), with the co-occurrence prior of the database posebits, on all training images."""
    bits = [pool[c] for c in order]
    svm = StructuredSVM(len(bits), F.shape[1], C=C, pairwise=True, prior=database.posebits(bits))
    return svm.fit(F, y[:, order], progress=progress)


# ---------------------------------------------------------------------------- training
def train_posebit_model(motions, categories: Sequence[str] | None = None, *,
                        pool: Sequence[Posebit] = THESIS_POOL, n_select: int = 10, per_motion: int = 40,
                        image_size=(128, 64), cells=(8, 16, 32), C: float = 10.0,
                        C_ssvm: float | None = None, mu: float = 1.0, db_step: int = 1,
                        database: MoCapDatabase | None = None, seed: int = 0, progress: bool = True,
                        out_images: str | Path | None = None, **settings) -> tuple[PosebitModel, dict]:
    """Train a :class:`PosebitModel` on motions (§6.3.2–6.3.4, §6.7; ``scripts/eval_posebits.py``).

    1. ``per_motion`` labelled images per motion (:func:`~.render.render_posebit_images`: random
       view, colours, background; labels of every ``pool`` posebit); the MoCap database from the
       motions (every ``db_step``-th frame) unless ``database`` is given.
    2. Features: spatial-pyramid HOG + a constant 1.
    3. One one-bit SVM per pool posebit (C = ``C``) on the training images without a validation
       part (the last motion of each category with ≥ 3 motions, else a seeded random quarter of
       the images); their confusion on the validation images (+1 per cell) are the
       reliabilities of the greedy selection ``I^C + µ I^R`` over the database poses.
    4. The pairwise SSVM (C = ``C_ssvm``, default ``C / n_select``; co-occurrence prior from the
       database posebits) on all training images and the ``n_select`` selected posebits.

    Args:
        motions: thesis31 motions in metres (others are retargeted), unique names.
        categories: one category per motion (default: the motion names).
        out_images: keep the rendered images there (default: a temporary folder).
        settings: ``n_mix``, ``k_codes``, ``tau``, ``n_yaw``, ``medoid_max_points`` of the model.

    Returns:
        ``(model, report)``; ``report`` (JSON-able): ``selected``, ``validation_accuracy`` and
        ``train_label_rate`` per pool posebit, ``train_bit_accuracy`` of the SSVM, ``counts``,
        ``timings_s`` and the settings.
    """
    from ..body.retarget import to_thesis31
    from .render import render_posebit_images

    pool = list(pool)
    if not (isinstance(n_select, int) and 1 <= n_select <= min(MAX_BITS, len(pool))):
        raise ConfigError(f"n_select must be an int in [1, {min(MAX_BITS, len(pool))}], got {n_select!r}")
    names = [m.name for m in motions]
    if not motions or len(set(names)) != len(names):
        raise ConfigError(f"need motions with unique names, got {names}")
    cats = list(categories) if categories is not None else names
    if len(cats) != len(motions):
        raise ConfigError(f"{len(cats)} categories for {len(motions)} motions")
    motions = [to_thesis31(m) for m in motions]
    tm, t0 = {}, time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = render_posebit_images(motions, Path(out_images or tmp) / "train", pool, per_motion,
                                     tuple(image_size), seed)
        ds = load_image_set(root)
        images = ds.read_images()
    tm["render"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    db = database or MoCapDatabase.from_motions(motions, cats, step=db_step)
    hog = SpatialPyramidHOG(cells=tuple(cells), image_size=tuple(image_size))
    F = posebit_features(hog, images)
    y = ds.labels
    tm["database_and_hog"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    val = validation_split(names, cats, ds.meta["sources"], seed)
    rank = rank_posebits(F, y, val, pool, db, C=C, n_select=n_select, mu=mu, seed=seed)
    sel = rank.selection
    tm["one_bit_svms_and_selection"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bits = [pool[c] for c in sel.order]
    C_ssvm = C / n_select if C_ssvm is None else C_ssvm
    svm = fit_pairwise_ssvm(F, y, sel.order, pool, db, C_ssvm, progress)
    tm["pairwise_ssvm"] = time.perf_counter() - t0
    report = {
        "selected": [p.name for p in bits],
        "validation_accuracy": {p.name: float(a) for p, a in zip(pool, rank.validation_accuracy(y[val]),
                                                                  strict=True)},
        "train_label_rate": {p.name: float(r) for p, r in zip(pool, y.double().mean(0), strict=True)},
        "train_bit_accuracy": svm.score(F, y[:, sel.order]).bit_accuracy,
        "counts": {"train_images": len(y), "validation_images": int(val.sum()), "database_poses": len(db),
                   "motions": len(motions)},
        "settings": {"per_motion": per_motion, "C": C, "C_ssvm": C_ssvm, "mu": mu, "seed": seed,
                     "n_select": n_select, "db_step": db_step},
        "timings_s": tm}
    info = {k: report[k] for k in ("selected", "train_bit_accuracy", "counts", "settings")}
    t0 = time.perf_counter()
    model = PosebitModel(svm, bits, db, image_size, cells, info=info, **settings)
    _ = model.medoids  # k-medoids of every posebyte class, stored with the model
    tm["medoids"] = time.perf_counter() - t0
    return model, report


__all__ = ["FORMAT", "ImageMatches", "PosebitEstimate", "PosebitModel", "PosebitRanking",
           "fit_one_bit_svms", "fit_pairwise_ssvm", "posebit_features", "posebit_from_dict",
           "posebit_to_dict", "rank_posebits", "train_posebit_model", "validation_split"]
