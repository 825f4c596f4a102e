"""The arms of the posebits evaluation (``scripts/eval_posebits.py``, issue 15): proposals +
2D-joint fit on a set of frames for any posebit subset, with three errors per arm, and the
frames/s of the default and the thesis pipelines.

Constants: every arm has :data:`BUDGET` candidates per image (the thesis' N·K = 4 × 10) and
:data:`N_YAW` yaws; the pool is :data:`~.definitions.FULL_POOL` (the thesis' 30 posebits, then
the 9 camera posebits: pool indices ``≥ N_THESIS`` are camera posebits).
"""

from __future__ import annotations

import math
import time

import torch

from ..body.kinematics import KinematicChain
from .database import MoCapDatabase, normalise_poses
from .definitions import CAMERA_POOL, FULL_POOL, THESIS_POOL, camera_vectors
from .estimate import project_hypotheses
from .evaluation import (
    estimate_in_chunks,
    joint_errors_mm,
    oracle_errors_mm,
    platt_prob,
    procrustes_errors_mm,
    wrap_angle,
)
from .hog import SpatialPyramidHOG
from .model import posebit_features
from .pipeline import gated_estimate, likelihood_beta, soft_estimate
from .proposals import proposals

N_MIX, K_CODES, TAU, N_YAW, N_SEL = 4, 10, 0.5, 32, 10
BUDGET = N_MIX * K_CODES  # candidates per image of every arm (the thesis' N·K)
POOL = FULL_POOL  # the thesis' 30 posebits + the 9 camera-relative ones
N_THESIS = len(THESIS_POOL)
CELLS = (8, 16, 32)


