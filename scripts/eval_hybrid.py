"""Local + global tracking on long sequences: L, LS, G, P and the hybrid tracker side by side.

    python scripts/eval_hybrid.py --suite indoor --mocap FILE... --out DIR [--frames 400] [--write RESULTS.md]
    python scripts/eval_hybrid.py --collect DIR... --write RESULTS.md   # one table from several runs

``--trackers`` runs a subset (e.g. the baselines in one process, the hybrid in another);
``--collect`` merges the runs of one suite, sequence by sequence and tracker by tracker.

Every tracker with its defaults (the CLI's), from the benchmark's start (version 1: the true
first frame). Errors against the noise-free truth: indoors the tracking sensors' d_ang (Eq. 4.29),
τ(45) and MPJPE; outdoors the validation sensors' d_quat (Eq. 5.40) and MPJPE; fps per tracker.
P (ikst) needs a rig whose sensors each have a free ball joint on their branch (§5.4.1): the
indoor rig (neck sensor) has none, so the indoor table has no P (the hybrid's recovery searches
with GS there). Writes per sequence and tracker ``DIR/<sequence>/<tracker>/`` (poses.npz,
info.json, motion.bvh, metrics.json), the error curves with the hybrid's loss/recovery events
marked (``curves_<sequence>.png``), summary.json and summary.md.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from posenet_hybrid.data.synth import make_sequence, read_mocap
from posenet_hybrid.evaluation.benchmarks import update_benchmarks_section
from posenet_hybrid.evaluation.runner import headline_error, run_experiment
from posenet_hybrid.tracking.registry import LABELS

TRACKERS = {"indoor": ("video-local", "lht", "video-global", "hybrid"),
            "outdoor": ("video-local", "lht", "video-global", "ikst", "hybrid")}
THESIS = {"indoor": "thesis Table 4.1 (MPI08): LS 13.47° mean, τ45 3.09 %",
          "outdoor": "thesis §5.5 (outdoor): P 10.78° validation d_quat"}


def _cell(v, fmt="{:.1f}"):
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def table(summary: dict) -> str:
    """The markdown table of one suite's ``summary`` (sequences × trackers)."""
    suite = summary["suite"]
    trackers = [t for t in TRACKERS[suite]
                if any(t in per["metrics"] for per in summary["sequences"].values())]
    head = "| sequence | frames | " + " | ".join(
        f"{LABELS[t]} {'d_quat' if suite == 'outdoor' else 'd_ang'} (deg)" for t in trackers)
    head += " | " + " | ".join(f"{LABELS[t]} MPJPE (mm)" for t in trackers)
    if suite == "indoor":
        head += " | " + " | ".join(f"{LABELS[t]} τ45 %" for t in trackers)
    head += " | " + " | ".join(f"{LABELS[t]} fps" for t in trackers)
    head += " | hybrid losses / recovered (fallback) |"
    n_cols = head.count("|") - 1
    rows = [head, "|" + "---|" * 2 + "---:|" * (n_cols - 2)]
    for name, per in summary["sequences"].items():
        m = {t: per["metrics"].get(t, {}) for t in trackers}
        cells = [name, str(per["frames"])]
        cells += [_cell(m[t].get("headline_deg")) for t in trackers]
        cells += [_cell(m[t].get("mpjpe_mm"), "{:.0f}") for t in trackers]
        if suite == "indoor":
            cells += [_cell(m[t].get("tau45_percent")) for t in trackers]
        cells += [_cell(m[t].get("fps"), "{:.2f}") for t in trackers]
        h = m.get("hybrid", {}).get("hybrid")
        fb = None if h is None else h.get("fallback_frame")
        cells.append("–" if h is None else f"{h.get('losses', 0)} / {h.get('recovered', 0)}"
                     + ("" if fb is None else f", P alone from frame {fb}"))
        rows.append("| " + " | ".join(cells) + " |")
    if len(summary["sequences"]) > 1:  # the mean over the sequences
        def avg(t, key):
            v = [per["metrics"][t][key] for per in summary["sequences"].values()
                 if t in per["metrics"] and per["metrics"][t].get(key) is not None]
            return sum(v) / len(v) if len(v) == len(summary["sequences"]) else None

        cells = ["**average**", ""]
        cells += [_cell(avg(t, "headline_deg")) for t in trackers]
        cells += [_cell(avg(t, "mpjpe_mm"), "{:.0f}") for t in trackers]
        if suite == "indoor":
            cells += [_cell(avg(t, "tau45_percent")) for t in trackers]
        cells += [_cell(avg(t, "fps"), "{:.2f}") for t in trackers]
        rows.append("| " + " | ".join(cells + [""]) + " |")
    notes = []
    for name, per in summary["sequences"].items():
        m = per["metrics"]
        if ("hybrid" in m and "lht" in m and m["hybrid"].get("median_ms_without_loss")
                and m["lht"].get("median_ms") and m["hybrid"].get("run") == m["lht"].get("run")):
            h_ms, ls_ms = m["hybrid"]["median_ms_without_loss"], m["lht"]["median_ms"]
            notes.append(f"{name}: median time per frame without a loss (before any fallback), hybrid "
                         f"{h_ms:.0f} ms vs LS {ls_ms:.0f} ms "
                         "(same process)")
    return "\n".join(rows) + ("\n\n" + "; ".join(notes) + "." if notes else "")


