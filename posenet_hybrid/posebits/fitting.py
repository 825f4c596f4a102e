"""Training a :class:`~.model.PosebitModel` (§6.3.2–6.3.4, §6.7; issue 15): the steps that
:func:`train_posebit_model` and ``scripts/eval_posebits.py`` share.

:func:`validation_split`, :func:`fit_one_bit_svms`, :func:`rank_posebits` (the thesis' criterion,
Eq. 6.7–6.11), :func:`fit_pairwise_ssvm` (Eq. 6.3) and :func:`fit_soft_classifiers` (the default
pipeline's classifiers: selection by the pipeline's own 3D error on validation motions, Platt
scaling, the likelihood's σ).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from ..errors import ConfigError
from .database import MoCapDatabase
from .definitions import FULL_POOL, Posebit
from .hog import SpatialPyramidHOG
from .imageset import load_image_set
from .model import JOINT_WEIGHT, PosebitModel, posebit_features
from .selection import SelectionResult, select_posebits
from .ssvm import MAX_BITS, StructuredSVM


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
def image_frames(iset, motions: dict, template, det_image: Sequence[int], rows=None):
    """``(joints2d (R, 15, 2), true poses (R, D) in the estimator's camera frame, their yaw (R,),
    mocap poses (R, D), camera yaws (R,))`` of the rendered images ``rows`` of ``iset``
    (:func:`~.render.render_posebit_images` metadata; ``motions`` by name; ``det_image``: the
    image set's joint columns of the 15 detector joints)."""
    from ..geometry import so3
    from .database import remove_yaw
    from .evaluation import camera_frame_poses, wrap_angle

    rows = torch.arange(len(iset)) if rows is None else rows
    src, fr = iset.meta["sources"], iset.meta["frames"]
    P = torch.stack([motions[src[i]].poses[fr[i]] for i in rows.tolist()])
    yaw = torch.tensor([iset.meta["yaw"][i] for i in rows.tolist()], dtype=torch.float64)
    _, psi = remove_yaw(so3.exp(P[:, 3:6].double()))
    return (iset.joints2d[rows][:, list(det_image)].float(), camera_frame_poses(P, yaw, template),
            wrap_angle(psi - yaw), P, yaw)


@dataclass
class SoftFit:
    """Result of :func:`fit_soft_classifiers` (pool columns throughout).

    Attributes:
        fit_svms: one-bit SVMs of the pool fitted without the validation images.
        margins_val: ``(V, M)`` their margins on the validation images.
        platt: ``(M, 2)`` Platt parameters fitted on those.
        selection: the greedy selection by the pipeline's 3D error (``order``: pool indices).
        sigma: the likelihood's σ chosen on the validation frames.
        proposals: ``"soft"`` or ``"gated"``, whichever (with its σ) had the lower validation
            error; ``proposals_error`` the errors (mm) of both by σ (``sigma_error``: the soft
            prior's).
        svms: the one-bit SVMs retrained on all training images.
        weights: ``(M, d)`` float64 hyperplanes of ``svms``.
    """

    fit_svms: list
    margins_val: torch.Tensor
    platt: torch.Tensor
    selection: SelectionResult
    sigma: float
    svms: list
    weights: torch.Tensor
    proposals: str
    proposals_error: dict

    @property
    def sigma_error(self) -> dict:
        """The soft prior's validation errors (mm) by σ."""
        return self.proposals_error["soft"]

    def classifiers(self, pool: Sequence[Posebit], n: int, joint_weight: float, budget: int = 40,
                    seed: int = 0, proposals: str | None = None):
        """:class:`~.pipeline.SoftClassifiers` of the first ``n`` selected posebits (``proposals``:
        ``"soft"`` or ``"gated"``, default the validation's choice :attr:`proposals`)."""
        from .pipeline import SoftClassifiers

        cols = self.selection.order[:n]
        return SoftClassifiers(tuple(pool[c] for c in cols), self.weights[cols], self.platt[cols],
                               self.sigma, budget, seed, joint_weight, proposals or self.proposals)


def fit_soft_classifiers(F: torch.Tensor, y: torch.Tensor, val: torch.Tensor, frames_val,
                         db_fit: MoCapDatabase, det: Sequence[int], pool: Sequence[Posebit] = FULL_POOL,
                         C: float = 10.0,
                         n_rank: int = 15, shortlist: int = 12, sigmas=(0.02, 0.03, 0.05),
                         n_select: int = 10, fit_svms: list | None = None, seed: int = 0,
                         progress: bool = True, evaluator=None) -> SoftFit:
    """The default pipeline's classifiers (issue 15): one-bit SVMs, Platt scaling, selection by
    the pipeline's own camera-frame 3D error, σ.

    1. One one-bit SVM per pool posebit on the images outside ``val`` (or ``fit_svms``); their
       margins on the ``val`` images are Platt-scaled.
    2. Greedy selection of ``n_rank`` posebits, each step adding the one that lowers the mean 3D
       error of :func:`~.pipeline.soft_estimate` on the validation frames most (the
       classifiers' real probabilities, database ``db_fit`` without the validation motions;
       after the first step a ``shortlist`` is re-scored); σ = 0.03 during the selection,
       then, for the first ``n_select``, the proposals (the soft prior or the gate of
       :func:`~.pipeline.gated_estimate`) and the σ of ``sigmas`` with the least error.
    3. The one-bit SVMs retrained on all images.

    Args:
        F: ``(N, d)`` features; y: ``(N, M)`` bool labels of ``pool``; val: ``(N,)`` bool.
        frames_val: ``(rows, joints2d, gt, gt_yaw)`` of validation frames: ``rows`` ``(V',)``
            indices into ``val``'s true rows, the rest as :class:`~.eval_arms.Evaluator` takes them.
        det: database-skeleton indices of the 15 detector joints.
        evaluator: optional prebuilt :class:`~.eval_arms.Evaluator` of the validation frames.
    """
    from .eval_arms import Evaluator
    from .evaluation import platt_fit, platt_prob
    from .pipeline import margins_of, one_bit_weights
    from .selection import select_by_error

    pool = list(pool)
    if fit_svms is None:
        fit_svms = fit_one_bit_svms(F[~val], y[~val], C, "one-bit SVMs (fit split)" if progress else None)
    m_val = margins_of(F[val], one_bit_weights(fit_svms))
    platt = platt_fit(m_val, y[val])
    rows, j2d, gt, gyaw = frames_val
    prob_v = platt_prob(m_val[rows], platt)
    ev = evaluator or Evaluator(db_fit, j2d, gt, gyaw, list(det), sigma=0.03, seed=seed)
    ev.sigma = 0.03
    sel = select_by_error(lambda c: float(ev.soft(c, prob_v[:, c])["camera"].mean()), len(pool),
                          n_rank, progress="selection by 3D error (validation)" if progress else None,
                          shortlist=shortlist)
    cols = sel.order[:n_select]
    err = {"soft": {}, "gated": {}}
    for sg in sigmas:
        ev.sigma = sg
        err["soft"][sg] = float(ev.soft(cols, prob_v[:, cols])["camera"].mean())
        err["gated"][sg] = float(ev.gated_independent(cols, m_val[rows], prob_v)["camera"].mean())
    kind, sigma = min(((k, sg) for k in err for sg in sigmas), key=lambda t: err[t[0]][t[1]])
    ev.sigma = sigma
    svms = fit_one_bit_svms(F, y, C, "one-bit SVMs (all training)" if progress else None)
    return SoftFit(fit_svms, m_val, platt, sel, sigma, svms, one_bit_weights(svms), kind, err)


def build_database(motions, categories, template=None, step: int = 1, min_distance: float = 0.03,
                   mirrors: bool = True) -> MoCapDatabase:
    """The default MoCap database (issue 15): every ``step``-th frame of the motions,
    min-distance subsampled (``min_distance`` m RMS joint distance; 0: off), with mirrored copies."""
    db = MoCapDatabase.from_motions(motions, categories, step=step, template=template)
    if min_distance > 0:
        db = db.subsample(min_distance)
    return db.with_mirrors() if mirrors else db


def train_posebit_model(motions, categories: Sequence[str] | None = None, *,
                        pool: Sequence[Posebit] = FULL_POOL, n_select: int = 10, per_motion: int = 40,
                        image_size=(128, 64), cells=(8, 16, 32), C: float = 10.0,
                        C_ssvm: float | None = None, mu: float = 1.0, db_step: int = 1,
                        database: MoCapDatabase | None = None, seed: int = 0, progress: bool = True,
                        out_images: str | Path | None = None, joint_weight: float = JOINT_WEIGHT,
                        selection_frames: int = 120, **settings) -> tuple[PosebitModel, dict]:
    """Train a :class:`PosebitModel` with both pipelines on motions (§6.3.2–6.3.4, §6.7, issue 15;
    the steps of ``scripts/eval_posebits.py``).

    1. ``per_motion`` labelled images per motion (:func:`~.render.render_posebit_images`: random
       view, colours, background; labels of every ``pool`` posebit, camera posebits towards each
       image's camera); the MoCap database (:func:`build_database`: every ``db_step``-th frame,
       min-distance subsampled, mirrored) unless ``database`` is given.
    2. Features: HOG + ``joint_weight`` × 2D-joint features + 1 (soft); HOG + 1 (gated SSVM).
    3. Validation part: the last motion of each category with ≥ 3 motions, else a seeded random
       quarter of the images (:func:`validation_split`).
    4. Soft pipeline (the default): :func:`fit_soft_classifiers` on ``selection_frames``
       validation frames (database without the validation motions when they are whole motions).
    5. Gated pipeline (the thesis' option): one-bit SVMs over HOG rank the body posebits of the
       pool by ``I^C + µ I^R`` (:func:`rank_posebits`), the pairwise SSVM (C = ``C_ssvm``,
       default ``C / n_select``) on all training images and the ``n_select`` ranked first.

    Args:
        motions: thesis31 motions in metres (others are retargeted), unique names.
        categories: one category per motion (default: the motion names).
        out_images: keep the rendered images there (default: a temporary folder).
        settings: ``n_mix``, ``k_codes``, ``tau``, ``n_yaw``, ``medoid_max_points`` of the model.

    Returns:
        ``(model, report)``; ``report`` (JSON-able): ``selected`` (soft), ``selected_gated``,
        ``validation_accuracy`` and ``train_label_rate`` per pool posebit, ``train_bit_accuracy``
        of the SSVM, ``sigma``, ``counts``, ``timings_s`` and the settings.
    """
    from ..body.presets import thesis31
    from ..body.retarget import to_thesis31
    from .estimate import DETECTOR_JOINTS
    from .render import render_posebit_images

    pool = list(pool)
    body = [i for i, p in enumerate(pool) if p.kind != "camera"]
    if not (isinstance(n_select, int) and 1 <= n_select <= min(MAX_BITS, len(body))):
        raise ConfigError(f"n_select must be an int in [1, {min(MAX_BITS, len(body))}], got {n_select!r}")
    names = [m.name for m in motions]
    if not motions or len(set(names)) != len(names):
        raise ConfigError(f"need motions with unique names, got {names}")
    cats = list(categories) if categories is not None else names
    if len(cats) != len(motions):
        raise ConfigError(f"{len(cats)} categories for {len(motions)} motions")
    motions = [to_thesis31(m) for m in motions]
    template = thesis31()
    tm, t0 = {}, time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = render_posebit_images(motions, Path(out_images or tmp) / "train", pool, per_motion,
                                     tuple(image_size), seed)
        ds = load_image_set(root)
        images = ds.read_images()
    tm["render"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    val = validation_split(names, cats, ds.meta["sources"], seed)
    val_motions = set(ds.meta["sources"][i] for i in torch.nonzero(val).flatten().tolist())
    whole = all(all(s != n for s, v in zip(ds.meta["sources"], val.tolist(), strict=True) if not v)
                for n in val_motions)  # validation = whole motions (not a random quarter)
    db = database or build_database(motions, cats, template, step=db_step)
    db_fit = db
    if database is None and whole:
        keep = [(m, c) for m, c in zip(motions, cats, strict=True) if m.name not in val_motions]
        db_fit = build_database([m for m, _ in keep], [c for _, c in keep], template, step=db_step)
    hog = SpatialPyramidHOG(cells=tuple(cells), image_size=tuple(image_size))
    jn = ds.meta["joint_names"]
    det_img = [jn.index(j) for j in DETECTOR_JOINTS]
    det = [template.joint_index(j) for j in DETECTOR_JOINTS]
    F_hog = posebit_features(hog, images)
    F = posebit_features(hog, images, joints2d=ds.joints2d[:, det_img].float(), joint_weight=joint_weight) \
        if joint_weight > 0 else F_hog
    y = ds.labels
    tm["database_and_features"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    vrows = torch.nonzero(val).flatten()
    g = torch.Generator().manual_seed(seed + 5)
    vsel = torch.randperm(len(vrows), generator=g)[:selection_frames]
    j2d_v, gt_v, yaw_v, _, _ = image_frames(ds, {m.name: m for m in motions}, template, det_img, vrows[vsel])
    fit = fit_soft_classifiers(F, y, val, (vsel, j2d_v, gt_v, yaw_v), db_fit, det, pool, C=C,
                               n_rank=n_select, n_select=n_select, seed=seed, progress=progress)
    soft = fit.classifiers(pool, n_select, joint_weight, seed=seed)
    tm["soft_classifiers"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bpool = [pool[i] for i in body]
    rank = rank_posebits(F_hog, y[:, body], val, bpool, db, C=C, n_select=n_select, mu=mu, seed=seed)
    bits = [bpool[c] for c in rank.selection.order]
    C_ssvm = C / n_select if C_ssvm is None else C_ssvm
    svm = fit_pairwise_ssvm(F_hog, y[:, body], rank.selection.order, bpool, db, C_ssvm, progress)
    tm["gated_ssvm"] = time.perf_counter() - t0
    from .evaluation import stacked_margins

    val_acc = ((stacked_margins(fit.fit_svms, F[val]) > 0) == y[val]).double().mean(0)
    report = {
        "selected": [p.name for p in soft.posebits],
        "selected_gated": [p.name for p in bits],
        "sigma": fit.sigma,
        "proposals": fit.proposals,
        "proposals_validation_error_mm": fit.proposals_error,
        "validation_accuracy": {p.name: float(a) for p, a in zip(pool, val_acc, strict=True)},
        "train_label_rate": {p.name: float(r) for p, r in zip(pool, y.double().mean(0), strict=True)},
        "train_bit_accuracy": svm.score(F_hog, y[:, body][:, rank.selection.order]).bit_accuracy,
        "counts": {"train_images": len(y), "validation_images": int(val.sum()), "database_poses": len(db),
                   "motions": len(motions), "selection_frames": len(vsel)},
        "settings": {"per_motion": per_motion, "C": C, "C_ssvm": C_ssvm, "mu": mu, "seed": seed,
                     "n_select": n_select, "db_step": db_step, "joint_weight": joint_weight},
        "timings_s": tm}
    info = {k: report[k] for k in ("selected", "selected_gated", "sigma", "proposals", "train_bit_accuracy",
                                   "counts", "settings")}
    t0 = time.perf_counter()
    model = PosebitModel(svm, bits, db, image_size, cells, info=info, soft=soft, **settings)
    _ = model.medoids  # k-medoids of every posebyte class, stored with the model
    tm["medoids"] = time.perf_counter() - t0
    return model, report


__all__ = ["PosebitRanking", "fit_one_bit_svms", "fit_pairwise_ssvm", "rank_posebits", "train_posebit_model",
           "validation_split", "SoftFit", "build_database", "fit_soft_classifiers", "image_frames"]
