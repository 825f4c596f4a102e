"""Posebits evaluation (thesis §6.8, Fig. 6.9–6.12) on rendered images of real motion capture.

    python scripts/eval_posebits.py --mocap FILE... [--test-mocap FILE...] --out DIR
                                    [--write RESULTS.md] [--quick] [--procedural]
                                    [--images EARLIER_OUT] [--save-model DIR] [--joint-weight λ]

1. Motions are read (``read_mocap``), subsampled to ``--render-fps`` and retargeted to thesis31.
   Test motions are ``--test-mocap``, else the last file (by name) of every motion category
   with at least two files (category = the file's folder name); they stay out of the MoCap
   database and of the training images.
2. Labelled person images (:func:`render_posebit_images`, 128×64, random view, colours with
   front/back cues, background) with the labels of the 39 posebits of ``FULL_POOL`` (the thesis'
   30 + 9 camera-relative ones, labelled towards each image's camera); the MoCap database (§6.5)
   from the training motions at ``--db-fps``, min-distance subsampled (``--db-min-distance``),
   with mirrored copies (``--no-mirrors``), optionally with every other shared motion
   (``--db-mocap-dir``).
   ``--images`` reuses the images of an earlier run's output folder after checking that they are
   the images these motions and settings would render.
3. Features of the one-bit SVMs: spatial-pyramid HOG (8, 16, 32 px cells), ``λ`` × the unlabelled
   2D-joint features (:mod:`posenet_hybrid.posebits.joint_features`, ``--joint-weight``, default
   the model's ``JOINT_WEIGHT``; 0: HOG only) and a constant (the SVM has no bias); the thesis
   arms' SSVM reads HOG + constant. The HOG-only one-bit SVMs are trained too, as the peer.
4. One one-bit structural SVM per pool posebit (§6.7.2) on the training images without the
   validation motions (the last training file of each category with ≥ 3); on the validation
   images their margins are Platt-scaled into probabilities, the thesis' criterion ranks the 30
   thesis posebits (``I = I^C + µ I^R``, §6.3.4), and the default selection adds greedily the
   posebit that lowers the pipeline's own camera-frame 3D error on ``--selection-frames``
   validation frames most (database without the validation motions; after the first step a
   shortlist of 12 is re-scored); the likelihood's σ is chosen there too. Then the one-bit SVMs
   are retrained on all training images; the pairwise SSVM (Eq. 6.3) is trained on the thesis
   criterion's 10 (the thesis arm). Steps 4's default part is
   :func:`~posenet_hybrid.posebits.fitting.fit_soft_classifiers`, as ``posenet-hybrid
   posebit-model`` runs it; the evaluated model (both pipelines) is a
   :class:`~posenet_hybrid.posebits.model.PosebitModel` (``--save-model``), and its
   ``estimate`` on the test images is checked against the default arm (``model_check``).
5. 3D pose from the unlabelled 2D joints of the image (15 HumanEva-like joints, §6.7.3), 40
   candidates per image and 32 yaws in every arm. Default: the soft prior Q(x|r) ∝ Π p(a_i(x)|r)
   of the body posebits over the whole database (40 poses drawn from Q), the camera posebits
   weighing every (candidate, yaw) hypothesis; thesis arms: the top N = 4 posebytes × K = 10
   k-medoids (τ = 0.5). Three errors (mm, those 15 joints, template body): camera-frame
   root-centred (estimated yaw vs true yaw: the headline), yaw-free (the thesis' code pose x*),
   Procrustes-aligned.

Reported (``summary.md``, ``summary.json``, ``fig6_9.png`` … ``fig6_12.png`` in ``--out``): the three
metrics of every arm; Fig. 6.9 error per category for the 10 selected (soft prior; gated option;
the thesis' selection, SSVM and soft), the mean of ``--random-subsets`` random subsets of 10 of
the pool, their true posebits, 0 posebits (the 10 k-medoids of the thesis, the 40 k-medoids of
the same budget); Fig. 6.10/6.11 test accuracy per posebit (beside a constant predictor), per
kind; Fig. 6.12 error vs number of selected posebits 0…15; frames/s of the default pipeline and,
interleaved, of the thesis pipeline. To tell where the error comes from: the share of frames
whose estimated yaw is > 90° off, the error of the best candidate at the true yaw, the whole
database as the proposal (every ``--whole-database-every``-th frame), ideal orthographic 2D
joints, the accuracy by view and vs the number of training images.

Default: 7 categories' files give about 3,500 training and 420 test images (150 / 60 per
file at 60 fps), about 35 minutes on one loaded core (most of it rendering); ``--quick``
(the reduced run for development): 12 / 6 per file at 15 fps, 4 random subsets, about a minute.
``--procedural`` replaces the mocap by built-in procedural motions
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

from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.evaluation.benchmarks import cpu_model, update_benchmarks_section
from posenet_hybrid.evaluation.posebits_report import ARM_NAMES, markdown, plots
from posenet_hybrid.posebits.database import MoCapDatabase
from posenet_hybrid.posebits.definitions import THESIS_POOL
from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS
from posenet_hybrid.posebits.eval_arms import (
    BUDGET,
    CELLS,
    K_CODES,
    N_MIX,
    N_SEL,
    N_THESIS,
    N_YAW,
    POOL,
    TAU,
    Evaluator,
    time_pipeline,
    time_thesis_pipeline,
)
from posenet_hybrid.posebits.evaluation import platt_fit, platt_prob, stacked_margins, view_angle
from posenet_hybrid.posebits.fitting import (
    fit_one_bit_svms,
    fit_pairwise_ssvm,
    fit_soft_classifiers,
    image_frames,
    rank_posebits,
    validation_split,
)
from posenet_hybrid.posebits.hog import SpatialPyramidHOG
from posenet_hybrid.posebits.imageset import load_image_set
from posenet_hybrid.posebits.model import JOINT_WEIGHT, PosebitModel, posebit_features
from posenet_hybrid.posebits.pipeline import margins_of, one_bit_weights
from posenet_hybrid.posebits.render import render_posebit_images

SECTION = "Posebits (Fig. 6.9–6.12)"
SIGMAS = (0.02, 0.03, 0.05)  # 2D noise σ (fraction of the person's height) tried on validation
DEFAULTS = dict(train_per_file=150, test_per_file=60, render_fps=60.0, db_fps=15.0, random_subsets=20,
                selection_frames=120, whole_database_every=5)
QUICK = dict(train_per_file=12, test_per_file=6, render_fps=15.0, db_fps=7.5, random_subsets=4,
             selection_frames=24, whole_database_every=2)
SHORTLIST = 12  # candidates re-scored per step of the 3D-error selection after the first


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


def extra_mocap_files(root: Path, exclude: list[str]) -> list[str]:
    """The motion files of the shared mocap folder ``root`` (the layout of
    :meth:`MoCapDatabase.from_mocap_dir`) whose resolved paths are not in ``exclude``."""
    root = Path(root)
    found = sorted((root / "cmu38_expmap" / "train").glob("*/*.txt"))
    found += sorted((root / "cmu_bvh").glob("*/*.bvh"))
    found += sorted((root / "cmu_asfamc").glob("*.amc"))
    found += sorted((root / "deepmimic").glob("humanoid3d_*.txt"))
    skip = {Path(f).resolve() for f in exclude}
    return [str(f.relative_to(root)) for f in found if f.resolve() not in skip]


def procedural_motions(fps: float, kinds):
    """Smoke-test data: built-in procedural motions (train) and shorter ones at another rate (test)."""
    from posenet_hybrid.data.procedural import procedural_motion

    train = [procedural_motion(k, seconds=4.0, fps=fps) for k in kinds]
    test = [procedural_motion(k, seconds=2.0, fps=0.77 * fps) for k in kinds]
    for m in test:
        m.name = f"{m.name}_test"
    return (train, list(kinds)), (test, list(kinds))


def reuse_or_render(earlier: Path | None, part: str, motions, out: Path, per_motion: int, seed: int) -> Path:
    """``earlier/images/part`` when its metadata match these motions (names, frame counts) and
    settings (pool, images per motion, seed, front/back cues), else freshly rendered into
    ``out/images/part``; ConfigError when ``earlier`` is given but does not match."""
    if earlier is None:
        return render_posebit_images(motions, out / "images" / part, posebits=POOL, per_motion=per_motion,
                                     seed=seed)
    root = Path(earlier) / "images" / part
    meta = json.loads((root / "meta.json").read_text()) if (root / "meta.json").is_file() else None
    want = {"posebits": [p.name for p in POOL], "frames_per_motion": per_motion, "seed": seed,
            "front_back_cues": True}
    names = [m.name for m in motions for _ in range(min(per_motion, len(m)))]
    if meta is None or any(meta.get(k) != v for k, v in want.items()) or meta.get("sources") != names:
        raise ConfigError(f"{root}: not the images of these {part} motions and settings ({want}): "
                          "render them (leave out --images)")
    for m in motions:  # the frames must exist in these (subsampled) motions
        fr = [f for s, f in zip(meta["sources"], meta["frames"], strict=True) if s == m.name]
        if max(fr) >= len(m):
            raise ConfigError(f"{root}: frame {max(fr)} of {m.name} is past its {len(m)} frames")
    return root


# ----------------------------------------------------------------------------- evaluation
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
    ap.add_argument("--db-min-distance", type=float, default=0.03,
                    help="min-distance subsampling of the database (RMS joint distance, m; 0: off)")
    ap.add_argument("--no-mirrors", action="store_true", help="no mirrored copies in the database")
    ap.add_argument("--db-mocap-dir", type=Path, help="also put every motion of this shared mocap "
                    "folder (MoCapDatabase.from_mocap_dir) into the database, except the test files "
                    "(and, for the selection, the validation files)")
    ap.add_argument("--selection-frames", type=int, help="validation frames of the 3D-error "
                    "selection (default 120; --quick 24)")
    ap.add_argument("--whole-database-every", type=int, help="the whole-database arms (every pose "
                    "a candidate: slow) on every k-th test frame (default 5; --quick 2)")
    ap.add_argument("--joint-weight", type=float, default=JOINT_WEIGHT, help="weight λ of the 2D-joint "
                    "features beside the HOG in the one-bit SVMs (0: HOG only; default the model's)")
    ap.add_argument("--images", type=Path, help="reuse the rendered images of an earlier run's output "
                    "folder (its images/train and images/test, checked against these motions and settings)")
    ap.add_argument("--save-model", type=Path, help="save the evaluated model (both pipelines) there, "
                    "for posenet-hybrid estimate")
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
    step = max(1, int(round(args.render_fps / args.db_fps)))
    # validation motions (validation_split's rule: the last motion of each category with ≥ 3)
    last = {c: m.name for m, c in zip(train_m, train_c, strict=True)}
    val_names = {last[c] for c in last if train_c.count(c) >= 3}
    is_val_motion = torch.tensor([m.name in val_names for m in train_m], dtype=torch.bool)

    def build_db(motions, cats, exclude):
        d = MoCapDatabase.from_motions(motions, cats, step=step, template=template)
        if args.db_mocap_dir is not None:
            extra = extra_mocap_files(args.db_mocap_dir, exclude)
            if extra:
                e = MoCapDatabase.from_mocap_dir(args.db_mocap_dir, extra, fps=args.db_fps, progress=True)
                d = MoCapDatabase(torch.cat([d.poses, e.poses]), torch.cat([d.joints, e.joints]),
                                  torch.cat([d.source, e.source + len(d.sources)]),
                                  torch.cat([d.frame, e.frame]),
                                  torch.cat([d.category, e.category + len(d.categories)]),
                                  d.sources + e.sources, d.categories + e.categories, template)
        if args.db_min_distance > 0:
            d = d.subsample(args.db_min_distance)
        return d if args.no_mirrors else d.with_mirrors()

    held = [] if args.procedural else test_files + train_files  # train files are in already
    db = build_db(train_m, train_c, held)
    fit_m = [(m, c) for m, c, v in zip(train_m, train_c, is_val_motion.tolist(), strict=True) if not v]
    val_files = [f for f, v in zip(train_files, is_val_motion.tolist(), strict=True) if v]
    db_fit = build_db([m for m, _ in fit_m], [c for _, c in fit_m], held) if val_names else db
    tm["database"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tr_dir = reuse_or_render(args.images, "train", train_m, out, args.train_per_file, args.seed)
    te_dir = reuse_or_render(args.images, "test", test_m, out, args.test_per_file, args.seed + 1)
    tm["render"] = time.perf_counter() - t0
    tr_set, te_set = load_image_set(tr_dir), load_image_set(te_dir)
    names = [p.name for p in POOL]
    y_tr, y_te = tr_set.labels, te_set.labels
    src_tr, src_te = tr_set.meta["sources"], te_set.meta["sources"]
    cats_te = [cat_of[s] for s in src_te]

    # 3. features -----------------------------------------------------------------
    t0 = time.perf_counter()
    te_images = te_set.read_images()
    hog = SpatialPyramidHOG(cells=CELLS)
    jn = te_set.meta["joint_names"]
    det_img = [jn.index(j) for j in DETECTOR_JOINTS]
    det = [template.joint_index(j) for j in DETECTOR_JOINTS]
    lam = args.joint_weight
    Fh_tr, Fh_te = posebit_features(hog, tr_set.read_images()), posebit_features(hog, te_images)
    if lam > 0:  # [HOG, λ · joint features, 1] (the default); the HOG-only features stay the peer
        F_tr = posebit_features(hog, tr_set.read_images(), joints2d=tr_set.joints2d[:, det_img],
                                joint_weight=lam)
        F_te = posebit_features(hog, te_images, joints2d=te_set.joints2d[:, det_img], joint_weight=lam)
    else:
        F_tr, F_te = Fh_tr, Fh_te
    tm["features"] = time.perf_counter() - t0

    def frames_of(iset, rows=None):
        return image_frames(iset, motion_of, template, det_img, rows)

    # 4. one-bit SVMs (fit split), Platt scaling, the two selections, final classifiers ---------
    t0 = time.perf_counter()
    val = validation_split([m.name for m in train_m], train_c, src_tr, args.seed)
    n_rank = min(15, len(names))
    # the thesis' criterion (Eq. 6.7–6.11) ranks the thesis' 30 posebits over the database poses
    # (camera posebits have no value on the yaw-free database); the thesis' features: HOG
    ranking = rank_posebits(Fh_tr, y_tr[:, :N_THESIS], val, THESIS_POOL, db, C=args.C, n_select=n_rank,
                            mu=args.mu, seed=args.seed, progress="one-bit SVMs on HOG (fit split)")
    order_thesis = ranking.selection.order
    sel_thesis = order_thesis[:N_SEL]
    hog_fit = ranking.svms + fit_one_bit_svms(Fh_tr[~val], y_tr[~val, N_THESIS:], args.C,
                                              "camera one-bit SVMs on HOG (fit split)")
    tm["one_bit_svms_hog_fit_split"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    vrows = torch.nonzero(val).flatten()
    g = torch.Generator().manual_seed(args.seed + 5)
    vsel = torch.randperm(len(vrows), generator=g)[:args.selection_frames]
    j2d_v, gt_v, yaw_v, _, _ = frames_of(tr_set, vrows[vsel])
    ev_val = Evaluator(db_fit, j2d_v, gt_v, yaw_v, det, sigma=0.03, seed=args.seed)
    soft = fit_soft_classifiers(F_tr, y_tr, val, (vsel, j2d_v, gt_v, yaw_v), db_fit, det, POOL, C=args.C,
                                n_rank=n_rank, shortlist=SHORTLIST, sigmas=SIGMAS, n_select=N_SEL,
                                fit_svms=hog_fit if lam == 0 else None, seed=args.seed, evaluator=ev_val)
    m_val, platt, selection, sigma = soft.margins_val, soft.platt, soft.selection, soft.sigma
    val_acc = ((m_val > 0) == y_tr[val]).double().mean(0)
    order = selection.order
    sel10 = order[:N_SEL]
    prob_v = platt_prob(m_val[vsel], platt)
    val_thesis_soft = float(ev_val.soft(sel_thesis, prob_v[:, sel_thesis])["camera"].mean())
    tm["soft_classifiers"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    learning = {}  # test accuracy of the one-bit SVMs vs number of training images
    g = torch.Generator().manual_seed(args.seed + 3)
    perm = torch.randperm(len(y_tr), generator=g)
    for frac in (0.25, 0.5):
        sub = perm[: max(2, int(frac * len(y_tr)))]
        part = fit_one_bit_svms(F_tr[sub], y_tr[sub], args.C, f"one-bit SVMs ({frac:.0%} of training)")
        learning[str(len(sub))] = float(((stacked_margins(part, F_te) > 0) == y_te).double().mean())
    margins = margins_of(F_te, soft.weights)
    prob_te = platt_prob(margins, platt)
    pred_te = margins > 0
    acc = (pred_te == y_te).double().mean(0)
    learning[str(len(y_tr))] = float(acc.mean())
    const = torch.where(y_tr.double().mean(0) >= 0.5, y_te.double().mean(0), 1 - y_te.double().mean(0))
    # the HOG-only peer: the same one-bit SVMs, Platt scaling and 10 posebits on HOG alone
    if lam > 0:
        hog_all = fit_one_bit_svms(Fh_tr, y_tr, args.C, "one-bit SVMs on HOG (all training)")
        platt_h = platt_fit(margins_of(Fh_tr[val], one_bit_weights(hog_fit)), y_tr[val])
        margins_h = margins_of(Fh_te, one_bit_weights(hog_all))
    else:
        platt_h, margins_h = platt, margins
    prob_h = platt_prob(margins_h, platt_h)
    acc_h = ((margins_h > 0) == y_te).double().mean(0)
    tm["one_bit_svms_all"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    svm10 = fit_pairwise_ssvm(Fh_tr, y_tr, sel_thesis, POOL, db, args.C_ssvm, progress=True)
    lab10, sc10 = svm10.top_k(Fh_te, N_MIX)
    pred10 = lab10[:, 0]
    acc10 = (pred10 == y_te[:, sel_thesis]).double().mean(0)
    tm["pairwise_ssvm"] = time.perf_counter() - t0
    model = PosebitModel(svm10, [POOL[c] for c in sel_thesis], db, cells=CELLS, n_mix=N_MIX, k_codes=K_CODES,
                         tau=TAU, n_yaw=N_YAW, soft=soft.classifiers(POOL, N_SEL, lam, BUDGET, args.seed),
                         info={"selected": [names[c] for c in sel10], "sigma": sigma,
                               "made_by": "scripts/eval_posebits.py", "train_files": train_files})
    if args.save_model:
        model.save(args.save_model)

    # 5. pose estimation ----------------------------------------------------------
    t0 = time.perf_counter()
    j2d, gt_te, yaw_rel, poses_te, yaw_te = frames_of(te_set)
    ev = Evaluator(db, j2d, gt_te, yaw_rel, det, sigma=sigma, seed=args.seed)
    B = j2d.shape[0]
    yb = y_te.double()
    # the default arm: the one-bit classifiers with the proposals chosen on validation (soft.proposals)
    arms = {}  # proposals -> (errors, (pose, database index)) of the 10 selected
    arms["soft"] = ev.soft(sel10, prob_te[:, sel10], name=ARM_NAMES["soft"]), (ev.last_pose, ev.last_index)
    arms["gated"] = (ev.gated_independent(sel10, margins, prob_te, name=ARM_NAMES["gated"]),
                     (ev.last_pose, ev.last_index))
    sel_pose, sel_index = arms[soft.proposals][1]  # the default arm's estimates
    err = {
        "selected10": arms[soft.proposals][0],
        "selected10_soft": arms["soft"][0],
        "selected10_gated": arms["gated"][0],
        "selected10_thesis": ev.gated(sel_thesis, lab10, sc10, N_MIX,
                                      name="thesis: 10 selected by Eq. 6.7, SSVM, gated K-medoids"),
        "selected10_one_bit": ev.gated_independent(
            sel_thesis, margins, name="thesis: 10 selected by Eq. 6.7, one-bit SVMs, gated"),
        "selected10_thesis_soft": ev.soft(sel_thesis, prob_te[:, sel_thesis],
                                          name="10 selected by Eq. 6.7: soft prior"),
        "selected10_hog_only": ev.soft(sel10, prob_h[:, sel10],
                                       name="10 selected, one-bit SVMs on HOG alone: soft prior"),
        "gt10": ev.soft(sel10, yb[:, sel10], name="true posebits of the 10 selected (soft prior, p = 0/1)"),
        "gt10_thesis": ev.gated(sel_thesis, y_te[:, sel_thesis][:, None], torch.zeros(B, 1), 1,
                                name="thesis: true posebits of its 10 selected, gated"),
    }
    ortho = ev.orthographic()  # the same frames with ideal 2D joints (estimator's camera and body)
    ortho.soft(sel10, prob_te[:, sel10], name="ideal orthographic 2D joints: 10 selected")
    ortho.soft(sel10, yb[:, sel10], name="ideal orthographic 2D joints: true posebits of the 10 selected")
    every = slice(None, None, max(1, args.whole_database_every))
    oe = ortho.subset(every)
    oe.whole_database(name=f"ideal orthographic 2D joints: no posebits, whole database (every {every.step}th "
                      "frame)")
    ortho.diagnostics.update(oe.diagnostics)
    g = torch.Generator().manual_seed(args.seed + 7)
    subsets = [sorted(torch.randperm(len(names), generator=g)[:N_SEL].tolist())
               for _ in range(args.random_subsets)]
    rand = [ev.soft(s, prob_te[:, s]) for s in tqdm(subsets, desc="random subsets")]
    rand_gt = [ev.soft(s, yb[:, s]) for s in subsets]
    err["random10_mean"] = {k: torch.stack([r[k] for r in rand]).mean(0) for k in rand[0]}
    err["no_posebits"] = ev.medoids(K_CODES, name=f"no posebits, {K_CODES} code poses of the whole database")
    err["same_budget"] = ev.medoids(BUDGET, name=f"no posebits, {BUDGET} k-medoids of the whole database "
                                    "(same budget)")
    err["uniform40"] = ev.soft([], prob_te[:, []], name=f"no posebits, {BUDGET} database poses drawn "
                               "uniformly")
    ev_every = ev.subset(every)
    whole = ev_every.whole_database(name=f"no posebits, whole database (every {every.step}th frame)")
    ev.diagnostics.update(ev_every.diagnostics)
    curve, curve_gt = [err["no_posebits"]], [err["no_posebits"]]
    for k in tqdm(range(1, n_rank + 1), desc="error vs number of posebits"):
        curve.append(ev.soft(order[:k], prob_te[:, order[:k]]))
        curve_gt.append(ev.soft(order[:k], yb[:, order[:k]]))
    ev.diagnostics.update(ortho.diagnostics)
    tm["pose_estimation"] = time.perf_counter() - t0
    # the model (what posenet-hybrid estimate loads) against the evaluated default arm, same frames
    t0 = time.perf_counter()
    with torch.no_grad():
        mest = model.estimate(te_images, j2d)
    same = {"images": B, "same_database_pose": int((mest.index == sel_index).sum()),
            "max_pose_difference": float((mest.pose.double() - sel_pose.double()).abs().max()),
            "same_posebits": int((mest.posebits == pred_te[:, sel10]).all(1).sum())}
    tm["model_check"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    runs, peer = [], []
    for _ in range(2):  # interleaved with the thesis pipeline (the shared machine's load varies)
        runs.append(time_pipeline((te_images, j2d), model, batch=64))
        peer.append(time_thesis_pipeline((te_images, j2d), svm10, sel_thesis, ev, batch=64))
    fps = max(runs, key=lambda r: r["total"])
    fps_peer = max(peer)
    fps1 = time_pipeline((te_images[:32], j2d[:32]), model, batch=1)["total"]
    tm["timing"] = time.perf_counter() - t0
    tm["total"] = time.perf_counter() - t_all

    # 6. report --------------------------------------------------------------------
    view = view_angle(poses_te, yaw_te).abs()
    q = math.pi / 4
    sectors = {"front (<45°)": view < q, "side (45–135°)": (view >= q) & (view <= 3 * q),
               "back (>135°)": view > 3 * q}
    kinds = sorted({p.kind for p in POOL})
    kind_mask = {k: torch.tensor([p.kind == k for p in POOL]) for k in kinds}
    correct = (pred_te == y_te).double()
    acc_view = {k: {**{kd: float(correct[v][:, msk].mean()) for kd, msk in kind_mask.items()},
                    "images": int(v.sum())} for k, v in sectors.items() if v.any()}
    cam_mean = lambda e: float(e["camera"].mean())
    summary = {
        "accuracy_mean": float(acc.mean()),
        "accuracy_per_posebit": dict(zip(names, acc.tolist(), strict=True)),
        "accuracy_by_kind": {k: float(acc[m].mean()) for k, m in kind_mask.items()},
        "accuracy_hog_only_mean": float(acc_h.mean()),
        "accuracy_hog_only_per_posebit": dict(zip(names, acc_h.tolist(), strict=True)),
        "accuracy_hog_only_by_kind": {k: float(acc_h[m].mean()) for k, m in kind_mask.items()},
        "accuracy_hog_only_selected10_mean": float(acc_h[sel10].mean()),
        "error_mm_selected10_hog_only": cam_mean(err["selected10_hog_only"]),
        "model_check": same,
        "accuracy_constant_baseline": dict(zip(names, const.tolist(), strict=True)),
        "accuracy_validation_per_posebit": dict(zip(names, val_acc.tolist(), strict=True)),
        "accuracy_selected10_ssvm": dict(zip([names[c] for c in sel_thesis], acc10.tolist(), strict=True)),
        "accuracy_selected10_ssvm_mean": float(acc10.mean()),
        "accuracy_selected10_mean": float(acc[sel10].mean()),
        "accuracy_selected10_by_category": {
            c: float((pred_te[:, sel10] == y_te[:, sel10]).double()[
                [i for i, x in enumerate(cats_te) if x == c]].mean()) for c in sorted(set(cats_te))},
        "accuracy_by_view": acc_view,
        "accuracy_by_category_selected10_per_posebit": {
            c: dict(zip([names[b] for b in sel10], (pred_te[:, sel10] == y_te[:, sel10]).double()[
                [i for i, x in enumerate(cats_te) if x == c]].mean(0).tolist(), strict=True))
            for c in sorted(set(cats_te))},
        "images_by_category": {c: cats_te.count(c) for c in sorted(set(cats_te))},
        "selected": [names[c] for c in order],
        "selected_thesis_criterion": [names[c] for c in order_thesis],
        "selection_validation_error_mm": selection.error.tolist(),
        "selection_validation_error_mm_thesis_criterion": val_thesis_soft,
        "sigma_validation_error_mm": {str(k): v for k, v in soft.sigma_error.items()},
        "default_proposals": soft.proposals,
        "proposals_validation_error_mm": {k: {str(sg): v for sg, v in e.items()}
                                          for k, e in soft.proposals_error.items()},
        "sigma": sigma,
        "error_mm_by_num_posebits": [cam_mean(e) for e in curve],
        "error_mm_gt_by_num_posebits": [cam_mean(e) for e in curve_gt],
        "error_mm_selected10": cam_mean(err["selected10"]),
        "error_mm_selected10_one_bit": cam_mean(err["selected10_one_bit"]),
        "error_mm_random10_mean": cam_mean(err["random10_mean"]),
        "error_mm_random10_per_subset": [cam_mean(r) for r in rand],
        "error_mm_random10_gt_mean": float(torch.stack([r["camera"] for r in rand_gt]).mean()),
        "random_subsets": [[names[c] for c in s] for s in subsets],
        "error_mm_gt10": cam_mean(err["gt10"]),
        "error_mm_no_posebits": cam_mean(curve[0]),
        "error_mm_same_budget": cam_mean(err["same_budget"]),
        "error_mm_whole_database": cam_mean(whole),
        "error_mm_whole_database_frames": int(whole["camera"].numel()),
        "metrics_whole_database": {m: float(v.mean()) for m, v in whole.items()},
        "error_mm_uniform40": cam_mean(err["uniform40"]),
        "metrics": {k: {m: float(v.mean()) for m, v in e.items()} for k, e in err.items()},
        "error_mm_by_category": {k: by_group(v["camera"], cats_te) for k, v in err.items()},
        "fps": fps["total"], "fps_single_frame": fps1, "fps_by_step": fps,
        "fps_thesis_pipeline": fps_peer, "fps_runs": [r["total"] for r in runs], "fps_thesis_runs": peer,
        "diagnostics": ev.diagnostics,
        "accuracy_learning_curve": learning,
        "train_files": train_files, "test_files": test_files, "validation_files": val_files,
        "counts": {"train_images": len(y_tr), "validation_images": int(val.sum()), "test_images": len(y_te),
                   "selection_frames": len(vsel), "database_poses": len(db),
                   "database_poses_selection": len(db_fit), "classes_selected10": int(len(db.class_medoids(
                       [POOL[c] for c in sel_thesis], K=K_CODES, max_points=ev.max_points).classes))},
        "settings": {**{k: getattr(args, k) for k in (
            "train_per_file", "test_per_file", "render_fps", "db_fps", "random_subsets", "C", "C_ssvm", "mu",
            "seed", "threads", "quick", "db_min_distance", "no_mirrors", "selection_frames", "joint_weight")},
            "images_reused_from": str(args.images) if args.images else None,
            "db_mocap_dir": str(args.db_mocap_dir) if args.db_mocap_dir else None,
            "n_mix": N_MIX, "k_codes": K_CODES, "tau": TAU, "n_yaw": N_YAW, "budget": BUDGET,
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
