"""``posenet-hybrid example-recording DIR``: a small worked example of the recording layout
(:func:`posenet_hybrid.data.real.write_real_example`), e.g. to try ``track`` on."""

from __future__ import annotations

from pathlib import Path

from .common import add_common

NAME = "example-recording"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    from ..data.procedural import MOTIONS

    p = subparsers.add_parser(
        NAME, help="write a worked example of the recording layout (README 'Tracking your own "
                   "recordings')",
        description="Render a procedural motion as a synthetic suite sequence and write it in "
                    "the layout of a user's recording (cameras, masks or images, IMU CSV, start "
                    "pose, body).")
    p.add_argument("out", type=Path, help="output folder (the recording)")
    p.add_argument("--motion", choices=MOTIONS, default="walking")
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--suite", choices=("indoor", "outdoor"), default="indoor")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--images", action="store_true",
                   help="raw images + background instead of silhouette masks")
    p.add_argument("--calibration", choices=("json", "opencv"), default="json")
    p.add_argument("--imu-column", choices=("frame", "time_s"), default="frame")
    p.add_argument("--start-pose", choices=("json", "npy", "bvh"), default="json")
    add_common(p)
    return p


def run(args) -> int:
    from ..data.real import write_real_example

    write_real_example(args.out, motion=args.motion, frames=args.frames, suite=args.suite,
                       seed=args.seed, images=args.images, calibration=args.calibration,
                       imu_column=args.imu_column, start_pose=args.start_pose)
    print(args.out)
    return 0
