"""What the start costs: one tracker from the fitted start, and with parts of it replaced by the truth.

    python scripts/eval_start_oracle.py --mocap FILE... --suite indoor --tracker lht --out DIR
        [--frames 100] [--seed 0] [--start-seed 0]

Benchmark version 2 (BENCHMARK.md) gives the tracker the template body and an approximate start
pose; ``posenet_hybrid.tracking.init.prepare`` fits the body, the start pose and the sensor-to-bone
offsets (``posenet_hybrid.tracking.offsets``) before tracking, as ``posenet-hybrid track`` does
without ``body.json``. This script tracks each sequence four ways, with the tracker's defaults:

- ``fitted``: everything as ``prepare`` fits it (what a user gets);
- ``true offsets``: the fitted body and start pose, the true sensor offsets ``R_BS``;
- ``subject body, true offsets``: the subject's body given to ``prepare`` (the start pose and
  offsets fitted on it), then the true offsets;
- ``all true``: the subject's body, the true pose of frame 0 and the true offsets (version 1's
  situation on a version 2 sequence).

So the rows say how much of the error the offsets, the body and the start pose each leave. Errors
are the tracker's headline error (d_quat of the validation sensors where the suite has them,
else the tracking sensors' d_ang) and MPJPE, over all frames including frame 0. This is a
diagnostic of the synthetic benchmark: a recording has no true offsets. Sequence i has seed
``seed + i``. Writes DIR/summary.json and DIR/summary.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import torch

from posenet_hybrid.body.shape import BodyShape
from posenet_hybrid.data.synth import make_sequence, read_mocap
from posenet_hybrid.evaluation.runner import evaluate_result, headline_error
from posenet_hybrid.tracking.bodyfit import FitSettings
from posenet_hybrid.tracking.init import prepare
from posenet_hybrid.tracking.registry import LABELS, make_tracker
from posenet_hybrid.tracking.search import SearchSettings

VARIANTS = ("fitted", "true offsets", "subject body, true offsets", "all true")
CONFIGS = {"lht": "configs/lht.yaml", "video-local": "configs/lht.yaml"}
"""The config a tracker reads (the others: configs/ikst.yaml), as in the evaluation scripts."""


def variants(seq, fit: FitSettings, search: SearchSettings) -> dict:
    """The four tracker views of ``seq`` (module docstring): name → ``(sequence, prepare seconds)``."""
    fitted = prepare(seq, body="auto", start="auto", fit=fit, search=search)
    S = fitted.sequence.sensor_offsets.shape[0]
    R_true = seq.ground_truth.R_BS[:S].double()
    subject = prepare(seq, body=BodyShape.from_dict(seq.meta["body"]["subject"]), start="auto",
                      fit=fit, search=search)
    on_subject = dataclasses.replace(subject.sequence, sensor_offsets=R_true)
    return {"fitted": (fitted.sequence, fitted.report["seconds"]),
            "true offsets": (dataclasses.replace(fitted.sequence, sensor_offsets=R_true), None),
            "subject body, true offsets": (on_subject, subject.report["seconds"]),
            "all true": (dataclasses.replace(on_subject, start_pose=seq.ground_truth.poses[0].double()),
                         None)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mocap", nargs="+", required=True, type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--suite", choices=("indoor", "outdoor"), default="indoor")
    ap.add_argument("--tracker", default=None, help="default: lht indoors, ikst outdoors")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="sequence i uses seed + i")
    ap.add_argument("--start-seed", type=int, default=0, help="seed of the start's own random draws")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    tracker = args.tracker or ("lht" if args.suite == "indoor" else "ikst")
    cfg = CONFIGS.get(tracker, "configs/ikst.yaml")
    fit, search = FitSettings(seed=args.start_seed), SearchSettings(seed=args.start_seed)
    table, label = {}, None
    for i, path in enumerate(args.mocap):
        seq = make_sequence(read_mocap(path), suite=args.suite, seed=args.seed + i, frames=args.frames,
                            version=2)
        seq.name = path.stem
        for name, (view, seconds) in variants(seq, fit, search).items():
            res = make_tracker(tracker, view, cfg).track(view, frames=args.frames, progress=False)
            m = evaluate_result(seq, res)
            label, err = headline_error(m)
            table.setdefault(seq.name, {})[name] = {"error_deg": err, "mpjpe_mm": m["mpjpe_mm"],
                                                    "prepare_seconds": seconds}
            print(f"{seq.name} {name}: {err:.2f} deg, {m['mpjpe_mm']:.1f} mm", flush=True)
    files = " ".join(str(p) for p in args.mocap)
    cmd = (f"python scripts/eval_start_oracle.py --mocap {files} --suite {args.suite} --tracker {tracker} "
           f"--out {args.out} --frames {args.frames}" + (f" --seed {args.seed}" if args.seed else "")
           + (f" --start-seed {args.start_seed}" if args.start_seed else ""))
    head = " | ".join(VARIANTS)
    lines = [f"Command: `{cmd}`", "", f"{LABELS.get(tracker, tracker)}, {label}, MPJPE (mm) after the slash:",
             "", f"| sequence | {head} |", "|---|" + "---:|" * len(VARIANTS)]
    for name, row in table.items():
        lines.append(f"| {name} | " + " | ".join(f"{row[v]['error_deg']:.2f} / {row[v]['mpjpe_mm']:.0f}"
                                                 for v in VARIANTS) + " |")
    mean = {v: [sum(r[v][k] for r in table.values()) / len(table) for k in ("error_deg", "mpjpe_mm")]
            for v in VARIANTS}
    lines.append("| **mean** | " + " | ".join(f"**{mean[v][0]:.2f}** / {mean[v][1]:.1f}" for v in VARIANTS)
                 + " |")
    md = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"tracker": tracker, "error": label, "sequences": table}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (args.out / "summary.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
