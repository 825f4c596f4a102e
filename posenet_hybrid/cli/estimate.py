"""``posenet-hybrid estimate``: posebits and the 3D pose of one person image and its 2D joints
(:meth:`posenet_hybrid.posebits.model.PosebitModel.estimate`)."""

from __future__ import annotations

from pathlib import Path

from .common import add_common

NAME = "estimate"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    p = subparsers.add_parser(NAME, help="posebits and 3D pose of a person image and its 2D joints")
    p.add_argument("--model", type=Path, required=True, metavar="DIR", help="from posebit-model")
    p.add_argument("--image", type=Path, required=True, metavar="PNG", help="person crop (model size)")
    p.add_argument("--joints", type=Path, required=True, metavar="JSON|NPY",
                   help="the 15 detector joints in pixels of the image (posebits/files.py)")
    p.add_argument("--out", type=Path, default=Path("runs/estimate"), help="pose.json, pose.bvh, joints.json")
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
    img = read_query(args.image, model)
    joints = read_joints2d(args.joints)
    try:
        est = model.estimate(img[None], joints[None])
    except ShapeError as e:
        raise FormatError(args.joints, str(e)) from None
    print(f"posebits of {args.image}:")
    for p, v in zip(model.posebits, est.posebits[0].tolist(), strict=True):
        print(f"  {'yes' if v else 'no ':4s} {p.question}")
    paths = write_estimate(args.out, model, est)
    print(f"3D pose (yaw {math.degrees(float(est.yaw[0])):.0f} deg): " + ", ".join(map(str, paths.values())))
    return 0
