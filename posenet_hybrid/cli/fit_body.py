"""``posenet-hybrid fit-body``: fit the subject's body (and the start pose) to the first frames of a
sequence (:func:`posenet_hybrid.tracking.init.prepare`) and write it as a recording's ``body.json``."""

from __future__ import annotations

import json
from pathlib import Path

from .common import add_common

NAME = "fit-body"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    p = subparsers.add_parser(NAME, help="fit the subject's body to a sequence's first frames (body.json)",
                              description="Fits height, bone lengths and part radii (and the pose of "
                              "the first frames) to the silhouettes; writes {\"shape\": ...} (the "
                              "recording format's body.json) and start_pose.json beside it.")
    p.add_argument("--sequence", type=Path, required=True, metavar="DIR",
                   help="a recording or a synthetic sequence")
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="the body.json to write")
    p.add_argument("--start", default="auto", choices=("auto", "given", "refine", "search"),
                   help="how to get the pose of frame 0 (see posenet-hybrid track --start)")
    p.add_argument("--fps", type=float, default=None, help="frame rate of recordings without imu.json")
    add_common(p)
    return p


def run(args) -> int:
    from ..data.real import load_sequence
    from ..evaluation.metrics import mask_iou
    from ..tracking.init import prepare

    seq = load_sequence(args.sequence, **({"fps": args.fps} if args.fps is not None else {}))
    p = prepare(seq, body="fit", start=args.start)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"shape": p.shape.to_dict()}, indent=1) + "\n")
    (args.out.parent / "start_pose.json").write_text(json.dumps({"pose": p.start_pose.tolist()}) + "\n")
    iou = mask_iou(p.sequence.body(), p.sequence.cameras, p.start_pose, seq.silhouettes[0])
    print(f"body: height {p.shape.height:.3f} m; fitted in {p.report['seconds']:.1f} s; mask IoU of frame 0 "
          f"per camera: " + " ".join(f"{v:.2f}" for v in iou.tolist()))
    print(f"wrote {args.out} and {args.out.parent / 'start_pose.json'}")
    return 0
