"""Validation accuracy of the one-bit posebit SVMs vs the weight λ of the 2D-joint features
(issue 15 item 6; how :data:`posenet_hybrid.posebits.model.JOINT_WEIGHT` was chosen).

    python scripts/eval_joint_features.py --images OUT_OF_EVAL_POSEBITS --mocap TRAIN_FILE...
                                          [--weights 0 1 3 10] [--labelled] [--out DIR]

Reads the training images that ``scripts/eval_posebits.py`` rendered (``OUT/images/train``),
splits off its validation motions (:func:`~posenet_hybrid.posebits.fitting.validation_split`:
the last training file of each category with ≥ 3 files; category = the mocap file's folder,
``--mocap`` the training files of that run), fits one one-bit SVM (C = 10) per pool posebit on
the other images with the features ``[HOG, λ · joint features, 1]`` for every ``--weights`` λ,
and reports the accuracy on the validation images, overall and per posebit kind (the test
motions are not touched). ``--labelled`` adds the features computed with the true left/right
labels at the largest λ (a diagnostic: the pipeline's joints are unlabelled).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from posenet_hybrid.posebits.definitions import FULL_POOL
from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS
from posenet_hybrid.posebits.evaluation import stacked_margins
from posenet_hybrid.posebits.fitting import fit_one_bit_svms, validation_split
from posenet_hybrid.posebits.hog import SpatialPyramidHOG
from posenet_hybrid.posebits.imageset import load_image_set
from posenet_hybrid.posebits.joint_features import joint_features
from posenet_hybrid.posebits.model import posebit_features


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=Path, required=True, help="an eval_posebits.py output folder")
    ap.add_argument("--mocap", nargs="+", type=Path, required=True, help="that run's training mocap files")
    ap.add_argument("--weights", nargs="+", type=float, default=[0.0, 1.0, 3.0, 10.0])
    ap.add_argument("--labelled", action="store_true")
    ap.add_argument("--C", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=Path("runs/eval_joint_features"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    ds = load_image_set(args.images / "images" / "train")
    names = [p.name for p in FULL_POOL]
    if ds.names != names:
        raise SystemExit(f"{ds.root}: not the 39-posebit pool of eval_posebits.py")
    stems = {p.stem: p.parent.name for p in args.mocap}
    motions = list(dict.fromkeys(ds.meta["sources"]))
    missing = [m for m in motions if m not in stems]
    if missing:
        raise SystemExit(f"--mocap lacks the files of {missing}")
    val = validation_split(motions, [stems[m] for m in motions], ds.meta["sources"], 0)
    jn = ds.meta["joint_names"]
    j2d = ds.joints2d[:, [jn.index(j) for j in DETECTOR_JOINTS]].float()
    F_hog = posebit_features(SpatialPyramidHOG(cells=(8, 16, 32)), ds.read_images())
    y = ds.labels
    kinds = sorted({p.kind for p in FULL_POOL})
    rows = {}
    arms = [(f"λ = {w:g}", w, False) for w in args.weights]
    if args.labelled:
        arms.append((f"λ = {max(args.weights):g}, labelled joints (diagnostic)", max(args.weights), True))
    for label, w, lab in arms:
        J = w * joint_features(j2d, labelled=lab)
        F = F_hog if w == 0 else torch.cat([F_hog[:, :-1], J, F_hog[:, -1:]], 1)
        t0 = time.perf_counter()
        svms = fit_one_bit_svms(F[~val], y[~val], args.C, label)
        acc = ((stacked_margins(svms, F[val]) > 0) == y[val]).double().mean(0)
        rows[label] = {"mean": float(acc.mean()), "fit_s": time.perf_counter() - t0,
                       **{k: float(acc[[p.kind == k for p in FULL_POOL]].mean()) for k in kinds}}
    held = sorted({s for s, v in zip(ds.meta["sources"], val.tolist(), strict=True) if v})
    lines = [f"Validation accuracy (%) of the 39 one-bit SVMs (C = {args.C:g}), fitted on "
             f"{int((~val).sum())} training images, measured on the {int(val.sum())} images of the "
             f"validation motions ({', '.join(held)}):", "",
             "| features | mean | " + " | ".join(kinds) + " | fit (s) |",
             "|---|---:|" + "---:|" * (len(kinds) + 1)]
    for label, r in rows.items():
        lines.append(f"| {label} | {100 * r['mean']:.1f} | " + " | ".join(f"{100 * r[k]:.1f}" for k in kinds)
                     + f" | {r['fit_s']:.0f} |")
    md = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(rows, indent=1))
    (args.out / "summary.md").write_text(md)
    print(md)
    return rows


if __name__ == "__main__":
    main()
