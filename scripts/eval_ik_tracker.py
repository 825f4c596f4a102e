"""Outdoor suite (ch. 5): L, LS, G, GS, RS and P per sequence (Fig. 5.14), P and GS vs particles
(Fig. 5.15a), RS vs IK sampling time per constrained DoF (Fig. 5.15b), sensor-noise models NN / GN /
MFN (Fig. 5.16).

    python scripts/eval_ik_tracker.py --mocap FILE... --out DIR [--frames 60] [--write RESULTS.md]
    python scripts/eval_ik_tracker.py --mocap FILE... --out DIR --appearance 0 0.3 1   # P only,
        with each appearance_weight (λ2/λ1 of Eq. 5.36), colour images rendered

Errors against the noise-free truth: d_quat of the five validation sensors (Eq. 5.40) and MPJPE.
Every run goes through the evaluation runner (``posenet_hybrid.evaluation.runner.run_experiment``);
Fig. 5.15b is ``posenet_hybrid.evaluation.rejection``. Writes fig5_14.png, fig5_15a.png,
fig5_15b.png, fig5_16.png, summary.json and summary.md into DIR, and the results of Fig. 5.14
(``DIR/<sequence>/<tracker>/``: poses.npz, info.json, motion.bvh, metrics.json).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from posenet_hybrid.data.synth import make_sequence, read_mocap
from posenet_hybrid.evaluation.benchmarks import fmt_seconds, update_benchmarks_section
from posenet_hybrid.evaluation.rejection import plot_rejection_vs_ik, rejection_vs_ik
from posenet_hybrid.evaluation.report import pyplot, save_figure, sensor_errors
from posenet_hybrid.evaluation.runner import run_experiment
from posenet_hybrid.tracking.registry import LABELS as ALL_LABELS

ORDER = ("video-local", "lht", "video-global", "global-sensor-cost", "rejection", "ikst")
LABELS = {t: ALL_LABELS[t] for t in ORDER}
LOCAL = ("video-local", "lht")
"""The trackers that read configs/lht.yaml (the others configs/ikst.yaml)."""


def metrics(run) -> dict:
    """The runner's metrics of one :class:`~posenet_hybrid.evaluation.runner.Run`, plus the
    per-frame validation errors and RS's statistics."""
    m = run.metrics
    m["validation_curve_deg"] = sensor_errors(run.sequence, run.result.poses, "validation").tolist()
    if "rejection" in run.result.info:
        r = run.result.info["rejection"]
        m["rejection"] = {"acceptance_rate": r["acceptance_rate"],
                          "frames_budget_exhausted": r["frames_budget_exhausted"],
                          "mean_sampling_seconds": sum(r["sampling_seconds_per_frame"])
                          / max(1, len(r["sampling_seconds_per_frame"]))}
    return m


def run(name, seq, cfg, frames):
    """:func:`metrics` of one tracker on one sequence with the settings ``cfg`` (kept in memory)."""
    return metrics(run_experiment([seq], [name], configs={name: cfg}, frames=frames).runs[0])


def bar_plot(per_seq: dict, path: Path):
    """Fig. 5.14: mean validation error per sequence and tracker."""
    plt = pyplot()
    names = list(per_seq)
    n = len(LABELS)
    fig, ax = plt.subplots(figsize=(2.0 + 2.0 * len(names), 3.5))
    for k, t in enumerate(LABELS):
        vals = [per_seq[s][t]["validation_mean_deg"] for s in names]
        ax.bar([i + 0.8 / n * (k - (n - 1) / 2) for i in range(len(names))], vals, width=0.8 / n,
               label=LABELS[t], color="black" if t == "ikst" else f"C{k}")
    ax.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
    ax.set_ylabel("d_quat, validation sensors (deg)")
    ax.legend(fontsize=8, ncol=3)
    save_figure(fig, path)


