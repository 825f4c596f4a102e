"""Fault injection benchmark: tracking error vs fault level, finiteness and recovery (issue #9).

    python scripts/eval_faults.py --mocap FILE... --out DIR [--quick] [--write RESULTS.md]

For every mocap file, the indoor suite tracked by ``lht`` (configs/lht.yaml) and
the outdoor suite by ``ikst`` (configs/ikst.yaml with fewer particles, see
``SETTINGS``), each once without faults and once per fault of
:mod:`posenet_hybrid.data.faults`, all applied to the same frame window
``[start, stop)``:

* IMU dropout of 10, 25, 50 % of the window's frames (all sensors, bursts of 5);
* IMU latency of 25, 50, 100 ms; heading misalignment of 5, 10, 20 degrees;
* camera 0 lost; silhouettes of all cameras corrupted (half of the body erased,
  3 clutter discs of radius 15 px);
* the IMU samples of frame 0 lost (frames 0–4): not a sweep point, a probe of the
  offset estimation (Eq. 4.9), which needs frame 0.

Error measure: indoor the mean d_ang of the tracking sensors (Eq. 4.29) per
frame, as eval_local_tracker.py reports it; outdoor the mean d_quat of the
validation sensors (Eq. 5.40), as eval_ik_tracker.py; MPJPE for both. Every
output pose is checked to be finite (``all_finite`` in summary.json; the script
exits non-zero otherwise). Recovery: frames after the window ends until the
per-frame error stays within (fault-free error of the same frame + margin) for
``HOLD`` consecutive frames (:func:`~posenet_hybrid.data.faults.recovery_frames`).
Writes summary.json, summary.md, sweep_<suite>_<seq>.png, recovery_<suite>_<seq>.png.
``--quick``: about a minute on a procedural walk with cheap tracker settings.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from posenet_hybrid.data import faults
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence, read_mocap
from posenet_hybrid.errors import PosenetError
from posenet_hybrid.evaluation.benchmarks import update_benchmarks_section
from posenet_hybrid.evaluation.report import pyplot, save_figure, sensor_errors
from posenet_hybrid.evaluation.runner import evaluate_result
from posenet_hybrid.tracking.registry import make_tracker

SWEEPS = {"imu_dropout": ("dropout (% of window frames)", [10, 25, 50]),
          "imu_latency": ("IMU latency (ms)", [25, 50, 100]),
          "heading_misalignment": ("heading misalignment (deg)", [5, 10, 20])}
WINDOWED = ("camera_loss", "silhouette_corruption")
MARGIN_DEG = {"indoor": 5.0, "outdoor": 10.0}
"""Recovery margin over the fault-free per-frame error (degrees)."""
HOLD = 5
"""Frames in a row that must be within the margin for the run to count as recovered."""
SUITES = {"indoor": "lht", "outdoor": "ikst"}
SETTINGS = {
    "default": {"frames": 80, "window": (15, 40),
                "lht": {}, "ikst": {"n_particles": 50, "n_layers": 8}},
    "quick": {"frames": 24, "window": (6, 12),
              "lht": {"per_camera": 30, "samples": 800, "icp_rounds": 2, "lm_iterations": 2},
              "ikst": {"n_particles": 16, "n_layers": 3, "samples": 200}},
}
"""Frames, fault window and tracker overrides (on top of configs/*.yaml) per mode."""


def apply(seq, name: str, level, start: int, stop: int):
    """The faulty copy of ``seq`` for fault ``name`` at ``level`` in ``[start, stop)``."""
    if name == "imu_dropout":
        return faults.imu_dropout(seq, level / 100.0, start, stop, burst=5, seed=1)
    if name == "imu_latency":
        return faults.imu_latency(seq, float(level), start, stop)
    if name == "heading_misalignment":
        return faults.heading_misalignment(seq, float(level), start, stop)
    if name == "camera_loss":
        return faults.camera_loss(seq, 0, start, stop)
    if name == "silhouette_corruption":
        return faults.silhouette_corruption(seq, start, stop, erase=0.5, blobs=3,
                                            blob_radius_px=15.0, seed=2)
    if name == "imu_dropout_frame0":
        return faults.imu_dropout(seq, 1.0, 0, 5)
    raise KeyError(name)


def track(suite: str, seq, cfg: dict) -> dict:
    """Track ``seq`` (the driver, through ``tracker.track``) and score it (``evaluate_result``):
    the per-frame error (degrees), its summary and the finiteness check."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = make_tracker(SUITES[suite], seq, cfg).track(seq, progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finite = bool(torch.isfinite(res.poses_all).all())
    res.poses = torch.nan_to_num(res.poses)  # so that the metrics run even when the check fails
    m = evaluate_result(seq, res)
    which = "tracking" if suite == "indoor" else "validation"
    e = sensor_errors(seq, res.poses, which).mean(1)
    key = "mean_deg" if suite == "indoor" else "validation_mean_deg"
    return {"curve": e, "error_deg": m[key], "mpjpe_mm": m["mpjpe_mm"], "finite": finite,
            "flagged": int(res.flagged.sum()), "wall_s": wall, "cpu_s": cpu}


def summarise(run: dict, base: dict, suite: str, start: int, stop: int) -> dict:
    e, e0 = run["curve"], base["curve"]
    margin = MARGIN_DEG[suite]
    out = {k: v for k, v in run.items() if k != "curve"}
    out["window_error_deg"] = float(e[max(start, 1):stop].mean())
    out["after_error_deg"] = float(e[stop:].mean()) if stop < len(e) else None
    out["exceeded_margin"] = bool((e[start:stop] > e0[start:stop] + margin).any())
    out["recovery_frames"] = faults.recovery_frames(e.numpy(), e0.numpy(), stop, margin, HOLD)
    out["curve_deg"] = [round(float(v), 3) for v in e]
    return out


def plot_sweep(res: dict, base: dict, path: Path, title: str):
    """Error (whole sequence and fault window) vs fault level, one panel per swept fault."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(SWEEPS), figsize=(4 * len(SWEEPS), 3.2), squeeze=False)
    for ax, (name, (label, levels)) in zip(axes[0], SWEEPS.items(), strict=True):
        xs = [0, *levels]
        for key, lab, style in (("window_error_deg", "in the fault window", "o-"),
                                ("error_deg", "whole sequence", "s--")):
            ys = [base[key]] + [r[key] for r in res[name]]
            ax.plot(xs, ys, style, label=lab)
        ax.set_xlabel(label)
        ax.set_ylabel("error (deg)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def plot_recovery(curves: dict, base, margin: float, window, fps: float, path: Path, title: str):
    """Per-frame error of the worst level of every fault beside the fault-free run and its band."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    t = torch.arange(len(base)) / fps
    ax.axvspan(window[0] / fps, window[1] / fps, color="0.9", label="fault window")
    ax.plot(t, base, color="black", lw=1.5, label="no fault")
    ax.plot(t, base + margin, color="black", lw=0.8, ls=":", label=f"no fault + {margin:g}°")
    for k, (name, c) in enumerate(curves.items()):
        ax.plot(t, c, lw=1, color=f"C{k}", label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("error per frame (deg)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title, fontsize=10)
    save_figure(fig, path)


def run_suite(suite: str, seq, cfg: dict, window, out: Path, name: str) -> dict:
    start, stop = window
    base = track(suite, seq, cfg)
    base_s = summarise(base, base, suite, start, stop)
    res, curves = {}, {}
    for fname, (_, levels) in SWEEPS.items():
        res[fname] = []
        for lv in levels:
            r = summarise(track(suite, apply(seq, fname, lv, start, stop), cfg), base, suite,
                          start, stop)
            res[fname].append({"level": lv, **r})
            print(f"{suite} {name} {fname}={lv}: {r['error_deg']:.2f}° (window "
                  f"{r['window_error_deg']:.2f}°), recovery {r['recovery_frames']}, "
                  f"finite {r['finite']}", flush=True)
        curves[f"{fname} {levels[-1]}"] = torch.tensor(res[fname][-1]["curve_deg"])
    for fname in WINDOWED:
        r = summarise(track(suite, apply(seq, fname, None, start, stop), cfg), base, suite,
                      start, stop)
        res[fname] = [r]
        curves[fname] = torch.tensor(r["curve_deg"])
        print(f"{suite} {name} {fname}: {r['error_deg']:.2f}°, recovery {r['recovery_frames']}, "
              f"finite {r['finite']}", flush=True)
    try:  # lost frame-0 samples: the offsets (Eq. 4.9) cannot be estimated; must be a clear error
        track(suite, apply(seq, "imu_dropout_frame0", None, 0, 5), cfg)
        frame0 = "NOT rejected: tracked with offsets from a lost sample"
    except PosenetError as e:
        frame0 = f"rejected ({type(e).__name__}: {e})"
    print(f"{suite} {name} imu_dropout_frame0: {frame0}", flush=True)
    tag = f"{suite}_{name}"
    plot_sweep(res, base_s, out / f"sweep_{tag}.png",
               f"{name}, {suite} ({SUITES[suite]}): error vs fault level, window {window}")
    plot_recovery(curves, base["curve"], MARGIN_DEG[suite], window, seq.fps,
                  out / f"recovery_{tag}.png", f"{name}, {suite} ({SUITES[suite]}): per-frame error")
    return {"baseline": base_s, "faults": res, "frame0": frame0}


def fmt(v, spec=".1f"):
    return "–" if v is None else format(v, spec)


def markdown(summary: dict, cmd: str) -> str:
    s = summary["settings"]
    flagged = sum(r["flagged"] for per in summary["sequences"].values() for st in per.values()
                  for r in [st["baseline"], *(x for v in st["faults"].values() for x in v)])
    lines = [f"Command: `{cmd}`", "",
             f"Frames {s['frames']} at 40 fps, every fault in frames [{s['window'][0]}, "
             f"{s['window'][1]}) of the video clock (except the frame-0 probe: frames [0, 5)). "
             f"Indoor: lht (configs/lht.yaml{' with ' + str(s['lht']) if s['lht'] else ''}), error = mean "
             "d_ang of the tracking "
             f"sensors; outdoor: ikst (configs/ikst.yaml with {s['ikst']}), error = d_quat of the "
             "validation sensors; degrees, over all frames after frame 0 (\"seq\") and inside the "
             "fault window (\"win\"). Recovery = frames after the window until the per-frame error "
             f"stays within the fault-free run's + {MARGIN_DEG['indoor']:g}° (indoor) / "
             f"{MARGIN_DEG['outdoor']:g}° (outdoor) for {HOLD} frames; – = not within the "
             "sequence; \"exc\" = the error left that band during the fault. Frames where a tracker "
             f"kept its prediction (flagged), all runs: {flagged}. All output poses finite: "
             f"**{summary['all_finite']}**.",
             ""]
    for seq_name, per in summary["sequences"].items():
        lines += [f"**{seq_name}**", "",
                  "| fault | level | indoor seq | indoor win | recovery | exc | outdoor seq | "
                  "outdoor win | recovery | exc | MPJPE in / out (mm) |",
                  "|---|---:|---:|---:|---:|:-:|---:|---:|---:|:-:|---:|"]
        rows = [("none", "", "baseline", None)]
        for f, (_, levels) in SWEEPS.items():
            rows += [(f, lv, f, k) for k, lv in enumerate(levels)]
        rows += [(f, "", f, 0) for f in WINDOWED]
        for label, lv, key, k in rows:
            cells = []
            for suite in SUITES:
                r = per[suite]["baseline"] if k is None else per[suite]["faults"][key][k]
                cells.append(r)
            ind, outd = cells
            lines.append(
                f"| {label} | {lv} | {ind['error_deg']:.2f} | {ind['window_error_deg']:.2f} | "
                f"{fmt(ind['recovery_frames'], 'd') if k is not None else ''} | "
                f"{('y' if ind['exceeded_margin'] else 'n') if k is not None else ''} | "
                f"{outd['error_deg']:.2f} | {outd['window_error_deg']:.2f} | "
                f"{fmt(outd['recovery_frames'], 'd') if k is not None else ''} | "
                f"{('y' if outd['exceeded_margin'] else 'n') if k is not None else ''} | "
                f"{ind['mpjpe_mm']:.0f} / {outd['mpjpe_mm']:.0f} |")
        lines.append("")
        lines += ["Lost frame-0 samples (all sensors, frames 0–4): " + "; ".join(
            f"{suite}: {per[suite]['frame0']}" for suite in SUITES) + ".", ""]
    lines.append(f"CPU time {summary['cpu_s']:.0f} s (wall {summary['wall_s']:.0f} s on the shared "
                 "2-core machine), 1 torch thread. Figures: `sweep_<suite>_<seq>.png`, "
                 "`recovery_<suite>_<seq>.png` in the output folder; per-frame curves in summary.json.")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mocap", nargs="*", type=Path, default=[])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="~1 min on a procedural walk")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--write", type=Path, help="update the '## Faults' section of this file")
    args = ap.parse_args(argv)
    if not args.quick and not args.mocap:
        ap.error("--mocap FILE... is required without --quick")
    torch.set_num_threads(1)
    from posenet_hybrid.settings import resolve
    from posenet_hybrid.tracking.local import LHTConfig
    from posenet_hybrid.tracking.sampling import IKSTConfig

    mode = SETTINGS["quick" if args.quick else "default"]
    T, window = mode["frames"], mode["window"]
    cfgs = {"indoor": resolve(LHTConfig, "configs/lht.yaml", mode["lht"]).to_dict(),
            "outdoor": resolve(IKSTConfig, "configs/ikst.yaml", mode["ikst"]).to_dict()}
    motions = ([("procedural_walking", procedural_motion("walking", T / 40 + 0.5, 40))]
               if args.quick else [(Path(p).stem, read_mocap(p)) for p in args.mocap])
    args.out.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), time.process_time()
    summary = {"settings": {"frames": T, "window": list(window), "lht": mode["lht"],
                            "ikst": mode["ikst"], "margin_deg": MARGIN_DEG, "hold": HOLD,
                            "quick": args.quick, "files": [str(p) for p in args.mocap]},
               "sequences": {}}
    for i, (name, motion) in enumerate(motions):
        summary["sequences"][name] = {
            suite: run_suite(suite, make_sequence(motion, suite, seed=args.seed + i, frames=T),
                             cfgs[suite], window, args.out, name) for suite in SUITES}
    finite = [r["finite"] for per in summary["sequences"].values() for s in per.values()
              for r in [s["baseline"], *(x for v in s["faults"].values() for x in v)]]
    summary["all_finite"] = all(finite)
    summary["runs"] = len(finite)
    summary["wall_s"] = time.perf_counter() - t0
    summary["cpu_s"] = time.process_time() - c0
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    cmd = (f"python scripts/eval_faults.py {'--quick ' if args.quick else ''}"
           + (f"--mocap {' '.join(str(p) for p in args.mocap)} " if args.mocap else "")
           + f"--out {args.out}")
    md = markdown(summary, cmd)
    (args.out / "summary.md").write_text(md)
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Faults", md, record_machine=False)
    assert summary["all_finite"], "a tracker emitted a non-finite pose under a fault (summary.json)"


if __name__ == "__main__":
    main()
