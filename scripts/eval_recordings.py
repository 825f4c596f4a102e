"""Recordings as users have them: the mask IoU after tracking, from an approximate start and from none.

    python scripts/eval_recordings.py --mocap FILE... --out DIR [--suite outdoor] [--frames 60]
        [--start approximate none] [--iou-every 5] [--image-size 320 240]

Issue 14 sets its first targets on real recordings, where no ground truth exists and the mask IoU
of the tracked body is the measure: after tracking from an approximate start a mean IoU ≥ 0.70,
≥ 0.15 above the start pose's, no tracker below its start; with no start pose at all ≥ 0.60.
This script measures the same on the closest thing we have: benchmark version 2 sequences (the
template body, the protocol's approximate start pose, the subject body unlike the template;
BENCHMARK.md) of real motion capture, with the suite's silhouettes (outdoor: the noisy masks).
Per sequence the body and the start are fitted once (``posenet_hybrid.tracking.init.prepare``,
what ``posenet-hybrid track`` does without ``body.json``), then every tracker runs with its
defaults. ``--start none`` gives the trackers no start pose: the start is searched.

Columns: ``start`` is the IoU of frame 0 with the given start pose on the template body (what
the user hands in; "–" without one), ``tracked`` the mean IoU over frames 0, k, 2k, … of the
tracked body (the fitted shape) at the tracked poses, ``worst frame`` the lowest per-frame mean,
``truth`` the subject's body at the true poses on the same frames (what the masks' noise leaves).
Writes DIR/<start>/<sequence>/<tracker>/ (poses.npz, info.json, motion.bvh, metrics.json),
summary.json and summary.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import torch

from posenet_hybrid.data.synth import make_sequence, read_mocap
from posenet_hybrid.evaluation.runner import run_experiment, truth_mask_iou
from posenet_hybrid.tracking.registry import LABELS

TRACKERS = {"indoor": ("video-local", "lht", "video-global"),
            "outdoor": ("video-local", "lht", "video-global", "ikst")}
"""P (ikst) needs a free ball joint on every sensor's branch (§5.4.1); the indoor rig has none."""


def _cell(v, fmt="{:.2f}"):
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mocap", nargs="+", required=True, type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--suite", choices=tuple(TRACKERS), default="outdoor")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--trackers", nargs="+", default=None, help="default: every tracker of the suite")
    ap.add_argument("--start", nargs="+", choices=("approximate", "none"), default=["approximate", "none"])
    ap.add_argument("--iou-every", type=int, default=5, help="score every k-th frame (rendering is slow)")
    ap.add_argument("--image-size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"))
    ap.add_argument("--seed", type=int, default=0, help="sequence i uses seed + i")
    ap.add_argument("--start-seed", type=int, default=0, help="seed of the start's own random draws")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    from posenet_hybrid.tracking.bodyfit import FitSettings
    from posenet_hybrid.tracking.search import SearchSettings

    torch.set_num_threads(args.threads)
    trackers = args.trackers or TRACKERS[args.suite]
    prep = {"body": "auto", "start": "auto", "fit": FitSettings(seed=args.start_seed),
            "search": SearchSettings(seed=args.start_seed)}
    seqs = []
    for i, p in enumerate(args.mocap):
        seq = make_sequence(read_mocap(p), suite=args.suite, seed=args.seed + i, frames=args.frames,
                            version=2, image_size=tuple(args.image_size))
        seq.name = Path(p).stem
        seqs.append(seq)
    truth = {s.name: truth_mask_iou(s, range(0, s.n_frames, args.iou_every)) for s in seqs}
    rows, summary = [], {"truth_mask_iou": truth, "runs": {}}
    for start in args.start:
        # the tracker's view of the recording (no ground truth), without a start pose for "none"
        views = [dataclasses.replace(s.observed(), start_pose=None) if start == "none" else s
                 for s in seqs]
        exp = run_experiment(views, trackers, out=args.out / start, frames=args.frames,
                             prepare=prep, iou_every=args.iou_every)
        for r in exp.runs:
            m = r.metrics
            summary["runs"].setdefault(start, {}).setdefault(r.sequence.name, {})[r.tracker] = {
                k: m.get(k) for k in ("mask_iou", "mask_iou_per_camera", "mask_iou_min_frame",
                                      "start_mask_iou", "fps", "wall_s")} | {
                "prepare_seconds": r.result.info.get("prepare", {}).get("seconds")}
            rows.append((start, r.sequence.name, r.tracker, m.get("start_mask_iou"), m["mask_iou"],
                         m["mask_iou_min_frame"], truth[r.sequence.name], m.get("fps")))
    files = " ".join(str(p) for p in args.mocap)
    cmd = (f"python scripts/eval_recordings.py --mocap {files} --out {args.out} --suite {args.suite} "
           f"--frames {args.frames} --start {' '.join(args.start)} --iou-every {args.iou_every}"
           + (f" --image-size {args.image_size[0]} {args.image_size[1]}"
              if tuple(args.image_size) != (320, 240) else "")
           + (f" --seed {args.seed}" if args.seed else "")
           + (f" --start-seed {args.start_seed}" if args.start_seed else ""))
    lines = [f"Command: `{cmd}`", "",
             "| start | sequence | tracker | start IoU | tracked IoU | worst frame | truth IoU | frames/s |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for start, name, t, s0, iou, worst, tr, fps in rows:
        lines.append(f"| {start} | {name} | {LABELS.get(t, t)} | {_cell(s0)} | {_cell(iou)} | "
                     f"{_cell(worst)} | {_cell(tr)} | {_cell(fps, '{:.1f}')} |")
    for start in args.start:
        for t in trackers:
            vals = [(r[3], r[4]) for r in rows if r[0] == start and r[2] == t]
            mean = lambda k, vals=vals: (sum(v[k] for v in vals) / len(vals) if vals and all(  # noqa: E731
                v[k] is not None for v in vals) else None)
            lines.append(f"| {start} | **mean** | {LABELS.get(t, t)} | {_cell(mean(0))} | "
                         f"**{_cell(mean(1))}** | | {_cell(sum(truth.values()) / len(truth))} | |")
    md = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (args.out / "summary.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