def particles_plot(curves: dict, path: Path):
    """Fig. 5.15a: validation error vs number of particles for GS and P."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.5, 3.3))
    for name, color in (("global-sensor-cost", "tab:red"), ("ikst", "black")):
        ns = sorted(curves[name])
        ax.plot(ns, [curves[name][n] for n in ns], "o-", color=color, label=LABELS[name])
    ax.set_xlabel("particles")
    ax.set_ylabel("d_quat (deg)")
    ax.legend(fontsize=8)
    save_figure(fig, path)


def noise_plot(curves: dict, sensor: str, fps: float, path: Path):
    """Fig. 5.16: per-frame error of one validation sensor under NN, GN and MFN."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3))
    for (name, c), color in zip(curves.items(), ("tab:red", "tab:blue", "black"), strict=False):
        ax.plot([t / fps for t in range(len(c))], c, color=color, lw=1, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{sensor} error (deg)")
    ax.legend(fontsize=8)
    save_figure(fig, path)


def _table(per_seq: dict, key: str, fmt: str) -> list[str]:
    return [f"| {s} | " + " | ".join(format(per_seq[s][t][key], fmt) for t in LABELS) + " |" for s in per_seq]


V2 = ("video-local", "lht", "video-global", "ikst")


def _version_2(args, seqs: dict, lht: Path, ikst: Path) -> None:
    """Benchmark v2: the main table (d_quat, MPJPE, fps) for L, LS, G, P after the body and start fit."""
    from posenet_hybrid.body.shape import BodyShape
    from posenet_hybrid.tracking.bodyfit import FitSettings
    from posenet_hybrid.tracking.search import SearchSettings

    exp = run_experiment(seqs.values(), V2, out=args.out, frames=args.frames,
                         configs={t: lht if t in LOCAL else ikst for t in V2},
                         prepare={"body": "auto", "start": "auto", "fit": FitSettings(seed=args.start_seed),
                                  "search": SearchSettings(seed=args.start_seed)})
    per_seq = {name: {t: exp.get(name, t).metrics for t in V2} for name in seqs}
    fits = {}
    for name, seq in seqs.items():
        rep = exp.get(name, "ikst").result.info.get("prepare", {})
        err = BodyShape.from_dict(rep["shape"]).errors(BodyShape.from_dict(seq.meta["body"]["subject"]))
        fits[name] = {**err, "seconds": rep.get("seconds")}
    (args.out / "summary.json").write_text(json.dumps({"sequences": per_seq, "body_fit": fits,
                                                       "benchmark_version": 2}, indent=1))
    cols = " | ".join(ALL_LABELS[t] for t in V2)
    sep = "|---|" + "---:|" * len(V2)
    tab = lambda key, fmt: "\n".join(
        f"| {s} | " + " | ".join(format(per_seq[s][t][key], fmt) for t in V2) + " |" for s in per_seq)
    avg = {t: sum(per_seq[s][t]["validation_mean_deg"] for s in per_seq) / len(per_seq) for t in V2}
    files = " ".join(str(p) for p in args.mocap)
    md = (f"Command: `python scripts/eval_ik_tracker.py --mocap {files} --out {args.out} "
          f"--frames {args.frames} --version 2"
          + (f" --seed {args.seed}" if args.seed else "")
          + (f" --start-seed {args.start_seed}" if args.start_seed else "")
          + "`\n\nOutdoor suite, benchmark v2: the template body and an "
          "approximate start pose (BENCHMARK.md); body and start fitted first "
          "(`posenet_hybrid.tracking.init.prepare`), errors over all frames including frame 0.\n\n"
          f"d_quat (Eq. 5.40), degrees:\n\n| sequence | {cols} |\n{sep}\n"
          f"{tab('validation_mean_deg', '.1f')}\n"
          "| **average** | " + " | ".join(f"**{avg[t]:.1f}**" for t in V2) + " |\n\n"
          "MPJPE (the fitted body's joints against the subject's), mm:\n\n"
          f"| sequence | {cols} |\n{sep}\n"
          f"{tab('mpjpe_mm', '.0f')}\n\nBody fit (mean relative error; seconds of the whole start):\n\n"
          "| sequence | bone lengths % | radii % | height % | seconds |\n|---|---:|---:|---:|---:|\n"
          + "\n".join(f"| {n} | {f['bone_length_percent']:.1f} | {f['radius_percent']:.1f} | "
                      f"{f['height_percent']:.1f} | {f['seconds']:.1f} |" for n, f in fits.items()) + "\n")
    (args.out / "summary.md").write_text(md)
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "IK sampling tracker (outdoor suite), benchmark v2", md,
                                  record_machine=False)


