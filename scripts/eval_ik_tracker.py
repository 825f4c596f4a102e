"""Outdoor suite (ch. 5): L, LS, G and P per sequence (Fig. 5.14), P vs particles (Fig. 5.15a),
sensor-noise models NN / GN / MFN (Fig. 5.16).

    python scripts/eval_ik_tracker.py --mocap FILE... --out DIR [--frames 60] [--write RESULTS.md]

Errors against the noise-free truth: d_quat of the five validation sensors (Eq. 5.40) and MPJPE.
Not covered yet: GS and RS (Fig. 5.15a's GS curve, Fig. 5.15b).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _benchlib import update_benchmarks_section  # noqa: E402

from posenet_hybrid.data.synth import make_sequence, read_mocap  # noqa: E402
from posenet_hybrid.evaluation.report import evaluate_sequence  # noqa: E402
from posenet_hybrid.tracking.registry import make_tracker  # noqa: E402

LABELS = {"video-local": "L", "lht": "LS", "video-global": "G", "ikst": "P"}


def run(name, seq, cfg, frames):
    res = make_tracker(name, seq, cfg).track(seq, frames=frames, progress=True)
    return evaluate_sequence(seq, res.poses, res.fps)


def bar_plot(per_seq: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(per_seq)
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(names), 3.5))
    for k, t in enumerate(LABELS):
        vals = [per_seq[s][t]["validation_mean_deg"] for s in names]
        ax.bar([i + 0.2 * (k - 1.5) for i in range(len(names))], vals, width=0.2, label=LABELS[t])
    ax.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
    ax.set_ylabel("d_quat, validation sensors (deg)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mocap", nargs="+", required=True, type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--particles", type=int, nargs="*", default=[25, 50, 100, 200])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--write", type=Path)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    lht = "configs/lht.yaml"
    ikst = "configs/ikst.yaml"
    seqs = {Path(p).stem: make_sequence(read_mocap(p), suite="outdoor", seed=args.seed + i,
                                        frames=args.frames) for i, p in enumerate(args.mocap)}
    per_seq = {}
    for name, seq in seqs.items():
        per_seq[name] = {t: run(t, seq, lht if t in ("lht", "video-local") else ikst, args.frames)
                         for t in LABELS}
    bar_plot(per_seq, args.out / "fig5_14.png")
    first = next(iter(seqs.values()))
    import yaml

    base = yaml.safe_load(Path(ikst).read_text())["ikst"]
    sweep = {n: run("ikst", first, {**base, "n_particles": n}, args.frames)["validation_mean_deg"]
             for n in args.particles}
    noise = {m: run("ikst", first, {**base, "noise": m}, args.frames)["validation_mean_deg"]
             for m in ("none", "gaussian", "vmf")}
    summary = {"sequences": per_seq, "particles_P": sweep, "noise_models": noise,
               "files": [str(p) for p in args.mocap], "frames": args.frames}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    rows = [f"| {s} | " + " | ".join(f"{per_seq[s][t]['validation_mean_deg']:.1f}" for t in LABELS)
            + " | " + " | ".join(f"{per_seq[s][t]['mpjpe_mm']:.0f}" for t in LABELS)
            + f" | {per_seq[s]['ikst']['fps']:.2f} |" for s in per_seq]
    avg = {t: sum(per_seq[s][t]["validation_mean_deg"] for s in per_seq) / len(per_seq) for t in LABELS}
    rows.append("| **average** | " + " | ".join(f"{avg[t]:.1f}" for t in LABELS) + " | | | | | |")
    files = " ".join(str(p) for p in args.mocap)
    md = (f"Command: `python scripts/eval_ik_tracker.py --mocap {files} --out {args.out} "
          f"--frames {args.frames}`\n\nOutdoor suite (BENCHMARK.md v1: 4 cameras, noisy silhouettes, "
          "perturbed calibration, IMU κ = 1000, 25 ms latency, 5° heading offset, 1-frame desync). "
          "d_quat (Eq. 5.40) of the validation sensors in degrees, MPJPE in mm; L = video-local, "
          "LS = lht, G = video-global, P = ikst (200 particles × 15 layers).\n\n"
          "| sequence | L | LS | G | P | MPJPE L | MPJPE LS | MPJPE G | MPJPE P | fps P |\n"
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n" + "\n".join(rows)
          + "\n\nThesis (Fig. 5.14, their outdoor recordings): P 10.78° ± 8.5° average, below L, LS "
          "and G.\n\nP vs number of particles (first sequence): "
          + ", ".join(f"{n}: {v:.1f}°" for n, v in sweep.items())
          + ".\n\nSensor-noise models for P (first sequence): "
          + ", ".join(f"{m}: {v:.1f}°" for m, v in noise.items())
          + " (thesis: NN 26.8° > GN 13° > MFN 7.3°). GS and RS are not implemented yet.\n")
    (args.out / "summary.md").write_text(md)
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "IK sampling tracker (Fig. 5.14–5.16, outdoor suite)",
                                  md, record_machine=False)


if __name__ == "__main__":
    main()