class Evaluator:
    """3D errors of proposals + 2D-joint fit on a set of frames, for any posebit subset.

    Every arm returns three ``(B,)`` errors (mm, the 15 detector joints, template body):
    ``camera`` — root-centred in the camera frame (estimated yaw against the true one: a yaw flip
    counts; the headline), ``yaw_free`` — the chosen yaw-free code pose ``x*`` against the true
    pose with its yaw removed (the thesis' error, blind to flips), ``procrustes`` — after a
    similarity alignment of the estimate onto the truth (PA-MPJPE; a flip of the whole body is
    aligned away, a left–right mirror is not).

    ``diagnostics[name]`` (named arms): the three means, share of frames whose estimated yaw is
    more than 90° off, the error of the other frames, the error of the best candidate at the true
    yaw (what the proposals allow).

    Args:
        db: MoCap database of the candidates.
        j2d: ``(B, 15, 2)`` unlabelled 2D joints.
        gt: ``(B, D)`` true poses in the estimator's camera frame (:func:`camera_frame_poses`).
        gt_yaw: ``(B,)`` their yaw (rad) in that frame.
        det: template joint indices of the 15 detector joints.
        sigma: 2D noise as a fraction of the person's height: ``β = 1 / (2 (σ h)²)`` per frame.
    """

    def __init__(self, db: MoCapDatabase, j2d, gt, gt_yaw, det: list[int], sigma: float = 0.03,
                 max_points: int = 1000, seed: int = 0):
        self.db, self.j2d, self.gt, self.gt_yaw, self.det = db, j2d, gt, gt_yaw, det
        self.chain = KinematicChain(db.skeleton, torch.float64)
        J = self.chain.joint_positions(gt)
        self.gt_joints = (J - J[:, :1])[:, det]
        self.gt_free = normalise_poses(gt.double(), db.skeleton)
        self.max_points, self.seed = max_points, seed
        self.sigma = sigma
        self.db_cam = camera_vectors(list(CAMERA_POOL), db.joints.double(), db.skeleton).float()
        self.db_bits = db.posebits([p for p in POOL if p.kind != "camera"])  # (N, 30)
        self.diagnostics: dict[str, dict] = {}

    @property
    def beta(self) -> torch.Tensor:
        return likelihood_beta(self.j2d, self.sigma)

    def subset(self, rows) -> Evaluator:
        """The same evaluator on the frames ``rows``."""
        ev = Evaluator.__new__(Evaluator)
        ev.__dict__.update(self.__dict__)
        ev.j2d, ev.gt, ev.gt_yaw = self.j2d[rows], self.gt[rows], self.gt_yaw[rows]
        ev.gt_joints, ev.gt_free = self.gt_joints[rows], self.gt_free[rows]
        ev.diagnostics = {}
        return ev

    def _finish(self, name, est, cand_poses, cand_joints, valid, index=None) -> dict[str, torch.Tensor]:
        pose, yaw, k = est
        ar = torch.arange(len(k))
        # the last arm's estimates: pose (B, D), and (soft arms) the database index (B,)
        self.last_pose, self.last_index = pose, None if index is None else index[ar, k]
        Pe = self.chain.joint_positions(pose.double())
        Pe = (Pe - Pe[:, :1])[:, self.det]
        err = {"camera": 1000.0 * (Pe - self.gt_joints).norm(dim=-1).mean(-1),
               "yaw_free": joint_errors_mm(self.chain, cand_poses[ar, k].double(), self.gt_free, self.det),
               "procrustes": procrustes_errors_mm(Pe, self.gt_joints)}
        if name is not None:
            flip = wrap_angle(yaw.double() - self.gt_yaw).abs() > math.pi / 2
            e = err["camera"]
            self.diagnostics[name] = {
                "error_mm": float(e.mean()), "error_mm_yaw_free": float(err["yaw_free"].mean()),
                "error_mm_procrustes": float(err["procrustes"].mean()),
                "yaw_flip_rate": float(flip.double().mean()),
                "error_mm_without_flips": float(e[~flip].mean()) if (~flip).any() else float("nan"),
                "oracle_error_mm": float(oracle_errors_mm(cand_joints, valid, self.gt_yaw,
                                                          self.gt_joints).mean())}
        return err

    def run(self, index, weights, cam_prob=None, cam_cols=(), name=None) -> dict[str, torch.Tensor]:
        """Candidates ``index`` ``(B, K)`` into the database with ``weights`` ``(B, K)``; camera
        posebits ``cam_cols`` (indices into CAMERA_POOL) with probabilities ``cam_prob`` ``(B, m_c)``."""
        cp = self.db.poses[index]
        cj = self.db.joints[index][:, :, self.det]
        extra = {}
        if len(cam_cols):
            cols = list(cam_cols)
            extra = dict(camera_posebits=[CAMERA_POOL[c] for c in cols],
                         camera_vectors=self.db_cam[index][:, :, cols], camera_prob=cam_prob)
        est = estimate_in_chunks(self.j2d, cp, weights, cj, N_YAW, beta=self.beta, **extra)
        return self._finish(name, est, cp, cj, weights > 0)

    # ------------------------------------------------------------------ arms
    def soft(self, cols, prob, name=None, M: int = BUDGET) -> dict[str, torch.Tensor]:
        """The default pipeline: pool posebits ``cols`` with probabilities ``prob`` ``(B, len(cols))``;
        body posebits weigh the whole database (soft prior, ``M`` candidates), camera posebits the
        (candidate, yaw) hypotheses."""
        cols = list(cols)
        body = [c for c in cols if c < N_THESIS]
        cam = [c - N_THESIS for c in cols if c >= N_THESIS]
        (pose, yaw, k), pr = soft_estimate(self.j2d, prob, [POOL[c] for c in cols], self.db, self.det,
                                           self.sigma, M=M, n_yaw=N_YAW, seed=self.seed,
                                           db_bits=self.db_bits[:, body], db_camera=self.db_cam[:, cam])
        cj = self.db.joints[pr.index][:, :, self.det]
        return self._finish(name, (pose, yaw, k), pr.poses, cj, pr.weights > 0, pr.index)

    def gated(self, cols, labelings, scores, n_mix, cam_prob=None, cam_cols=(), name=None):
        """The thesis' gated proposals (Eq. 6.4–6.6: top ``n_mix`` posebytes × K k-medoids) of the
        body posebits ``cols``, optionally with camera posebits in the estimator."""
        bits = [POOL[c] for c in cols]
        med = self.db.class_medoids(bits, K=K_CODES, max_points=self.max_points)
        pr = proposals(labelings, scores, self.db, bits, N=n_mix, K=K_CODES, tau=TAU, medoids=med)
        return self.run(pr.index, pr.weights, cam_prob, cam_cols, name)

    def gated_independent(self, cols, margins, prob=None, name=None):
        """The one-bit classifiers' gated pipeline (:func:`~.pipeline.gated_estimate`) on pool posebits
        ``cols``: margins ``(B, 39)`` gate the body posebits; camera posebits of ``cols`` (if any)
        weigh the hypotheses with ``prob`` ``(B, 39)``."""
        cols = list(cols)
        bits = [POOL[c] for c in cols]
        body = [c for c in cols if c < N_THESIS]
        cam = [c - N_THESIS for c in cols if c >= N_THESIS]
        if cam and prob is None:
            raise ValueError("camera posebits need their probabilities")
        med = self.db.class_medoids([POOL[c] for c in body], K=K_CODES, max_points=self.max_points)
        p = prob[:, cols] if prob is not None else torch.full(margins[:, cols].shape, 0.5,
                                                             dtype=torch.float64)
        est, pr = gated_estimate(self.j2d, margins[:, cols], p, bits, self.db, self.det, self.sigma, med,
                                 n_mix=N_MIX, tau=TAU, n_yaw=N_YAW, db_camera=self.db_cam[:, cam])
        cj = self.db.joints[pr.index][:, :, self.det]
        return self._finish(name, est, pr.poses, cj, pr.weights > 0, pr.index)

    def medoids(self, n: int, name=None) -> dict[str, torch.Tensor]:
        """No posebits: the ``n`` k-medoids of the whole database, equal weights (``n = K``: the
        thesis' 0 posebits; ``n = BUDGET``: the same-budget baseline)."""
        B = self.j2d.shape[0]
        med = self.db.class_medoids([], K=n, max_points=self.max_points)
        idx = med.medoids[0][: int(med.counts[0])][None].expand(B, -1)
        return self.run(idx, torch.full(idx.shape, 1.0 / idx.shape[1]), name=name)

    def orthographic(self) -> Evaluator:
        """The same frames with ideal 2D joints: the true pose on the template body, projected
        orthographically (the estimator's camera) at the rendered person's height and centre."""
        lo, hi = self.j2d.amin(1), self.j2d.amax(1)
        uv, _ = project_hypotheses(self.gt_joints[:, None].float(), torch.zeros(1), hi[:, 1] - lo[:, 1],
                                   0.5 * (lo + hi))
        ev = self.subset(slice(None))
        ev.j2d = uv[:, 0, 0]
        return ev

    def whole_database(self, name=None) -> dict[str, torch.Tensor]:
        B, N = self.j2d.shape[0], len(self.db)
        cand = self.db.poses[None].expand(B, -1, -1)
        cj = self.db.joints[:, self.det][None].expand(B, -1, -1, -1)
        w = torch.full((B, N), 1.0 / N).expand(B, N)
        est = estimate_in_chunks(self.j2d, cand, w, cj, N_YAW, chunk=8, block=64,
                                 progress="0 posebits (whole database)")
        return self._finish(name, est, cand, cj, torch.ones(1, 1, dtype=torch.bool).expand(B, N))


