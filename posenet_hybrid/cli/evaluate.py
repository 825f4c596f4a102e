"""``posenet-hybrid evaluate``: metrics.json and error plots of a tracking result
(:func:`posenet_hybrid.evaluation.runner.evaluate_result`): against the ground truth of a
synthetic sequence, against the recorded IMUs (validation sensors) of a recording."""

from __future__ import annotations

from pathlib import Path

from .common import add_common

NAME = "evaluate"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    p = subparsers.add_parser(NAME, help="errors of a tracking result (ground truth, or a "
                                         "recording's validation IMUs)")
    p.add_argument("--sequence", type=Path, required=True, metavar="DIR",
                   help="a synthetic sequence (meta.json) or a recording (cameras.json, calibration/)")
    p.add_argument("--result", type=Path, required=True, metavar="DIR", help="output of track")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--fps", type=float, default=None,
                   help="video frame rate of recordings without imu.json (which holds it)")
    add_common(p)
    return p


def run(args) -> int:
    import json

    from ..data.real import load_sequence
    from ..evaluation.report import write_metrics
    from ..evaluation.runner import Experiment, Run, evaluate_result
    from ..tracking.result import TrackResult

    seq = load_sequence(args.sequence, **({"fps": args.fps} if args.fps is not None else {}))
    result = TrackResult.load(args.result, pose_dim=seq.skeleton.pose_dim)
    m = evaluate_result(seq, result)
    write_metrics(m, args.out)
    run_ = Run(seq, result.tracker or "tracker", result, m, float(result.seconds.sum()))
    Experiment([run_], args.out).plot_curves(args.out)
    print(json.dumps({k: v for k, v in m.items() if not isinstance(v, (dict, list))}, indent=1))
    return 0
