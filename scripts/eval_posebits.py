"""Posebits evaluation (thesis §6.8, Fig. 6.9–6.12) on rendered images of real motion capture.

    python scripts/eval_posebits.py --mocap FILE... [--test-mocap FILE...] --out DIR
                                    [--write RESULTS.md] [--quick] [--procedural]

1. Motions are read (``read_mocap``), subsampled to ``--render-fps`` and retargeted to thesis31.
   Test motions are ``--test-mocap``, else the last file (by name) of every motion category
   with at least two files (category = the file's folder name); they stay out of the MoCap
   database and of the training images.
2. Labelled person images (:func:`render_posebit_images`, 128×64, random view, colours and
   background; labels of all 30 posebits of ``THESIS_POOL``) of the training and test motions;
   the MoCap database (§6.5) from the training motions at ``--db-fps``.
3. Spatial-pyramid HOG (8, 16, 32 px cells) plus a constant feature (the SSVM has no bias).
4. One one-bit structural SVM per pool posebit (§6.7.2) on the training images without the
   validation motions (the last training file of each category with ≥ 3); their confusion
   matrices on the validation images are the reliabilities of the greedy selection
   ``I = I^C + µ I^R`` (§6.3.4) over the database poses. Then the one-bit SVMs are retrained
   on all training images, and the pairwise SSVM (Eq. 6.3, co-occurrence prior from the MoCap
   posebits) is trained on the 10 selected posebits.
5. 3D pose from the unlabelled 2D joints of the image (15 HumanEva-like joints, §6.7.3) and the
   proposals of the top N = 4 posebytes (K = 10 code poses, τ = 0.5, 32 yaws). 3D error: mean
   error of those 15 joints (mm), template body, root-centred, after the estimated yaw,
   against the true pose seen under the true yaw.

Reported (``summary.md``, ``summary.json``, ``fig6_9.png`` … ``fig6_12.png`` in ``--out``):
Fig. 6.9 error per category for the 10 selected posebits (pairwise SSVM, and the one-bit SVMs),
the mean of ``--random-subsets`` random subsets of 10 (one-bit SVMs: the SSVM without
co-occurrence term splits into them, so every subset is ranked without retraining), and the
true posebits (one mixture component at the image's true posebyte); Fig. 6.10/6.11 test
accuracy per posebit (beside a constant predictor); Fig. 6.12 error vs number of selected
posebits 0…15 (0: the whole database, uniform weights); frames/s of HOG + SSVM top-4 +
proposals + 2D-joint fit. To tell where the error comes from: the share of frames whose
estimated yaw is > 90° off, the error of the best candidate at the true yaw, the accuracy by
view and vs the number of training images.

Default: 7 categories' files give about 3,500 training and 420 test images (150 / 60 per
file at 60 fps), about 10 minutes on one core; ``--quick``: 12 / 6 per file at 15 fps, 4 random
subsets, about a minute. ``--procedural`` replaces the mocap by built-in procedural motions
(smoke test only: its test motions repeat the training ones at another frame rate).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
from tqdm import tqdm

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.evaluation.benchmarks import cpu_model, update_benchmarks_section
from posenet_hybrid.evaluation.posebits_report import markdown, plots
from posenet_hybrid.geometry import so3
from posenet_hybrid.posebits.database import MoCapDatabase, remove_yaw
from posenet_hybrid.posebits.definitions import THESIS_POOL
from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS, project_hypotheses
from posenet_hybrid.posebits.evaluation import (
    camera_frame_poses,
    estimate_in_chunks,
    independent_top_k,
    joint_errors_mm,
    oracle_errors_mm,
    stacked_margins,
    view_angle,
    wrap_angle,
)
from posenet_hybrid.posebits.hog import SpatialPyramidHOG
from posenet_hybrid.posebits.imageset import load_image_set
from posenet_hybrid.posebits.model import (
    fit_one_bit_svms,
    fit_pairwise_ssvm,
    posebit_features,
    rank_posebits,
    validation_split,
)
from posenet_hybrid.posebits.proposals import proposals
from posenet_hybrid.posebits.render import render_posebit_images

SECTION = "Posebits (Fig. 6.9–6.12)"
N_MIX, K_CODES, TAU, N_YAW, N_SEL = 4, 10, 0.5, 32, 10
CELLS = (8, 16, 32)
DEFAULTS = dict(train_per_file=150, test_per_file=60, render_fps=60.0, db_fps=15.0, random_subsets=20)
QUICK = dict(train_per_file=12, test_per_file=6, render_fps=15.0, db_fps=7.5, random_subsets=4)


# ----------------------------------------------------------------------------- data
def category_of(path) -> str:
    """Motion category of a mocap file: its folder name (``.../train/walking/walking_1.txt`` → walking)."""
    return Path(path).parent.name


def split_files(train: list[Path], test: list[Path] | None) -> tuple[list[Path], list[Path]]:
    """``(train, test)``: ``test`` as given, else the last file of each category with ≥ 2 files."""
    if test:
        return train, test
    by_cat: dict[str, list[Path]] = {}
    for f in sorted(train, key=lambda p: (category_of(p), p.name)):
        by_cat.setdefault(category_of(f), []).append(f)
    held = [fs[-1] for fs in by_cat.values() if len(fs) >= 2]
    if not held:
        raise ConfigError("no category has two files: pass --test-mocap")
    return [f for f in train if f not in held], held


def load_motions(paths: list[Path], fps: float):
    """thesis31 motions (retargeted, subsampled to about ``fps``) named by file stem, and categories."""
    from posenet_hybrid.body.formats import read_motion
    from posenet_hybrid.body.retarget import to_thesis31

    out = []
    for p in tqdm(paths, desc="read + retarget", unit="file"):
        m = read_motion(p)
        m = to_thesis31(m.slice(0, None, max(1, int(round(m.fps / fps)))))
        m.name = p.stem
        out.append(m)
    names = [m.name for m in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"mocap file names must be unique (stems are the motion names): {names}")
    return out, [category_of(p) for p in paths]


def procedural_motions(fps: float, kinds):
    """Smoke-test data: built-in procedural motions (train) and shorter ones at another rate (test)."""
    from posenet_hybrid.data.procedural import procedural_motion

    train = [procedural_motion(k, seconds=4.0, fps=fps) for k in kinds]
    test = [procedural_motion(k, seconds=2.0, fps=0.77 * fps) for k in kinds]
    for m in test:
        m.name = f"{m.name}_test"
    return (train, list(kinds)), (test, list(kinds))


# ----------------------------------------------------------------------------- evaluation
class Evaluator:
    """3D errors of proposals + 2D-joint fit on the test images, for any posebit subset.

    ``diagnostics[name]`` (for named runs): mean error, share of frames whose estimated yaw is
    more than 90° off, the error of the other frames, and the error of the best candidate at the
    true yaw (what the proposals allow).
    """

    def __init__(self, db: MoCapDatabase, j2d, gt, gt_yaw, det: list[int], max_points: int = 1000):
        self.db, self.j2d, self.gt, self.gt_yaw, self.det = db, j2d, gt, gt_yaw, det
        self.chain = KinematicChain(db.skeleton, torch.float64)
        J = self.chain.joint_positions(gt)
        self.gt_joints = (J - J[:, :1])[:, det]
        self.max_points = max_points
        self.diagnostics: dict[str, dict] = {}

    def _finish(self, name, est, cand_joints, valid) -> torch.Tensor:
        pose, yaw, _ = est
        err = joint_errors_mm(self.chain, pose, self.gt, self.det)
        if name is not None:
            flip = wrap_angle(yaw.double() - self.gt_yaw).abs() > math.pi / 2
            self.diagnostics[name] = {
                "error_mm": float(err.mean()), "yaw_flip_rate": float(flip.double().mean()),
                "error_mm_without_flips": float(err[~flip].mean()) if (~flip).any() else float("nan"),
                "oracle_error_mm": float(oracle_errors_mm(cand_joints, valid, self.gt_yaw,
                                                          self.gt_joints).mean())}
        return err

    def errors(self, cols, labelings, scores, n_mix, name=None) -> torch.Tensor:
        bits = [THESIS_POOL[c] for c in cols]
        med = self.db.class_medoids(bits, K=K_CODES, max_points=self.max_points)
        pr = proposals(labelings, scores, self.db, bits, N=n_mix, K=K_CODES, tau=TAU, medoids=med)
        cj = pr.joints[:, :, self.det]
        return self._finish(name, estimate_in_chunks(self.j2d, pr.poses, pr.weights, cj, N_YAW),
                            cj, pr.weights > 0)

    def independent(self, cols, margins, name=None) -> torch.Tensor:
        n = min(N_MIX, 2 ** len(cols))
        lab, sc = independent_top_k(margins[:, cols], n)
        return self.errors(cols, lab, sc, n, name)

    def ground_truth(self, cols, labels, name=None) -> torch.Tensor:
        B = labels.shape[0]
        return self.errors(cols, labels[:, cols][:, None], torch.zeros(B, 1), 1, name)

    def orthographic(self) -> Evaluator:
        """The same test frames with ideal 2D joints: the true pose on the template body, projected
        orthographically (the estimator's camera) at the rendered person's height and centre."""
        lo, hi = self.j2d.amin(1), self.j2d.amax(1)
        uv, _ = project_hypotheses(self.gt_joints[:, None].float(), torch.zeros(1), hi[:, 1] - lo[:, 1],
                                   0.5 * (lo + hi))
        return Evaluator(self.db, uv[:, 0, 0], self.gt, self.gt_yaw, self.det, self.max_points)

    def uniform(self, n: int, seed: int, name=None) -> torch.Tensor:
        """``n`` database poses drawn uniformly per frame, equal weights (0 posebits, same budget)."""
        B = self.j2d.shape[0]
        g = torch.Generator().manual_seed(seed)
        idx = torch.stack([torch.randperm(len(self.db), generator=g)[:n] for _ in range(B)])
        cj = self.db.joints[idx][:, :, self.det]
        est = estimate_in_chunks(self.j2d, self.db.poses[idx], torch.full(idx.shape, 1.0 / n), cj, N_YAW)
        return self._finish(name, est, cj, torch.ones(idx.shape, dtype=torch.bool))

    def whole_database(self, name=None) -> torch.Tensor:
        B, N = self.j2d.shape[0], len(self.db)
        cand = self.db.poses[None].expand(B, -1, -1)
        cj = self.db.joints[:, self.det][None].expand(B, -1, -1, -1)
        w = torch.full((B, N), 1.0 / N).expand(B, N)
        est = estimate_in_chunks(self.j2d, cand, w, cj, N_YAW, chunk=8, block=64,
                                 progress="0 posebits (whole database)")
        return self._finish(name, est, cj, torch.ones(1, 1, dtype=torch.bool).expand(B, N))


def time_pipeline(images, svm, cols, db, det, batch: int, max_points: int = 1000) -> dict[str, float]:
    """Frames/s of HOG + SSVM top-4 + proposals + 2D-joint fit and of each step (median of 3 runs,
    ``batch`` frames per call, 2D joints from the image set; images already decoded)."""
    from posenet_hybrid.posebits.estimate import estimate_pose

    bits = [THESIS_POOL[c] for c in cols]
    med = db.class_medoids(bits, K=K_CODES, max_points=max_points)
    hog = SpatialPyramidHOG(cells=CELLS)
    imgs, j2d = images
    steps = {k: 0.0 for k in ("hog", "ssvm_top_k", "proposals", "estimate")}

    def run():
        for s in range(0, len(imgs), batch):
            t = [time.perf_counter()]
            F = posebit_features(hog, imgs[s:s + batch], batch)
            t.append(time.perf_counter())
            lab, sc = svm.top_k(F, N_MIX)
            t.append(time.perf_counter())
            pr = proposals(lab, sc, db, bits, N=N_MIX, K=K_CODES, tau=TAU, medoids=med)
            t.append(time.perf_counter())
            estimate_pose(j2d[s:s + batch], pr.poses, pr.weights, n_yaw=N_YAW,
                          candidate_joints=pr.joints[:, :, det])
            t.append(time.perf_counter())
            for k, a, b in zip(steps, t[:-1], t[1:], strict=True):
                steps[k] += b - a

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


def by_group(values: torch.Tensor, groups: list[str]) -> dict[str, float]:
    out = {g: float(values[[i for i, x in enumerate(groups) if x == g]].double().mean())
           for g in sorted(set(groups))}
    out["average"] = float(values.double().mean())
    return out


# ----------------------------------------------------------------------------- main
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mocap", nargs="+", type=Path, help="training (and test) mocap files")
    ap.add_argument("--test-mocap", nargs="+", type=Path, help="test mocap files (default: split)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--write", type=Path, help=f"update the '## {SECTION}' section of this file")
    ap.add_argument("--quick", action="store_true", help="about 1 minute smoke version")
    ap.add_argument("--procedural", action="store_true", help="built-in procedural motions (smoke test)")
    ap.add_argument("--train-per-file", type=int)
    ap.add_argument("--test-per-file", type=int)
    ap.add_argument("--render-fps", type=float)
    ap.add_argument("--db-fps", type=float)
    ap.add_argument("--random-subsets", type=int)
    ap.add_argument("--C", type=float, default=10.0, help="C of the one-bit SVMs")
    ap.add_argument("--C-ssvm", type=float, help="C of the 10-bit SSVM (default C / 10: its Hamming "
                    "slack sums over the 10 bits)")
    ap.add_argument("--mu", type=float, default=1.0, help="weight µ of the reliability gain")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    for k, v in (QUICK if args.quick else DEFAULTS).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.C_ssvm is None:
        args.C_ssvm = args.C / N_SEL
    if not args.procedural and not args.mocap:
        ap.error("--mocap is required (or --procedural)")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    tm: dict[str, float] = {}
    t_all = t0 = time.perf_counter()

    # 1. motions ------------------------------------------------------------------
    if args.procedural:
        from posenet_hybrid.data.procedural import MOTIONS

        (train_m, train_c), (test_m, test_c) = procedural_motions(
            args.render_fps, MOTIONS[:3] if args.quick else MOTIONS)
        train_files = [f"procedural:{m.name}" for m in train_m]
        test_files = [f"procedural:{m.name}" for m in test_m]
    else:
        tr, te = split_files(list(args.mocap), args.test_mocap)
        train_files, test_files = [str(p) for p in tr], [str(p) for p in te]
        train_m, train_c = load_motions(tr, args.render_fps)
        test_m, test_c = load_motions(te, args.render_fps)
        shared = {m.name for m in train_m} & {m.name for m in test_m}
        if shared:
            raise ConfigError(f"test motions must not be training motions (file stems {sorted(shared)})")
    cat_of = {m.name: c for m, c in zip(train_m + test_m, train_c + test_c, strict=True)}
    motion_of = {m.name: m for m in train_m + test_m}
    tm["read_retarget"] = time.perf_counter() - t0

    # 2. database and images ----------------------------------------------------
    t0 = time.perf_counter()
    template = thesis31()
    db = MoCapDatabase.from_motions(train_m, train_c, step=max(1, int(round(args.render_fps / args.db_fps))),
                                    template=template)
    tm["database"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tr_dir = render_posebit_images(train_m, out / "images" / "train", per_motion=args.train_per_file,
                                   seed=args.seed)
    te_dir = render_posebit_images(test_m, out / "images" / "test", per_motion=args.test_per_file,
                                   seed=args.seed + 1)
    tm["render"] = time.perf_counter() - t0
    tr_set, te_set = load_image_set(tr_dir), load_image_set(te_dir)
    names = [p.name for p in THESIS_POOL]
    y_tr, y_te = tr_set.labels, te_set.labels
    src_tr, src_te = tr_set.meta["sources"], te_set.meta["sources"]
    cats_te = [cat_of[s] for s in src_te]

    # 3. features -----------------------------------------------------------------
    t0 = time.perf_counter()
    te_images = te_set.read_images()
    hog = SpatialPyramidHOG(cells=CELLS)
    F_tr, F_te = posebit_features(hog, tr_set.read_images()), posebit_features(hog, te_images)
    tm["hog"] = time.perf_counter() - t0

    # 4. one-bit SVMs, selection, final classifiers ---------------------------------
    t0 = time.perf_counter()
    val = validation_split([m.name for m in train_m], train_c, src_tr, args.seed)
    n_rank = min(15, len(names))
    ranking = rank_posebits(F_tr, y_tr, val, THESIS_POOL, db, C=args.C, n_select=n_rank, mu=args.mu,
                            seed=args.seed, progress="one-bit SVMs (fit split)")
    val_acc = ranking.validation_accuracy(y_tr[val])
    order = ranking.selection.order
    sel10 = order[:N_SEL]
    learning = {}  # test accuracy of the one-bit SVMs vs number of training images
    g = torch.Generator().manual_seed(args.seed + 3)
    perm = torch.randperm(len(y_tr), generator=g)
    for frac in (0.25, 0.5):
        sub = perm[: max(2, int(frac * len(y_tr)))]
        part = fit_one_bit_svms(F_tr[sub], y_tr[sub], args.C, f"one-bit SVMs ({frac:.0%} of training)")
        learning[str(len(sub))] = float(((stacked_margins(part, F_te) > 0) == y_te).double().mean())
    svms = fit_one_bit_svms(F_tr, y_tr, args.C, "one-bit SVMs (all training)")
    margins = stacked_margins(svms, F_te)
    pred_te = margins > 0
    acc = (pred_te == y_te).double().mean(0)
    learning[str(len(y_tr))] = float(acc.mean())
    const = torch.where(y_tr.double().mean(0) >= 0.5, y_te.double().mean(0), 1 - y_te.double().mean(0))
    tm["one_bit_svms_and_selection"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    svm10 = fit_pairwise_ssvm(F_tr, y_tr, sel10, THESIS_POOL, db, args.C_ssvm, progress=True)
    lab10, sc10 = svm10.top_k(F_te, N_MIX)
    pred10 = lab10[:, 0]
    acc10 = (pred10 == y_te[:, sel10]).double().mean(0)
    tm["pairwise_ssvm"] = time.perf_counter() - t0

    # 5. pose estimation ----------------------------------------------------------
    t0 = time.perf_counter()
    jn = te_set.meta["joint_names"]
    det_img = [jn.index(j) for j in DETECTOR_JOINTS]
    det = [template.joint_index(j) for j in DETECTOR_JOINTS]
    j2d = te_set.joints2d[:, det_img].float()
    poses_te = torch.stack([motion_of[s].poses[f]
                            for s, f in zip(src_te, te_set.meta["frames"], strict=True)])
    yaw_te = torch.tensor(te_set.meta["yaw"], dtype=torch.float64)
    _, psi_te = remove_yaw(so3.exp(poses_te[:, 3:6].double()))
    ev = Evaluator(db, j2d, camera_frame_poses(poses_te, yaw_te, template), psi_te - yaw_te, det)
    err = {"selected10": ev.errors(sel10, lab10, sc10, N_MIX, name="10 selected, SSVM"),
           "selected10_one_bit": ev.independent(sel10, margins, name="10 selected, one-bit SVMs"),
           "gt10": ev.ground_truth(sel10, y_te, name="true posebits of the 10 selected")}
    ortho = ev.orthographic()  # the same frames with ideal 2D joints (estimator's camera and body)
    ortho.errors(sel10, lab10, sc10, N_MIX, name="ideal orthographic 2D joints: 10 selected, SSVM")
    ortho.ground_truth(sel10, y_te, name="ideal orthographic 2D joints: true posebits of the 10 selected")
    ortho.whole_database(name="ideal orthographic 2D joints: no posebits, whole database")
    g = torch.Generator().manual_seed(args.seed + 7)
    subsets = [sorted(torch.randperm(len(names), generator=g)[:N_SEL].tolist())
               for _ in range(args.random_subsets)]
    rand = torch.stack([ev.independent(s, margins) for s in tqdm(subsets, desc="random subsets")])
    rand_gt = torch.stack([ev.ground_truth(s, y_te) for s in subsets])
    err["random10_mean"] = rand.mean(0)
    B = j2d.shape[0]
    # 0 posebits as the thesis evaluates it (Fig. 6.12): one class, the K code poses of the whole database
    err["no_posebits"] = ev.errors([], torch.zeros(B, 1, 0, dtype=torch.bool), torch.zeros(B, 1), 1,
                                   name=f"no posebits, {K_CODES} code poses of the whole database")
    err["whole_database"] = ev.whole_database(name="no posebits, whole database")
    curve = [err["no_posebits"]]
    err["uniform40"] = ev.uniform(N_MIX * K_CODES, args.seed + 11,
                                  name=f"no posebits, {N_MIX * K_CODES} uniform database poses")
    curve_gt = [curve[0]]
    for k in tqdm(range(1, n_rank + 1), desc="error vs number of posebits"):
        curve.append(ev.independent(order[:k], margins))
        curve_gt.append(ev.ground_truth(order[:k], y_te))
    ev.diagnostics.update(ortho.diagnostics)
    tm["pose_estimation"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fps = time_pipeline((te_images, j2d), svm10, sel10, db, det, batch=64)
    fps1 = time_pipeline((te_images[:32], j2d[:32]), svm10, sel10, db, det, batch=1)["total"]
    tm["timing"] = time.perf_counter() - t0
    tm["total"] = time.perf_counter() - t_all

    # 6. report --------------------------------------------------------------------
    view = view_angle(poses_te, yaw_te).abs()
    q = math.pi / 4
    sectors = {"front (<45°)": view < q, "side (45–135°)": (view >= q) & (view <= 3 * q),
               "back (>135°)": view > 3 * q}
    rel = torch.tensor([p.kind == "relative" for p in THESIS_POOL])
    correct = (pred_te == y_te).double()
    acc_view = {k: {"relative": float(correct[v][:, rel].mean()), "other": float(correct[v][:, ~rel].mean()),
                    "images": int(v.sum())} for k, v in sectors.items() if v.any()}
    summary = {
        "accuracy_mean": float(acc.mean()),
        "accuracy_per_posebit": dict(zip(names, acc.tolist(), strict=True)),
        "accuracy_constant_baseline": dict(zip(names, const.tolist(), strict=True)),
        "accuracy_validation_per_posebit": dict(zip(names, val_acc.tolist(), strict=True)),
        "accuracy_selected10_ssvm": dict(zip([names[c] for c in sel10], acc10.tolist(), strict=True)),
        "accuracy_selected10_ssvm_mean": float(acc10.mean()),
        "accuracy_selected10_by_category": {
            c: float((pred10 == y_te[:, sel10]).double()[[i for i, x in enumerate(cats_te) if x == c]].mean())
            for c in sorted(set(cats_te))},
        "accuracy_by_view": acc_view,
        "accuracy_by_category_selected10_per_posebit": {
            c: dict(zip([names[b] for b in sel10], (pred10 == y_te[:, sel10]).double()[
                [i for i, x in enumerate(cats_te) if x == c]].mean(0).tolist(), strict=True))
            for c in sorted(set(cats_te))},
        "images_by_category": {c: cats_te.count(c) for c in sorted(set(cats_te))},
        "selected": [names[c] for c in order],
        "error_mm_by_num_posebits": [float(e.mean()) for e in curve],
        "error_mm_gt_by_num_posebits": [float(e.mean()) for e in curve_gt],
        "error_mm_selected10": float(err["selected10"].mean()),
        "error_mm_selected10_one_bit": float(err["selected10_one_bit"].mean()),
        "error_mm_random10_mean": float(err["random10_mean"].mean()),
        "error_mm_random10_per_subset": rand.mean(1).tolist(),
        "error_mm_random10_gt_mean": float(rand_gt.mean()),
        "random_subsets": [[names[c] for c in s] for s in subsets],
        "error_mm_gt10": float(err["gt10"].mean()),
        "error_mm_no_posebits": float(curve[0].mean()),
        "error_mm_whole_database": float(err["whole_database"].mean()),
        "error_mm_by_category": {k: by_group(v, cats_te) for k, v in err.items()},
        "fps": fps["total"], "fps_single_frame": fps1, "fps_by_step": fps,
        "diagnostics": ev.diagnostics, "error_mm_uniform40": float(err["uniform40"].mean()),
        "accuracy_learning_curve": learning,
        "train_files": train_files, "test_files": test_files,
        "counts": {"train_images": len(y_tr), "validation_images": int(val.sum()), "test_images": len(y_te),
                   "database_poses": len(db), "classes_selected10": int(len(db.class_medoids(
                       [THESIS_POOL[c] for c in sel10], K=K_CODES, max_points=ev.max_points).classes))},
        "settings": {**{k: getattr(args, k) for k in (
            "train_per_file", "test_per_file", "render_fps", "db_fps", "random_subsets", "C", "C_ssvm", "mu",
            "seed", "threads", "quick")}, "n_mix": N_MIX, "k_codes": K_CODES, "tau": TAU, "n_yaw": N_YAW,
            "n_selected": N_SEL, "medoid_max_points": ev.max_points},
        "timings_s": tm,
    }
    plots(summary, out)
    md = markdown(summary, argv if argv is not None else sys.argv[1:], cpu_model())
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "summary.md").write_text(md)
    print(md)
    if args.write:
        update_benchmarks_section(args.write, SECTION, md, record_machine=False)
    return summary


if __name__ == "__main__":
    main()
