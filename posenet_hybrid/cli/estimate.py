"""``posenet-hybrid estimate``: posebits and the 3D pose of one person image and its 2D joints
(:meth:`posenet_hybrid.posebits.model.PosebitModel.estimate`).

Without ``--joints`` the image is a photo of any size: the built-in detector (MediaPipe Pose,
:mod:`posenet_hybrid.posebits.detector`) finds the person's joints, the person is cropped and
``joints2d.json`` (detected and projected joints, photo pixels) is written beside ``pose.json``
(:func:`posenet_hybrid.posebits.photo.estimate_photo`)."""

from __future__ import annotations

from pathlib import Path

from .common import add_common

NAME = "estimate"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    p = subparsers.add_parser(NAME, help="posebits and 3D pose of a person image and its 2D joints")
    p.add_argument("--model", type=Path, required=True, metavar="DIR", help="from posebit-model")
    p.add_argument("--image", type=Path, required=True, metavar="PNG",
                   help="person crop of the model's size (with --joints), or a photo of one person")
    p.add_argument("--joints", type=Path, default=None, metavar="JSON|NPY",
                   help="the 15 detector joints in pixels of the crop (posebits/files.py); without it "
                        "the built-in detector (mediapipe) finds them in the photo")
    p.add_argument("--unlabelled", action="store_true",
                   help="without --joints: fit the detected joints without their labels (the thesis' "
                        "Eq. 6.14, each point against its nearest model joint) instead of joint by joint")
    p.add_argument("--pipeline", choices=("soft", "gated"), default=None,
                   help="soft: one-bit classifiers over HOG + 2D-joint features, camera posebits per "
                        "yaw, proposals as chosen on validation when the model was made (the soft prior "
                        "over the database, or the gate: top-N posebytes x K class medoids); the "
                        "default of models that have it, what scripts/eval_posebits.py reports. "
                        "gated: the thesis' SSVM top-N posebytes x K class medoids")
    p.add_argument("--out", type=Path, default=Path("runs/estimate"),
                   help="pose.json, pose.bvh, joints.json (and joints2d.json from the detector)")
    add_common(p)
    return p


def read_query(path: Path, model):
    """The person crop ``path`` as ``(H, W, 3)`` uint8; a FormatError unless it has the model's size."""
    from ..errors import FormatError
    from ..posebits.files import read_person_image

    img = read_person_image(path)
    if tuple(img.shape[:2]) != model.image_size:
        H, W = model.image_size
        raise FormatError(path, f"image is {img.shape[0]}×{img.shape[1]} pixels; the model reads "
                                f"{H}×{W} (height × width) person crops: crop the person and resize")
    return img


def run(args) -> int:
    import math

    from ..errors import FormatError, ShapeError
    from ..posebits.files import read_joints2d, write_estimate
    from ..posebits.model import PosebitModel

    model = PosebitModel.load(args.model)
    if args.pipeline == "soft" and model.soft is None:
        from ..errors import ConfigError

        raise ConfigError(f"{args.model} has no soft classifiers (a version-1 model folder): use "
                          "--pipeline gated or retrain it with posenet-hybrid posebit-model")
    if args.joints is None:
        est, extra = _from_photo(args, model)
    else:
        img = read_query(args.image, model)
        joints = read_joints2d(args.joints)
        try:
            est = model.estimate(img[None], joints[None], pipeline=args.pipeline)
        except ShapeError as e:
            raise FormatError(args.joints, str(e)) from None
        extra = {}
    kind = (f", {model.soft.proposals} proposals" if est.pipeline == "soft" and model.soft is not None
            else "")
    print(f"posebits of {args.image} ({est.pipeline} pipeline{kind}):")
    for p, v in zip(est.posebit_defs or model.posebits, est.posebits[0].tolist(), strict=True):
        print(f"  {'yes' if v else 'no ':4s} {p.question}")
    paths = {**write_estimate(args.out, model, est), **extra}
    print(f"3D pose (yaw {math.degrees(float(est.yaw[0])):.0f} deg): " + ", ".join(map(str, paths.values())))
    return 0


def _from_photo(args, model):
    """Detector → crop → estimate (:func:`~posenet_hybrid.posebits.photo.estimate_photo`); warns on
    stderr about other people and joints outside the photo; writes ``joints2d.json``."""
    import sys

    from ..errors import FormatError, ShapeError
    from ..posebits.detector import LIMB_JOINTS, PoseDetector
    from ..posebits.files import read_person_image
    from ..posebits.photo import estimate_photo, write_joints2d_json

    photo = read_person_image(args.image).numpy()
    with PoseDetector() as detector:
        try:
            res = estimate_photo(model, photo, detector, path=args.image, labelled=not args.unlabelled,
                                 pipeline=args.pipeline)
        except ShapeError as e:
            raise FormatError(args.image, f"the detected joints cannot be fitted: {e}") from None
    det = res.detection
    if det.others:
        print(f"posenet-hybrid: warning: {args.image}: {1 + len(det.others)} people found; the "
              "estimate is of the most prominent one (MediaPipe Pose follows one person), box "
              f"{[round(c) for c in det.box]}", file=sys.stderr)
    out = [n for n, ok in zip(det.joints, det.inside, strict=True) if not ok and n in LIMB_JOINTS + ("head",)]
    if out:
        print(f"posenet-hybrid: warning: {args.image}: outside the image: {', '.join(out)} (their "
              "positions are the detector's guesses; null with visibility 0 in joints2d.json)",
              file=sys.stderr)
    return res.estimate, {"joints2d": write_joints2d_json(args.out / "joints2d.json", det, res.projected)}
