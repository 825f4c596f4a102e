"""Table 4.1 on the synthetic indoor suite: video-only (video-local) vs hybrid (lht) local tracking.

    python scripts/eval_local_tracker.py --mocap FILE... --out DIR [--frames 120] [--write RESULTS.md]

For every mocap file: the indoor sequence of ../shared/BENCHMARK.md (8 cameras,
exact silhouettes, 5 IMUs at κ = 10,000), both trackers started from the true
first frame, errors against the noise-free truth: d_ang of the five tracking
sensors (Eq. 4.29) and MPJPE. Tracked and scored by the evaluation runner
(``posenet_hybrid.evaluation.runner.run_experiment``); writes summary.md / summary.json,
error curves per sequence, the normalised error histogram (Fig. 4.7, 4.11) and every
result (``DIR/<sequence>/<tracker>/``: poses.npz, info.json, motion.bvh, metrics.json).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from posenet_hybrid.data.synth import make_sequence, read_mocap
from posenet_hybrid.evaluation.benchmarks import update_benchmarks_section
from posenet_hybrid.evaluation.runner import run_experiment

THESIS = {"video-local": {"mean_deg": 30.29, "std_deg": 37.08, "tau45_percent": 19.29},
          "lht": {"mean_deg": 13.47, "std_deg": 12.28, "tau45_percent": 3.09}}
TRACKERS = ("video-local", "lht")


def _row(name: str, frames: int | None, v: dict, h: dict) -> str:
    """A row of the table: video-only ``v`` beside hybrid ``h`` (metrics of the runner)."""
    cells = [f"{v[k]:{p}} | {h[k]:{p}}" for k, p in (("mean_deg", ".2f"), ("std_deg", ".2f"),
                                                       ("tau45_percent", ".2f"), ("mpjpe_mm", ".1f"),
                                                       ("fps", ".2f"))]
    return f"| {name} | {'' if frames is None else f'{frames} '}| " + " | ".join(cells) + " |"


def _body_fit(seq, result) -> dict:
    """Errors of the fitted body of ``result`` against the sequence's subject (benchmark v2)."""
    from posenet_hybrid.body.shape import BodyShape

    rep = result.info.get("prepare", {})
    truth = BodyShape.from_dict(seq.meta["body"]["subject"])
    err = BodyShape.from_dict(rep["shape"]).errors(truth) if "shape" in rep else {
        "bone_length_percent": float("nan"), "radius_percent": float("nan"), "height_percent": float("nan")}
    return {**err, "seconds": rep.get("seconds", float("nan"))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mocap", nargs="+", required=True, type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=120, help="frames per sequence (40 fps)")
    ap.add_argument("--config", type=Path, default=Path("configs/lht.yaml"))
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="override tracker settings, e.g. per_camera=80")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest here)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--version", type=int, choices=(1, 2), default=1,
                    help="benchmark version: 2 gives the trackers the template body and an approximate "
                         "start, fitted first (posenet_hybrid.tracking.init.prepare)")
    ap.add_argument("--start-seed", type=int, default=0,
                    help="version 2: seed of the start's own random draws (search particles, fitted "
                         "pixels and samples); other values measure the start's spread")
    ap.add_argument("--write", type=Path, help="update the section in this markdown file")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from posenet_hybrid.settings import resolve
    from posenet_hybrid.tracking.local import LHTConfig

    cfg = resolve(LHTConfig, args.config, args.set).to_dict()  # defaults < --config < --set
    args.out.mkdir(parents=True, exist_ok=True)
    seqs = []
    for i, path in enumerate(args.mocap):
        seq = make_sequence(read_mocap(path), suite="indoor", seed=args.seed + i, frames=args.frames,
                            version=args.version)
        seq.name = Path(path).stem
        seqs.append(seq)
    prep = None
    if args.version == 2:
        from posenet_hybrid.tracking.bodyfit import FitSettings
        from posenet_hybrid.tracking.search import SearchSettings

        prep = {"body": "auto", "start": "auto", "fit": FitSettings(seed=args.start_seed),
                "search": SearchSettings(seed=args.start_seed)}
    exp = run_experiment(seqs, TRACKERS, out=args.out, configs=dict.fromkeys(TRACKERS, cfg), prepare=prep)
    exp.plot_curves(args.out, curves="curves_{sequence}.png", histogram="histogram.png",
                    title="{sequence}: video-only (red) vs hybrid (black)")
    keys = ("mean_deg", "std_deg", "tau45_percent", "mpjpe_mm", "fps")
    summary = {"sequences": {s.name: {"file": str(p), "frames": s.n_frames,
                                      **{t: exp.get(s.name, t).metrics for t in TRACKERS}}
                             for s, p in zip(seqs, args.mocap, strict=True)}}
    avg = {t: {k: exp.average(t, k) for k in keys} for t in TRACKERS}
    summary["average"] = avg
    summary["thesis_table_4_1_average"] = THESIS
    summary["ratio_hybrid_over_video"] = avg["lht"]["mean_deg"] / avg["video-local"]["mean_deg"]
    summary["settings"] = cfg
    summary["benchmark_version"] = args.version
    fit_rows = []
    if args.version == 2:
        summary["body_fit"] = {s.name: _body_fit(s, exp.get(s.name, "lht").result) for s in seqs}
        fit_rows = [f"| {n} | {f['bone_length_percent']:.1f} | {f['radius_percent']:.1f} | "
                    f"{f['height_percent']:.1f} | {f['seconds']:.1f} |"
                    for n, f in summary["body_fit"].items()]
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    rows = [_row(name, per["frames"], per["video-local"], per["lht"])
            for name, per in summary["sequences"].items()]
    rows.append(_row("**average**", None, avg["video-local"], avg["lht"]))
    rows.append("| thesis Table 4.1 (MPI08, average) | | 30.29 | 13.47 | 37.08 | 12.28 | 19.29 | 3.09 "
                "| – | – | – | – |")
    files = " ".join(str(p) for p in args.mocap)
    sets = "".join(f" {kv}" for kv in args.set)
    cmd = (f"python scripts/eval_local_tracker.py --mocap {files} --out {args.out} "
           f"--frames {args.frames}" + (f" --set{sets}" if sets else "")
           + (f" --version {args.version}" if args.version != 1 else "")
           + (f" --seed {args.seed}" if args.seed else "")
           + (f" --start-seed {args.start_seed}" if args.start_seed else ""))
    md = (f"Command: `{cmd}`\n\nIndoor suite (BENCHMARK.md v{args.version}), errors against the "
          "noise-free "
          "truth: d_ang (Eq. 4.29) over the five tracking sensors, MPJPE over all joints; V = "
          "video-only local tracker, H = hybrid (λ = 0.5). fps on the 2-core CPU, "
          f"{args.threads} torch thread(s).\n\n"
          "| sequence | frames | µV (deg) | µH (deg) | σV | σH | τV(45) % | τH(45) % | MPJPE V (mm) "
          "| MPJPE H (mm) | fps V | fps H |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
          + "\n".join(rows) + f"\n\nµH / µV = {summary['ratio_hybrid_over_video']:.2f} "
          "(thesis 0.44). Figures: `curves_<sequence>.png`, `histogram.png` in the output folder.\n"
          + ("" if not fit_rows else
             "\nBody fit (template → subject, from the first frames' silhouettes), mean relative error "
             "over bones / radius groups, and the seconds of the whole start (search + fits):\n\n"
             "| sequence | bone lengths % | radii % | height % | seconds |\n|---|---:|---:|---:|---:|\n"
             + "\n".join(fit_rows) + "\n"))
    (args.out / "summary.md").write_text(md)
    print(md)
    if args.write:
        title = "Local hybrid tracker (Table 4.1, indoor suite)" + (
            f", benchmark v{args.version}" if args.version != 1 else "")
        update_benchmarks_section(args.write, title, md, record_machine=False)


if __name__ == "__main__":
    main()