def run(args) -> dict:
    torch.set_num_threads(args.threads)
    trackers = args.trackers or TRACKERS[args.suite]
    seqs = []
    for i, path in enumerate(args.mocap):
        seq = make_sequence(read_mocap(path), suite=args.suite, seed=args.seed + i, frames=args.frames)
        seq.name = Path(path).stem
        seqs.append(seq)
    configs = {}
    if args.set:
        from posenet_hybrid.tracking.hybrid import hybrid_settings

        configs["hybrid"] = hybrid_settings(None, args.set)
    exp = run_experiment(seqs, trackers, out=args.out, configs=configs)
    exp.plot_curves(args.out, curves="curves_{sequence}.png", histogram="histogram.png",
                    title="{sequence}: " + ", ".join(LABELS[t] for t in trackers)
                    + " (ticks: events, e.g. the hybrid's losses)")
    summary = {"suite": args.suite, "sequences": {}, "files": [str(p) for p in args.mocap],
               "threads": args.threads}
    for seq, path in zip(seqs, args.mocap, strict=True):
        per = {}
        for t in trackers:
            r = exp.get(seq.name, t)
            m = {k: r.metrics.get(k) for k in ("mean_deg", "tau45_percent", "mpjpe_mm", "fps",
                                                "validation_mean_deg")}
            m["headline"], m["headline_deg"] = headline_error(r.metrics)
            secs = r.result.seconds[1:]
            m["median_ms"] = 1000 * float(secs.median()) if secs.numel() else None
            if t == "hybrid":
                m["hybrid"] = r.result.info.get("hybrid", {})
                m["loss_frames"] = sorted(int(k) for k, e in r.result.info["events"].items() if "loss" in e)
                end = m["hybrid"].get("fallback_frame") or len(r.result.seconds)  # P alone after it
                quiet = [i - 1 for i in range(1, end) if str(i) not in r.result.info["events"]]
                m["median_ms_without_loss"] = 1000 * float(secs[quiet].median()) if quiet else None
            per[t] = m
        summary["sequences"][seq.name] = {"file": str(path), "frames": seq.n_frames, "metrics": per}
    return summary


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", choices=tuple(TRACKERS), default="indoor")
    ap.add_argument("--mocap", nargs="+", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--frames", type=int, default=400, help="frames per sequence (40 fps)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trackers", nargs="+", choices=sorted({t for v in TRACKERS.values() for t in v}),
                    help="run only these (default: all of the suite's)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="override the hybrid tracker's settings (e.g. mode=global, lht.per_camera=60)")
    ap.add_argument("--collect", nargs="+", type=Path, metavar="DIR",
                    help="merge the summary.json of earlier runs (one suite) into one table")
    ap.add_argument("--write", type=Path, help="update the section in this markdown file")
    args = ap.parse_args(argv)
    if args.collect:
        parts = [json.loads((d / "summary.json").read_text()) for d in args.collect]
        suites = {p["suite"] for p in parts}
        if len(suites) != 1:
            ap.error(f"--collect takes runs of one suite, got {sorted(suites)}")
        summary = {"suite": parts[0]["suite"], "sequences": {}, "files": [], "commands": []}
        for p in parts:
            for name, per in p["sequences"].items():
                got = summary["sequences"].setdefault(name, {**per, "metrics": {}})
                got["metrics"].update({t: {**m, "run": p["command"]} for t, m in per["metrics"].items()})
            summary["files"] += [f for f in p["files"] if f not in summary["files"]]
            summary["commands"].append(p["command"])
    else:
        if not (args.mocap and args.out):
            ap.error("--mocap and --out are needed (or --collect)")
        args.out.mkdir(parents=True, exist_ok=True)
        summary = run(args)
        summary["command"] = (f"python scripts/eval_hybrid.py --suite {args.suite} --mocap "
                              + " ".join(map(str, args.mocap)) + f" --out {args.out} --frames {args.frames}"
                              + (f" --threads {args.threads}" if args.threads != 1 else "")
                              + (" --trackers " + " ".join(args.trackers) if args.trackers else "")
                              + (" --set " + " ".join(args.set) if args.set else ""))
        summary["commands"] = [summary["command"]]
        (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    suite = summary["suite"]
    error = ("tracking-sensor d_ang (Eq. 4.29)" if suite == "indoor"
             else "validation-sensor d_quat (Eq. 5.40)")
    md = ("Command(s): " + "; ".join(f"`{c}`" for c in summary["commands"]) + "\n\n"
          f"{suite.capitalize()} suite v1 (BENCHMARK.md), every tracker with the CLI defaults, started "
          f"from the true first frame; {error} "
          "and MPJPE against the noise-free truth; fps on the shared 2-core CPU, 1 torch thread. "
          f"{THESIS[suite]}.\n\n" + table(summary) + "\n")
    if args.out and not args.collect:
        (args.out / "summary.md").write_text(md)
    print(md)
    if args.write:
        update_benchmarks_section(args.write,
                                  f"Local + global tracking (hybrid), {suite} suite, long sequences",
                                  md, record_machine=False)


if __name__ == "__main__":
    main()