def time_pipeline(images, model, batch: int) -> dict[str, float]:
    """Frames/s of the default pipeline as :meth:`~.model.PosebitModel.estimate` runs it, and of
    each step (median of 3 runs after a warm-up, ``batch`` frames per call, decoded images and 2D
    joints given): features (HOG + 2D-joint features), classifiers (one-bit SVMs + Platt scaling),
    the model's proposals (soft prior or gate) + the 2D-joint fit with the camera posebits."""
    imgs, j2d = images
    s = model.soft
    model.estimate(imgs[:1], j2d[:1])  # builds the database's camera vectors and posebits once
    steps = {k: 0.0 for k in ("features", "classifiers", "proposals_and_fit")}

    def run():
        for b in range(0, len(imgs), batch):
            t = [time.perf_counter()]
            F = model.features(imgs[b:b + batch], joints2d=j2d[b:b + batch])
            t.append(time.perf_counter())
            margins = s.margins(F)
            prob = platt_prob(margins, s.platt)
            t.append(time.perf_counter())
            model.fit_probabilities(j2d[b:b + batch], margins, prob)
            t.append(time.perf_counter())
            for k, a, c in zip(steps, t[:-1], t[1:], strict=True):
                steps[k] += c - a

    totals = []
    with torch.no_grad():
        run()
        for _ in range(3):
            for k in steps:
                steps[k] = 0.0
            t0 = time.perf_counter()
            run()
            totals.append((time.perf_counter() - t0, dict(steps)))
    total, parts = sorted(totals, key=lambda x: x[0])[1]
    return {"total": len(imgs) / total, **{k: len(imgs) / v for k, v in parts.items()}}


def time_thesis_pipeline(images, svm10, cols, ev: Evaluator, batch: int) -> float:
    """Frames/s of the thesis pipeline, the peer of :func:`time_pipeline`: HOG + 10-bit SSVM top-N
    + gated proposals (N × K k-medoids) + 2D-joint fit (median of 3 runs after a warm-up)."""
    from posenet_hybrid.posebits.estimate import estimate_pose

    bits = [POOL[c] for c in cols]
    med = ev.db.class_medoids(bits, K=K_CODES, max_points=ev.max_points)
    hog = SpatialPyramidHOG(cells=CELLS)
    imgs, j2d = images

    def run():
        for s in range(0, len(imgs), batch):
            F = posebit_features(hog, imgs[s:s + batch], batch)
            lab, sc = svm10.top_k(F, N_MIX)
            pr = proposals(lab, sc, ev.db, bits, N=N_MIX, K=K_CODES, tau=TAU, medoids=med)
            estimate_pose(j2d[s:s + batch], pr.poses, pr.weights, n_yaw=N_YAW,
                          candidate_joints=pr.joints[:, :, ev.det])

    with torch.no_grad():
        run()
        t = []
        for _ in range(3):
            t0 = time.perf_counter()
            run()
            t.append(time.perf_counter() - t0)
    return len(imgs) / sorted(t)[1]


__all__ = ["BUDGET", "CELLS", "Evaluator", "K_CODES", "N_MIX", "N_SEL", "N_THESIS", "N_YAW", "POOL", "TAU",
           "time_pipeline", "time_thesis_pipeline"]
