"""``posenet-hybrid evaluate``: metrics.json and error plots of a tracking result against the
sequence's ground truth (:mod:`posenet_hybrid.evaluation.report`)."""

from __future__ import annotations

from pathlib import Path

from .common import add_common

NAME = "evaluate"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    p = subparsers.add_parser(NAME, help="errors of a tracking result against the ground truth")
    p.add_argument("--sequence", type=Path, required=True, metavar="DIR")
    p.add_argument("--result", type=Path, required=True, metavar="DIR", help="output of track")
    p.add_argument("--out", type=Path, required=True)
    add_common(p)
    return p


def run(args) -> int:
    import json

    import numpy as np
    import torch

    from .._npz import load_npz
    from ..data import SyntheticSequence
    from ..errors import FormatError
    from ..evaluation.report import (
        evaluate_sequence,
        plot_error_curves,
        plot_error_histogram,
        sensor_errors,
        write_metrics,
    )

    seq = SyntheticSequence.load(args.sequence)
    path = args.result / "poses.npz"
    if not path.is_file():
        raise FormatError(path, "missing poses.npz (run posenet-hybrid track first)")
    data = load_npz(path)
    if "poses" not in data:
        raise FormatError(path, "missing field 'poses' (T, D) — not a posenet-hybrid track result")
    poses = torch.from_numpy(np.asarray(data["poses"], dtype=np.float64))
    if poses.ndim != 2 or poses.shape[1] != seq.skeleton.pose_dim:
        raise FormatError(path, f"poses must be (T, {seq.skeleton.pose_dim}), got {tuple(poses.shape)}")
    if not bool(torch.isfinite(poses).all()):
        raise FormatError(path, "poses hold NaN or inf")
    m = evaluate_sequence(seq, poses, float(data["fps"]) if "fps" in data else None)
    name = str(data["tracker"]) if "tracker" in data else "tracker"
    m["tracker"] = name
    write_metrics(m, args.out)
    e = sensor_errors(seq, poses)
    plot_error_curves({name: e}, seq.rig.names("tracking"), args.out / "error_curves.png", seq.fps)
    plot_error_histogram({name: e[1:]}, args.out / "error_histogram.png")
    print(json.dumps({k: v for k, v in m.items() if not isinstance(v, dict)}, indent=1))
    return 0