def _appearance(args, seqs: dict, base: dict) -> None:
    """P (ikst) with each ``appearance_weight`` of ``--appearance`` (the other settings those of
    configs/ikst.yaml): d_quat, MPJPE and frames/s per sequence, into DIR/summary_appearance.*"""
    ws = list(args.appearance)
    per_seq = {name: {w: run("ikst", seq, {**base, "appearance_weight": w}, args.frames)
                      for w in ws} for name, seq in seqs.items()}
    keep = ("validation_mean_deg", "mpjpe_mm", "fps")
    (args.out / "summary_appearance.json").write_text(json.dumps(
        {"weights": ws, "files": [str(p) for p in args.mocap], "frames": args.frames,
         "config": base, "sequences": {n: {str(w): {k: m[k] for k in keep} for w, m in r.items()}
                                       for n, r in per_seq.items()}}, indent=1))
    cols = " | ".join(f"w = {w:g}" for w in ws)
    sep = "|---|" + "---:|" * len(ws)
    tab = lambda key, fmt: "\n".join(
        f"| {n} | " + " | ".join(format(r[w][key], fmt) for w in ws) + " |" for n, r in per_seq.items())
    avg = {w: sum(r[w]["validation_mean_deg"] for r in per_seq.values()) / len(per_seq) for w in ws}
    mavg = {w: sum(r[w]["mpjpe_mm"] for r in per_seq.values()) / len(per_seq) for w in ws}
    files = " ".join(str(p) for p in args.mocap)
    md = (f"Command: `python scripts/eval_ik_tracker.py --mocap {files} --out {args.out} "
          f"--frames {args.frames} --appearance {' '.join(f'{w:g}' for w in ws)}"
          + (f" --tracker-seed {args.tracker_seed}" if args.tracker_seed is not None else "") + "` "
          f"({args.frames} frames per sequence at 40 fps)\n\n"
          f"P (ikst, configs/ikst.yaml, tracker seed {base['seed']}, "
          f"{base['n_particles']} × {base['n_layers']}) with image energy E_silh + w·E_app "
          f"(Eq. 5.36, w = λ2/λ1; appearance: {base['appearance_samples']} samples, σ = "
          f"{base['appearance_sigma']:g}, chromaticity {base['appearance_chromaticity']}), "
          "part colours from frame 0 at the start pose.\n\n"
          f"d_quat (Eq. 5.40) of the five validation sensors, degrees:\n\n| sequence | {cols} |\n{sep}\n"
          + tab("validation_mean_deg", ".1f") + "\n| **average** | "
          + " | ".join(f"**{avg[w]:.1f}**" for w in ws) + " |\n\n"
          f"MPJPE, mm:\n\n| sequence | {cols} |\n{sep}\n" + tab("mpjpe_mm", ".0f")
          + "\n| **average** | " + " | ".join(f"**{mavg[w]:.0f}**" for w in ws) + " |\n\n"
          f"Frames/s (1 thread, under load):\n\n| sequence | {cols} |\n{sep}\n" + tab("fps", ".2f") + "\n")
    (args.out / "summary_appearance.md").write_text(md)
    print(md)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mocap", nargs="+", required=True, type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--particles", type=int, nargs="*", default=[25, 50, 100, 200])
    ap.add_argument("--rs-draws", type=int, default=1_000_000,
                    help="most proposals per row of Fig. 5.15b (scripts/bench_rejection.py)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--version", type=int, choices=(1, 2), default=1,
                    help="benchmark version: 2 (template body, approximate start, both fitted first) "
                         "runs the main table only, for L, LS, G and P")
    ap.add_argument("--appearance", type=float, nargs="+", default=None,
                    help="run only P (ikst) with each of these appearance_weight values (colour "
                         "images rendered) and write summary_appearance.md/json")
    ap.add_argument("--tracker-seed", type=int, default=None,
                    help="with --appearance: the trackers' seed instead of configs/ikst.yaml's")
    ap.add_argument("--start-seed", type=int, default=0,
                    help="version 2: seed of the start's own random draws (search particles, fitted "
                         "pixels and samples); other values measure the start's spread")
    ap.add_argument("--write", type=Path)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    root = Path(__file__).resolve().parent.parent
    lht, ikst = root / "configs/lht.yaml", root / "configs/ikst.yaml"
    from posenet_hybrid.settings import resolve
    from posenet_hybrid.tracking.sampling import IKSTConfig

    base = resolve(IKSTConfig, ikst).to_dict()
    seqs = {}
    for i, p in enumerate(args.mocap):
        seq = make_sequence(read_mocap(p), suite="outdoor", seed=args.seed + i, frames=args.frames,
                            version=args.version,
                            images=args.appearance is not None or base["appearance_weight"] > 0)
        seq.name = Path(p).stem
        seqs[seq.name] = seq
    if args.version == 2:
        return _version_2(args, seqs, lht, ikst)
    if args.appearance is not None:
        if args.tracker_seed is not None:
            base["seed"] = args.tracker_seed
        return _appearance(args, seqs, base)
    exp = run_experiment(seqs.values(), LABELS, out=args.out, frames=args.frames,
                         configs={t: lht if t in LOCAL else ikst for t in LABELS})
    per_seq = {name: {t: metrics(exp.get(name, t)) for t in LABELS} for name in seqs}
    bar_plot(per_seq, args.out / "fig5_14.png")
    first_name, first = next(iter(seqs.items()))

    # Fig. 5.15a: GS and P vs particles (the 200-particle runs above are reused: same settings, same seed)
    sweep = {}
    for t in ("global-sensor-cost", "ikst"):
        sweep[t] = {n: (per_seq[first_name][t] if n == base["n_particles"] else
                        run(t, first, {**base, "n_particles": n}, args.frames))["validation_mean_deg"]
                    for n in args.particles}
    particles_plot(sweep, args.out / "fig5_15a.png")

    # Fig. 5.15b: RS vs IK sampling per constrained DoF (image likelihood excluded)
    rs_rows, ik_s = rejection_vs_ik(max_draws=args.rs_draws, budget=20.0)
    plot_rejection_vs_ik(rs_rows, ik_s, args.out / "fig5_15b.png")

    # Fig. 5.16: sensor-noise models, on every sequence (one seed each: a single run is noisy)
    models = ("none", "gaussian", "vmf")
    noise_all = {name: {m: (per_seq[name]["ikst"] if m == base["noise"] else
                            run("ikst", seq, {**base, "noise": m}, args.frames)) for m in models}
                 for name, seq in seqs.items()}
    noise_runs = noise_all[first_name]
    noise = {m: r["validation_mean_deg"] for m, r in noise_runs.items()}
    noise_by_seq = {name: {m: r["validation_mean_deg"] for m, r in runs.items()}
                    for name, runs in noise_all.items()}
    noise_mean = {m: sum(v[m] for v in noise_by_seq.values()) / len(noise_by_seq) for m in models}
    val_names = first.rig.names("validation")
    hip = next((k for k, n in enumerate(val_names) if "left" in n and ("thigh" in n or "upper_leg" in n)), 0)
    short = {"none": "NN", "gaussian": "GN", "vmf": "MFN"}
    noise_plot({short[m]: [row[hip] for row in r["validation_curve_deg"]] for m, r in noise_runs.items()},
               val_names[hip], first.fps, args.out / "fig5_16.png")

    summary = {"sequences": per_seq, "particles": sweep, "noise_models": noise,
               "noise_models_by_sequence": noise_by_seq, "noise_models_mean": noise_mean,
               "rejection_vs_ik": {"rows": rs_rows, "ik_seconds_per_frame": ik_s},
               "files": [str(p) for p in args.mocap], "frames": args.frames, "config": base}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))

    avg = {t: sum(per_seq[s][t]["validation_mean_deg"] for s in per_seq) / len(per_seq) for t in LABELS}
    cols = " | ".join(LABELS.values())
    sep = "|---|" + "---:|" * len(LABELS)
    files = " ".join(str(p) for p in args.mocap)
    rs15 = [r for r in rs_rows if r["constrained_dof"] == 15]
    md = (f"Command: `python scripts/eval_ik_tracker.py --mocap {files} --out {args.out} "
          f"--frames {args.frames}` ({args.frames} frames per sequence at 40 fps)\n\n"
          "Outdoor suite (BENCHMARK.md v1: 4 cameras, noisy silhouettes, perturbed calibration, "
          "IMU κ = 1000, 25 ms latency, 5° heading offset, 1-frame desync). "
          "Trackers: L = video-local, LS = lht, "
          "G = video-global, GS = global-sensor-cost, RS = rejection, P = ikst; the global ones with "
          f"{base['n_particles']} particles × {base['n_layers']} layers (`configs/ikst.yaml`).\n\n"
          f"d_quat (Eq. 5.40) of the five validation sensors, degrees (Fig. 5.14):\n\n| sequence | {cols} |\n"
          f"{sep}\n" + "\n".join(_table(per_seq, "validation_mean_deg", ".1f"))
          + "\n| **average** | " + " | ".join(f"**{avg[t]:.1f}**" for t in LABELS) + " |\n\n"
          f"MPJPE, mm:\n\n| sequence | {cols} |\n{sep}\n" + "\n".join(_table(per_seq, "mpjpe_mm", ".0f"))
          + f"\n\nFrames/s (1 thread):\n\n| sequence | {cols} |\n{sep}\n"
          + "\n".join(_table(per_seq, "fps", ".2f"))
          + "\n\nRS per frame: " + "; ".join(
              f"{s}: acceptance {per_seq[s]['rejection']['rejection']['acceptance_rate']:.3g}, budget "
              f"({base['rejection_budget_s']} s) exhausted in "
              f"{per_seq[s]['rejection']['rejection']['frames_budget_exhausted']} frames" for s in per_seq)
          + ".\n\nThesis (Fig. 5.14, their outdoor recordings): P 10.78° ± 8.5° average, below L, LS and G."
          f"\n\nFig. 5.15a ({first_name}), d_quat vs particles: GS "
          + ", ".join(f"{n}: {v:.1f}°" for n, v in sweep["global-sensor-cost"].items())
          + "; P " + ", ".join(f"{n}: {v:.1f}°" for n, v in sweep["ikst"].items())
          + ".\n\nFig. 5.15b: RS at 15 constrained DoF "
          + ", ".join(f"σ = {r['sigma']:g} rad: {fmt_seconds(r['seconds_per_frame'])} per frame "
                      f"({r['kind']})" for r in rs15)
          + f"; IK sampling {ik_s * 1e3:.1f} ms (thesis: up to 100 min vs 0.016 s); table in BENCHMARKS.md."
          f"\n\nFig. 5.16 ({first_name}), sensor-noise models for P: "
          + ", ".join(f"{m}: {v:.1f}°" for m, v in noise.items())
          + "; per sequence (none / gaussian / vmf): "
          + "; ".join(f"{n}: " + " / ".join(f"{v[m]:.1f}" for m in models) for n, v in noise_by_seq.items())
          + "; mean over the sequences: " + ", ".join(f"{m}: {v:.1f}°" for m, v in noise_mean.items())
          + " (thesis: NN 26.8° > GN 13° > MFN 7.3°).\n")
    (args.out / "summary.md").write_text(md)
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "IK sampling tracker (Fig. 5.14–5.16, outdoor suite)",
                                  md, record_machine=False)


if __name__ == "__main__":
    main()
